"""A follower beyond its control authority leaves the formation (mavform/supervisor/saturation.py): sans-I/O, the
supervisor machine against the fleet model in lockstep (tests/peer_pair.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mavform.core.formation import FormationCore
from mavform.core.gains import hand_gains
from mavform.scenario_model import FaultSpec
from mavform.supervisor.state import FState
from peer_pair import PeerPair, short
from sitl.autopilot import Mode

GAINS = hand_gains()


def step(uav: int, onset_s: float, ax: float) -> FaultSpec:
    return FaultSpec(uav=uav, onset_s=onset_s, amplitude_mps2=(ax, 0.0, 0.0))


def others_error_m(m, out: int) -> float:
    rows = [i for i in range(m.n) if i != out]
    return float(np.linalg.norm(m.last_result.h[rows, :3], axis=1).max())


def test_a_fault_beyond_the_command_limit_takes_its_follower_out_of_the_graph_and_the_rest_holds(monkeypatch):
    """60 m/s² on UAV 2 (the limit is 30): before, its neighbours chased it, UAVs 1, 3, 4 at 112-280 m of error
    after 10 s. Now, 0.1 s after its command saturated and it left its funnel: one CRITICAL line, out of the graph
    into the join (still in OFFBOARD, flown to its slot against its fault); the others stay within 0.6 m, in their
    funnels, and apart; the join never ends (its command stays at the limit), and no join command exceeds it."""
    asked = []
    tick = FormationCore.tick

    def spy(core, *args, **kwargs):
        res = tick(core, *args, **kwargs)
        asked.append(float(np.linalg.norm(res.u, axis=1).max()))
        return res
    monkeypatch.setattr(FormationCore, "tick", spy)
    pair = PeerPair(short(10.0, faults=[step(2, 4.0, 60.0)]), GAINS)
    pair.run_until(11.2)                                            # fleet time: the formation's t = 0 at 1.2 s
    m = pair.machine
    said = [e for e in pair.texts() if "beyond its control authority" in e.text]
    assert [e.text.split(" (")[0] for e in said] == [
        "UAV 2: its command at the 30 m/s² limit for 0.1 s and out of its funnel", "UAV 2: join starts"], said
    assert said[0].severity == 2 and 4.0 < said[0].t_s < 4.6        # MAV_SEVERITY_CRITICAL
    assert "out of the graph (its neighbours no longer follow it), flown to its slot by the join" in said[0].text
    assert m.fstate[1] == FState.JOIN and pair.fleet.vehicles[2].mode is Mode.OFFBOARD
    assert m.counters.saturated_out == 1
    assert others_error_m(m, 1) < 0.6
    assert not [v for v in m.core.funnels.violations if v[1] != 1]  # only UAV 2's own, before it went
    rest = [0, 1, 3, 4]                                             # the leader and UAVs 1, 3, 4
    assert pair.min_pair_m[np.ix_(rest, rest)][np.triu_indices(4, 1)].min() > 25.0
    assert max(asked) <= 30.0 + 1e-9


def test_a_follower_beyond_authority_is_kept_joining_until_its_fault_is_gone_then_rejoins_by_itself():
    """A live fault of 42 m/s² (SIM_FLT_AX, _AY 30 each, from a GCS) on UAV 3 at 3.8 s, cleared 4 s later: out of
    the graph at once, flown to its slot (its join does not end while it is saturated, though its error was
    inside the join box when it went), back in the graph by itself; nobody else leaves a funnel; ≥ d_s apart."""
    pair = PeerPair(short(30.0, faults=()), GAINS)
    pair.run_until(5.0)
    pair.gcs_param_set(3, "SIM_FLT_AX", 30.0)
    pair.gcs_param_set(3, "SIM_FLT_AY", 30.0)
    pair.run_until(9.0)
    m = pair.machine
    assert m.fstate[2] == FState.JOIN and m.core.join_held[2]
    pair.gcs_param_set(3, "SIM_FLT_AX", 0.0)
    pair.gcs_param_set(3, "SIM_FLT_AY", 0.0)
    pair.run_until(31.2)
    texts = [e.text for e in pair.texts() if e.text.startswith("UAV 3:")]
    assert [t.split(" ")[2] for t in texts] == ["fault", "its", "join", "fault", "join"], texts
    assert texts[-1].startswith("UAV 3: join done in") and m.fstate[2] == FState.ACTIVE
    assert not [v for v in m.core.funnels.violations if v[1] != 2]
    assert pair.min_separation() > 30.0
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.1


@pytest.mark.parametrize("ax", [10.0, 20.0])
def test_a_fault_within_the_command_limit_is_compensated_not_taken_out(ax):
    """10 and 20 m/s² steps leave room under the 30 m/s² limit for the 4.6 m/s² the path and the wind need: the
    estimate compensates them, nobody leaves."""
    pair = PeerPair(short(8.0, faults=[step(2, 4.0, ax)]), GAINS)
    pair.run_until(9.2)
    m = pair.machine
    assert m.counters.saturated_out == 0 and (m.fstate == FState.ACTIVE).all()
    assert not [e for e in pair.texts() if "beyond its control authority" in e.text]
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.6


def test_on_an_attitude_output_the_limit_named_is_what_the_airframe_can_fly():
    """paper-realistic.toml through px4-attitude, 40 m/s² on UAV 2 at 8 s: its command is clipped to what the
    airframe can fly (≈ 15 m/s² there), below the 30 m/s² cap, and the CRITICAL line says so; out of the graph,
    the others stay in their funnels."""
    from pathlib import Path

    from mavform.scenario import load_scenario
    from mavform.supervisor.state import SupervisorOptions
    from sitl.fleet_model import FleetConfig, FleetModel

    base = load_scenario(Path(__file__).resolve().parents[2] / "scenarios" / "paper-realistic.toml")
    scn = short(10.0, scn=base, faults=[step(2, 8.0, 40.0)])
    pair = PeerPair(scn, GAINS, options=SupervisorOptions(set_timeout_s=0.01, output="px4-attitude"))
    pair.fleet = FleetModel(scn, FleetConfig(airframe="realistic"))
    pair.run_until(11.2)
    m = pair.machine
    said = [e.text for e in pair.texts() if "beyond its control authority" in e.text]
    assert said and said[0].startswith("UAV 2: its command at what its airframe can fly ("), said
    assert m.fstate[1] == FState.JOIN and m.counters.saturated_out == 1
    assert not [v for v in m.core.funnels.violations if v[1] != 1]


def test_a_ramp_set_from_a_gcs_is_compensated_until_it_is_beyond_authority_then_taken_out():
    """SIM_FLT_SHAPE 2 (a ramp) and SIM_FLT_AX 4 m/s² per s on UAV 2 from a GCS at t = 1 s: compensated while it
    is within the 30 m/s² limit less what the path needs (about 7 s), then out of the graph into the join; the
    others in their funnels, ≤ 0.5 m after 5 s, and apart."""
    pair = PeerPair(short(11.0, faults=()), GAINS)
    pair.run_until(2.2)
    pair.gcs_param_set(2, "SIM_FLT_SHAPE", 2)
    pair.gcs_param_set(2, "SIM_FLT_AX", 4.0)
    assert pair.fleet.vehicles[2].params["SIM_FLT_SHAPE"] == 2.0       # the INT32 as a GCS encodes it
    m, worst = pair.machine, 0.0
    while pair.fleet.t_s < 12.2:
        pair.step()
        if m.t_s >= 5.0:                            # after the start-up transient, as the acceptance numbers
            worst = max(worst, others_error_m(m, 1))
    [out] = pair.texts_about(2, "beyond its control authority, out of the graph")
    # 4 m/s² per s: 30 less the path's 4.6 after 6.3 s, 30 after 7.5 s (the path's need points partly against
    # the fault); out when the command saturated and the follower left its funnel: 7.5 s here
    assert 6.3 < out.t_s - 1.0 < 8.5
    assert m.counters.saturated_out == 1 and m.fstate[1] == FState.JOIN
    assert pair.texts_about(2, "fault detected")[0].t_s < out.t_s
    assert worst <= 0.5 and not [v for v in m.core.funnels.violations if v[1] != 1]
    assert pair.min_separation([0, 1, 3, 4]) > 30.0
