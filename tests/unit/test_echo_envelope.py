"""An echo that differs from the command only along the follower's velocity is its airframe at a speed bound
(mavform.supervisor.echoes), not another client's setpoint; and the SITL echoes the command itself where only the
fault or the wind took a vehicle to its envelope (sitl.fleet_model). Unit (EchoWatch) and peer pair."""

from __future__ import annotations

import numpy as np

from mavform.gains_default import default_gains
from mavform.supervisor.echoes import EchoWatch, _along_track
from mavform.supervisor.state import SupervisorCounters
from peer_pair import PeerPair, short


class _Machine:
    """What EchoWatch uses of the machine: counters, event, dt_ms."""

    def __init__(self):
        self.counters, self.texts, self.dt_ms = SupervisorCounters(), [], 20

    def event(self, severity, text):
        self.texts.append(text)


def test_a_difference_along_the_velocity_is_a_speed_bound_and_one_across_it_is_not():
    v = np.array([[40.0, 0.0, 0.5], [30.0, 10.0, 0.0], [30.0, 10.0, 0.0]])
    diff = np.array([[-1e-3, 0.0, -1.25e-5], [-3.0, -1.0, 0.0], [1e-3, -3e-3, 0.0]])
    assert _along_track(diff, v).tolist() == [True, True, False]
    assert not _along_track(np.zeros((1, 3)), v[:1]).any()          # no difference: a match, not a clamp


def test_echoes_at_the_speed_bound_for_3_s_are_counted_and_not_said():
    m, watch = _Machine(), EchoWatch(2, 0.02)
    v = np.array([[40.0, 0.0, 0.0], [0.0, 25.0, 0.0]])
    for k in range(150):
        u = np.array([[1.0 + 0.01 * k, 2.0, 0.5], [0.5, 1.0 - 0.01 * k, -0.3]])   # changing: not a late one
        watch.push(u)
        echo = u.copy()
        echo[0, 0] -= 2e-3                  # follower 1 at 40 m/s: its tangential part clamped
        echo[1] += [5e-3, 0.0, 4e-3]        # follower 2: a setpoint that is not this one, across its track
        watch.watch(m, 0.02 * k, echo, np.ones(2, bool), np.ones(2, bool), v)
    c = m.counters
    assert c.setpoints_envelope == 150 and c.setpoints_unmatched == 150
    assert [t for t in m.texts if "not the supervisor's" in t] and all("UAV 1" not in t for t in m.texts)


def test_a_leader_pushed_to_the_speed_ceiling_raises_no_word_of_another_client():
    """A GCS puts a 10 m/s² north and west fault on the leader (SIM_FLT_AX/AY): it flies at the ideal airframe's
    40 m/s, and so do the followers chasing it, clamped by their own envelope. Before, "setpoints not the
    supervisor's: UAV 1, 2, 4 … another client is commanding them" (their echoes differed from the commands by
    ≈ 1e-3 m/s² along their track)."""
    scn = short(14.0, faults=[])
    pair = PeerPair(scn, default_gains(scn))
    pair.run_until(6.2)
    pair.gcs_param_set(0, "SIM_FLT_AX", 10.0)
    pair.gcs_param_set(0, "SIM_FLT_AY", -10.0)
    pair.run_until(15.2)
    c = pair.machine.counters
    assert c.setpoints_envelope > 100                     # they did fly at the bound
    assert not [t.text for t in pair.texts() if "not the supervisor's" in t.text or "setpoints late" in t.text]
    assert c.setpoints_unmatched < 0.05 * c.setpoints_envelope
