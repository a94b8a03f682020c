"""The sans-I/O supervisor machine against the pure fleet model, byte for byte, in simulated time (no socket).

Every timing assertion reads a recorded simulation-time event (a mode change of a vehicle, a STATUSTEXT of the
supervisor with its formation time), never a poll loop. The socket tests in ``tests/integration`` cover the
asyncio shell and the real processes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.reproduce import simulate
from mavform.scenario import load_scenario
from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import Discovered, Finished, FormationStarted, FState, Phase
from peer_pair import PeerPair
from sitl.autopilot import Mode

GAINS = hand_gains()
DT = 0.02


def short(duration_s: float, *, faults=None, scn=None):
    scn = dataclasses.replace(scn or load_scenario(), duration_s=duration_s)
    return scn if faults is None else dataclasses.replace(scn, faults=tuple(faults))


def formation_start(pair: PeerPair) -> FormationStarted:
    return next(e for e in pair.events if isinstance(e, FormationStarted))


def test_start_arms_goes_offboard_and_matches_the_offline_loop():
    """A fleet on the ground: discovered, warmed up, armed and in OFFBOARD at the formation's t = 0, and the
    formation flown over the wire is the offline closed loop's (same gains, same scenario)."""
    scn = short(8.0)
    pair = PeerPair(scn, GAINS, duration_s=8.0)
    pair.run_until(0.1)
    assert any(isinstance(e, Discovered) and not e.takeover for e in pair.events)
    while not any(isinstance(e, Finished) for e in pair.events):
        pair.step()
        assert pair.t_s < 12.0
    start = formation_start(pair)
    t0 = start.T_ms / 1000.0
    assert not start.takeover and t0 >= pair.options.warmup_s
    for k in range(scn.n_followers + 1):        # armed and in its mode at the start sample, not later
        arm = [c for c in pair.mode_changes(k) if c.armed][0]
        assert arm.t_s == pytest.approx(t0)
        want = Mode.MISSION if k == 0 else Mode.OFFBOARD
        assert pair.mode_changes(k, want)[0].t_s == pytest.approx(t0)
    m = pair.machine
    assert m.counters.errors == 0 and m.counters.samples_missing == 0 and m.counters.incomplete_sets == 0
    # the offline loop from the same initial state: the errors agree to float32 telemetry rounding
    ref = simulate(scn, GAINS)
    t_ref = np.round(ref.t / DT).astype(int)
    res = m.last_result
    k_end = int(round(m.t_s / DT))
    i = int(np.flatnonzero(t_ref == k_end)[0])
    assert np.abs(res.h[:, :3] - ref.h[i][:, :3]).max() < 1e-3


def test_scheduled_fault_detected_without_false_alarm():
    scn = load_scenario()
    fault = scn.faults[0]
    pair = PeerPair(short(fault.onset_s + 3.0, scn=scn), GAINS)
    pair.run_until(pair.options.warmup_s + fault.onset_s + 2.5)
    det = pair.machine.core.detector
    t_onset = fault.onset_s                     # flight time = formation time (armed at t = 0)
    i = fault.uav - 1
    assert det.detected[i] and 0.0 <= det.detect_time[i] - t_onset <= 0.5
    assert not np.delete(det.detected, i).any()
    text = pair.first_text(f"UAV {fault.uav}: fault detected")
    assert text is not None and text.t_s == pytest.approx(det.detect_time[i], abs=DT)


def test_silent_follower_lost_then_readmitted_in_telemetry_time():
    """UAV 2's telemetry is lost for 2 s: LOST exactly lost_timeout_s after its last sample; the others fly on
    (Assumption 1 holds); its own failsafe loiters it 1 s after its last setpoint; heard again, it is "back",
    streamed warmup_s of setpoints, re-admitted in OFFBOARD and flies back into its funnel."""
    scn = short(20.0, faults=())
    cut = (4.0, 6.0)                    # simulation time
    pair = PeerPair(scn, GAINS, drop=lambda k, t: k == 2 and cut[0] <= t < cut[1])
    pair.run_until(16.0)
    m = pair.machine
    t0 = formation_start(pair).T_ms / 1000.0
    lost, back, readmit = (pair.first_text(f"UAV 2: {w}") for w in ("lost", "back", "re-admitted"))
    last_sample = cut[0] - DT
    assert lost.t_s + t0 == pytest.approx(last_sample + m.options.lost_timeout_s, abs=1e-9)
    assert back.t_s + t0 == pytest.approx(cut[1], abs=DT + 1e-9)
    assert readmit.t_s - back.t_s == pytest.approx(m.options.warmup_s, abs=DT + 1e-9)
    loiter = pair.mode_changes(2, Mode.LOITER)[0].t_s         # no setpoints for it since it was lost
    assert loiter - (lost.t_s + t0) == pytest.approx(1.0, abs=DT + 1e-9)      # COM_OF_LOSS_T
    offboard = [c.t_s for c in pair.mode_changes(2, Mode.OFFBOARD) if c.t_s > loiter][0]
    assert offboard == pytest.approx(readmit.t_s + t0, abs=DT + 1e-9)
    assert all(not pair.mode_changes(k, Mode.LOITER) for k in (1, 3, 4))
    assert m.counters.lost_events == 1 and m.counters.back_events == 1 and m.counters.errors == 0
    assert (m.fstate == FState.ACTIVE).all() and m.core.active.all()
    res = m.last_result
    assert (np.abs(res.h) <= res.bound).all() and len(m.core.funnels.violations) == 0
    assert not m.core.detector.detected.any(), m.core.detector.detect_time
    assert float(np.linalg.norm(res.h[1, :3])) < 1.0


def test_lost_leader_holds_everyone_then_the_formation_resumes():
    scn = short(40.0, faults=())
    cut = (4.0, 5.5)
    pair = PeerPair(scn, GAINS, drop=lambda k, t: k == 0 and cut[0] <= t < cut[1])
    pair.run_until(14.0)
    m = pair.machine
    lost = pair.first_text("leader lost")
    t0 = formation_start(pair).T_ms / 1000.0
    assert lost.t_s + t0 == pytest.approx(cut[0] - DT + m.options.lost_timeout_s, abs=1e-9)
    for k in range(1, scn.n_followers + 1):         # held at once: commanded LOITER in the same sample
        assert pair.mode_changes(k, Mode.LOITER)[0].t_s == pytest.approx(lost.t_s + t0, abs=1e-9)
    assert not pair.mode_changes(0, Mode.LOITER)                 # the leader flies on
    assert pair.first_text("leader back") is not None
    assert m.phase is Phase.RUN and m.formations == 2 and m.takeover
    res = m.last_result
    assert m.counters.errors == 0 and (np.abs(res.h) <= res.bound).all()
    assert float(np.linalg.norm(res.h[:, :3], axis=1).max()) < 2.0


def test_dead_supervisor_failsafe_then_take_over_without_arming():
    """The supervisor dies silently: every follower loiters COM_OF_LOSS_T (1.0 s) after its last setpoint. A new
    supervisor takes the flying fleet over: no ARM is sent, OFFBOARD again, and it flies back into formation."""
    scn = short(60.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(5.0)
    t_dead = pair.t_s
    pair.stop_supervisor(clean=False)
    pair.run_until(8.0)
    for k in range(1, scn.n_followers + 1):
        assert pair.mode_changes(k, Mode.LOITER)[0].t_s - (t_dead - DT) == pytest.approx(1.0, abs=DT + 1e-9)
    n_events = len(pair.events)
    m2 = pair.start_supervisor()
    pair.run_until(22.0)
    later = pair.events[n_events:]
    assert any(isinstance(e, Discovered) and e.takeover for e in later)
    assert m2.takeover and not m2.armed_by_us
    assert not any(pc for pcs in m2.commands.pending.values() for pc in pcs.values() if pc.what == "ARM")
    assert all(pair.fleet.vehicles[k].mode is Mode.OFFBOARD for k in range(1, scn.n_followers + 1))
    res = m2.last_result
    assert m2.counters.errors == 0 and len(m2.core.funnels.violations) == 0
    assert float(np.linalg.norm(res.h[:, :3], axis=1).max()) < 1.0


def test_clean_stop_commands_hold_at_once():
    scn = short(30.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(4.0)
    t_stop = pair.t_s
    pair.stop_supervisor(clean=True)
    pair.step()
    for k in range(1, scn.n_followers + 1):
        assert pair.mode_changes(k, Mode.LOITER)[0].t_s == pytest.approx(t_stop, abs=1e-9)


def test_bad_datagrams_change_nothing():
    """Garbage, truncated and foreign-sysid packets are counted, never raised, and the formation flies on."""
    scn = short(6.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(3.0)
    m = pair.machine
    before = m.counters.bad_packets
    rng = np.random.default_rng(1)
    for n in (0, 1, 5, 12, 40, 280, 2000):
        m.receive_datagram(rng.integers(0, 256, n, dtype=np.uint8).tobytes(), pair.addr(1), pair.t_s, 0)
        m.receive_datagram(b"\xfd" + rng.integers(0, 256, n, dtype=np.uint8).tobytes(), pair.addr(1), pair.t_s, 0)
    assert m.counters.bad_packets > before and m.counters.errors == 0
    pair.run_until(6.0)
    assert m.counters.errors == 0 and len(m.core.funnels.violations) == 0


def test_machine_has_no_clock_of_its_own():
    """Time only comes in: a machine given no datagrams and no timers does nothing and sends nothing."""
    m = SupervisorMachine(load_scenario(), GAINS)
    assert m.datagrams_to_send() == [] and m.events() == []
    m.handle_timer(0.0)                          # the first HEARTBEAT goes out when the edge says it is time
    assert len(m.datagrams_to_send()) == 1 and m.next_timer() == pytest.approx(1.0)
    m.handle_timer(0.5)
    assert m.datagrams_to_send() == []
