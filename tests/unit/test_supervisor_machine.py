"""The sans-I/O supervisor machine against the pure fleet model, byte for byte, in simulated time (no socket).

Every timing assertion reads a recorded simulation-time event (a mode change of a vehicle, a STATUSTEXT of the
supervisor with its formation time), never a poll loop. The socket tests in ``tests/integration`` cover the
asyncio shell and the real processes.
"""

from __future__ import annotations


import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.link.codec import mavlink
from mavform.reproduce import simulate
from mavform.scenario import load_scenario
from mavform.supervisor.machine import SupervisorMachine
from mavform.supervisor.state import (Discovered, Finished, FormationStarted, FState, Phase, StatusText,
                                      SupervisorOptions)
from peer_pair import PeerPair, short
from sitl.autopilot import Mode

GAINS = hand_gains()
DT = 0.02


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


def test_silent_follower_lost_then_out_until_the_operator_puts_it_back():
    """UAV 2's telemetry is lost for 2 s: LOST exactly lost_timeout_s after its last sample, the others fly on
    (Assumption 1 holds); its own failsafe loiters it 1 s after its last setpoint; heard again it is out (in LOITER,
    the supervisor does not fight it); put back in OFFBOARD by the operator it joins and flies back into its funnel."""
    scn = short(40.0, faults=())
    cut = (4.0, 6.0)                    # simulation time
    pair = PeerPair(scn, GAINS, drop=lambda k, t: k == 2 and cut[0] <= t < cut[1])
    pair.run_until(9.0)
    m = pair.machine
    t0 = formation_start(pair).T_ms / 1000.0
    lost, back = pair.first_text("UAV 2: lost"), pair.first_text("UAV 2: back in LOITER")
    assert lost.t_s + t0 == pytest.approx(cut[0] - DT + m.options.lost_timeout_s, abs=1e-9)
    assert back is not None and cut[1] <= back.t_s + t0 <= cut[1] + 1.0 + DT
    loiter = pair.mode_changes(2, Mode.LOITER)[0].t_s          # no setpoints for it since it was lost
    assert loiter - (lost.t_s + t0) == pytest.approx(1.0, abs=DT + 1e-9)      # COM_OF_LOSS_T
    assert m.fstate[1] == FState.OUT and not m.core.active[1]
    assert all(not pair.mode_changes(k, Mode.LOITER) for k in (1, 3, 4))
    assert len(pair.mode_changes(2, Mode.OFFBOARD)) == 1      # the supervisor never switched it back itself
    t_op = pair.t_s
    assert pair.gcs_set_mode(2, "OFFBOARD") == [0]            # the operator (MAV_RESULT_ACCEPTED)
    pair.run_until(40.0)
    rejoin = pair.texts_about(2, "back in OFFBOARD")[-1]
    assert rejoin.t_s + t0 == pytest.approx(t_op + DT, abs=DT + 1e-9)      # at the next sample
    assert pair.texts_about(2, "join done") or pair.texts_about(2, "in the formation")
    assert m.counters.lost_events == 1 and m.counters.errors == 0
    assert (m.fstate == FState.ACTIVE).all() and m.core.active.all()
    res = m.last_result
    assert (np.abs(res.h) <= res.bound).all() and len(m.core.funnels.violations) == 0
    assert not m.core.detector.detected.any(), m.core.detector.detect_time
    assert float(np.linalg.norm(res.h[:, :3], axis=1).max()) < 0.5


@pytest.mark.parametrize("how", ["loiter", "disarm"])
def test_operator_takes_a_follower_and_gives_it_back(how):
    """A ground station switches UAV 3 to LOITER (or disarms it, with PX4's force code) by COMMAND_LONG: it is out
    of the formation at the next sample, the others keep their funnels and d_s, nobody raises a false alarm;
    switched back to OFFBOARD (re-armed first) it joins and flies into its funnel."""
    scn = short(60.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(5.0)
    m = pair.machine
    t0 = formation_start(pair).T_ms / 1000.0
    t_op = pair.t_s
    if how == "loiter":
        assert pair.gcs_set_mode(3, "LOITER") == [0]
    else:
        assert pair.gcs_arm(3, False, force=True) == [0]
    sep_start = len(pair.events)
    pair.reset_separation()
    pair.run_until(9.0)
    out = pair.texts_about(3, "out of the formation")[0]
    assert out.t_s + t0 == pytest.approx(t_op + DT, abs=DT + 1e-9)
    assert ("disarmed" in out.text) == (how == "disarm")
    assert ("left OFFBOARD" in out.text) == (how == "loiter"), out.text     # disarmed, it is still in OFFBOARD
    assert m.fstate[2] == FState.OUT and not m.core.active[2]
    others = [0, 1, 3]
    res = m.last_result
    assert (np.abs(res.h[others]) <= res.bound[others]).all() and len(m.core.funnels.violations) == 0
    if how == "disarm":
        assert pair.gcs_arm(3, True) == [0]
    assert pair.gcs_set_mode(3, "OFFBOARD") == [0]
    pair.run_until(60.0)
    assert pair.texts_about(3, "join done")
    # the rest of the formation (the leader and the followers still in it) kept d_s; the one out is not the
    # supervisor's to steer (disarmed, the SITL freezes it in the air, and the formation may pass near it)
    assert pair.min_separation([0, 1, 2, 4]) >= scn.safe_distance_m
    assert (m.fstate == FState.ACTIVE).all() and len(m.core.funnels.violations) == 0
    assert not m.core.detector.detected.any(), m.core.detector.detect_time
    assert m.counters.errors == 0 and len(pair.events) > sep_start
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.5


def test_live_fault_detected_then_cleared():
    """A fault injected by PARAM_SET is detected; set back to 0 it is announced as cleared within 1.5 s."""
    scn = short(20.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(5.0)
    t0 = formation_start(pair).T_ms / 1000.0
    pair.gcs_param_set(1, "SIM_FLT_AX", 2.0)
    t_on = pair.t_s
    pair.run_until(9.0)
    pair.gcs_param_set(1, "SIM_FLT_AX", 0.0)
    t_off = pair.t_s
    pair.run_until(12.0)
    det = pair.texts_about(1, "fault detected")
    clr = pair.texts_about(1, "fault cleared")
    assert len(det) == 1 and 0.0 <= det[0].t_s + t0 - t_on <= 0.5
    assert len(clr) == 1 and 0.0 <= clr[0].t_s + t0 - t_off <= 1.5
    assert not pair.texts_about(2, "fault") and not pair.texts_about(3, "fault") and not pair.texts_about(4, "fault")
    assert pair.machine.counters.clearings == 1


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
    pair.run_until(40.0)
    later = pair.events[n_events:]
    assert any(isinstance(e, Discovered) and e.takeover for e in later)
    assert m2.takeover and not m2.armed_by_us
    assert not any(pc for pcs in m2.commands.pending.values() for pc in pcs.values() if pc.what == "ARM")
    assert all(pair.fleet.vehicles[k].mode is Mode.OFFBOARD for k in range(1, scn.n_followers + 1))
    assert_took_over(pair, m2, scn, n_events)


def assert_took_over(pair, m, scn, since: int) -> list[float]:
    """0 funnel violations, 0 false alarms, d_s kept from the formation's start, error ≤ 0.5 m within 5 s of the
    last join; returns the join times (s)."""
    later = pair.events[since:]
    start = next(e for e in later if isinstance(e, FormationStarted))
    assert m.counters.errors == 0 and len(m.core.funnels.violations) == 0
    assert not m.core.detector.detected.any(), m.core.detector.detect_time
    joins = [e for e in later if isinstance(e, StatusText) and "join done" in e.text]
    starts = [e for e in later if isinstance(e, StatusText) and "join starts" in e.text]
    assert len(joins) == len(starts)
    assert (m.fstate == FState.ACTIVE).all()
    last = max([e.t_s for e in joins], default=0.0)
    assert m.t_s >= last + 5.0, (m.t_s, last)
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) <= 0.5
    del start
    return [float(e.text.split(" in ")[1].split(" s")[0]) for e in joins]


def loiter_then_take_over(pair: PeerPair, scn, loiter_s: float) -> tuple[SupervisorMachine, int, list[int]]:
    """A ground station arms the fleet, the leader on its mission, the followers loitering; a supervisor starts at
    ``loiter_s`` and takes it over. Returns once the formation's first commands have acted for 1 s (two loitering
    aircraft closing faster than any command can part them within it are the fleet's own: the separation is
    measured from there): (the machine, the index of its first event, the GCS's ARM results)."""
    pair.stop_supervisor(clean=False)
    pair.gcs_set_mode(0, "MISSION")
    acks = pair.gcs_arm(0)
    for k in range(1, scn.n_followers + 1):
        pair.gcs_set_mode(k, "LOITER")
        acks += pair.gcs_arm(k)
    pair.run_until(loiter_s)
    since = len(pair.events)
    m = pair.start_supervisor()
    while not any(isinstance(e, FormationStarted) for e in pair.events[since:]):
        pair.step()
    pair.run_until(pair.t_s + 1.0)
    pair.reset_separation()
    return m, since, acks


@pytest.mark.parametrize("loiter_s, followers", [(5.0, None), (30.0, None), (120.0, None), (30.0, 8)])
def test_take_over_of_a_loitering_fleet(loiter_s, followers):
    """The fleet is armed by a ground station, the followers loiter, the leader flies its mission; the supervisor
    starts after ``loiter_s``: every follower joins, then flies in its funnel with d_s kept and no false alarm."""
    scn = short(loiter_s + 60.0, faults=())
    if followers:
        scn = scn.with_followers(followers)
    pair = PeerPair(scn, GAINS)
    m, since, acks = loiter_then_take_over(pair, scn, loiter_s)
    assert acks == [0] * (scn.n_followers + 1)
    pair.run_until(loiter_s + 50.0)
    joins = assert_took_over(pair, m, scn, since)
    assert pair.min_separation() >= scn.safe_distance_m
    assert joins and max(joins) < 40.0


@pytest.mark.parametrize("seed", [7, 23])
def test_take_over_of_a_loitering_drawn_formation(seed, tmp_path):
    """The take-over off the paper's scenario: a drawn formation (the sweep's draw: 12 followers at 41 Hz, 3 at
    42 Hz; random pinned digraphs, offsets, Γ and wind, gains synthesized for it) loitering 30 s. The metrics read
    back from the machine's tlog say what the machine counted: no funnel violation (a funnel opened at a join's
    end used to be published a tick late, so each entry tick was read against the old funnel), no false alarm."""
    from mavform.campaign.draw import draw_scenario
    from mavform.gains_default import default_gains
    from mavform.metrics import controller_metrics
    from mavform.supervisor.tlog import read_runlog

    scn = short(90.0, faults=(), scn=draw_scenario(np.random.default_rng(seed), load_scenario(), seed=seed))
    pair = PeerPair(scn, default_gains(scn), tlog=tmp_path / "sup.tlog")
    m, since, acks = loiter_then_take_over(pair, scn, 30.0)
    assert acks == [0] * (scn.n_followers + 1)
    pair.run_until(80.0)
    joins = assert_took_over(pair, m, scn, since)
    assert pair.min_separation() >= scn.safe_distance_m
    assert len(joins) == scn.n_followers and max(joins) < 40.0
    pair.close_tlog()
    log = read_runlog(tmp_path / "sup.tlog", scn, supervisor_sysid=m.options.sysid or 200)
    metrics = controller_metrics(log, scn)
    entered = int((log.in_funnel[1:] & ~log.in_funnel[:-1]).sum())
    assert entered >= scn.n_followers                       # every join's end is in the log
    assert metrics["funnel_violations"] == 0 and metrics["fault"]["false_alarms"] == 0


def test_fresh_starts_with_late_release_raise_no_false_alarm():
    """50 fresh starts whose followers' ARM (and first setpoints) arrive 0-3 steps late, as over a loaded
    real-time link: the late release is recognised, never a fault."""
    rng = np.random.default_rng(5)
    scn = short(4.0, faults=())
    alarms = 0
    for _ in range(50):
        late = rng.integers(0, 4, scn.n_followers + 1)
        pair = PeerPair(scn, GAINS, delay=lambda k, t, late=late, w=SupervisorMachine: int(late[k])
                        if 1.2 <= t < 1.6 else 0)
        pair.run_until(4.5)
        m = pair.machine
        assert m.core is not None and m.counters.errors == 0
        alarms += int(m.core.detector.detected.sum())
    assert alarms == 0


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


def _forged(sysid: int, msg) -> bytes:
    from mavform.link.codec import MavCodec
    return MavCodec(sysid, 1).encode(msg)


def test_one_forged_packet_moves_nothing():
    """A future-timestamped sample, a 1e30 m sample, spoofed HEARTBEATs naming a follower's sysid from another
    address, and a 65 kB datagram: refused and counted; the formation keeps flying and its setpoints keep going to
    the follower's real address."""
    from mavform.link.codec import mavlink as M
    scn = short(12.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(4.0)
    m = pair.machine
    route = m.outbox.routes[3]
    spy = ("127.0.0.1", 40000)
    T = int(m.table.clock_ms)
    future = _forged(3, M.MAVLink_local_position_ned_message(T + 64_149_108, 0, 0, -100, 20, 0, 0))
    huge = _forged(3, M.MAVLink_local_position_ned_message(T + 20, 1e30, 1e30, -1e30, 0, 0, 0))
    hb = _forged(3, M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3))
    for data in (future, huge, *[hb] * 10, b"\xfd" * 65_000):
        m.receive_datagram(data, spy, pair.t_s, 0)
    c = m.counters
    # from another address while the follower streams: not even judged (samples and HEARTBEATs alike)
    assert c.foreign_source == 12 and c.samples_future == 0 and c.samples_invalid == 0 and c.oversize_datagrams == 1
    for data in (future, huge):                  # the same from the follower's own address: judged, refused
        m.receive_datagram(data, route[1], pair.t_s, 0)
    assert c.samples_future == 1 and c.samples_invalid == 1
    assert m.outbox.routes[3] == route and c.routes_moved == 0
    assert c.out_events == 0 and m.fstate[1] == FState.ACTIVE
    sent_before = pair.setpoints_to.get(2, 0)
    pair.run_until(12.0)
    assert pair.setpoints_to[2] - sent_before >= int(7.5 / DT)          # still every sample, to the real address
    assert m.phase is Phase.RUN and m.formations == 1 and m.counters.errors == 0
    assert not m.core.detector.detected.any() and len(m.core.funnels.violations) == 0
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.5


def test_machine_has_no_clock_of_its_own():
    """Time only comes in: a machine given no datagrams and no timers does nothing and sends nothing."""
    m = SupervisorMachine(load_scenario(), GAINS)
    assert m.datagrams_to_send() == [] and m.events() == []
    m.handle_timer(0.0)                          # the first HEARTBEAT goes out when the edge says it is time
    assert len(m.datagrams_to_send()) == 1 and m.next_timer() == pytest.approx(1.0)
    m.handle_timer(0.5)
    assert m.datagrams_to_send() == []


def test_an_urgent_command_is_sent_every_sample_then_at_the_usual_timeout():
    from mavform.supervisor.outbox import (CMD_ACK_TIMEOUT_MS, CMD_RETRIES, START_CMD_FAST_ATTEMPTS,
                                           START_CMD_RESEND_MS, CommandQueue)

    q = CommandQueue()
    q.add(2, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", 0, urgent=True)
    q.add(3, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", 0)             # not urgent: 1 s
    sent = {2: [0], 3: [0]}
    failed = {}
    for T in range(0, 12_000, 20):
        for sysid in (2, 3):
            resend, gave_up = q.due(sysid, T)
            sent[sysid] += [T] * len(resend)
            if gave_up:
                failed[sysid] = T
    fast = START_CMD_FAST_ATTEMPTS
    assert sent[2][:fast] == [k * START_CMD_RESEND_MS for k in range(fast)]
    assert all(b - a == CMD_ACK_TIMEOUT_MS for a, b in zip(sent[2][fast - 1:], sent[2][fast:]))
    assert len(sent[2]) == CMD_RETRIES + fast and len(sent[3]) == CMD_RETRIES
    assert sent[3] == [k * CMD_ACK_TIMEOUT_MS for k in range(CMD_RETRIES)] and set(failed) == {2, 3}
    # an ACK ends it
    q.add(4, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0], "ARM", 0, urgent=True)
    q.acked(4, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED, 10)
    assert q.due(4, 40) == ([], [])


def test_take_over_over_a_jittery_lossy_link():
    """The take-over of a loitering fleet with telemetry and setpoints 0-2 steps late and 10 % of the telemetry
    lost, the estimator 80 ms behind: every follower joins and flies in its funnel. A join that ended in a blind
    tick (a missed set integrated without samples) was never handed to the follower table: that follower stayed
    'joining' with a zero command and flew off (551 m after 30 s)."""
    scn = short(45.0, faults=())
    rng = np.random.default_rng(0)
    pair = PeerPair(scn, GAINS, options=SupervisorOptions(set_timeout_s=0.004, estimator_lag_ms=80.0),
                    telemetry_delay=lambda k, t: int(rng.integers(0, 3)), delay=lambda k, t: int(rng.integers(0, 3)),
                    drop=lambda k, t: rng.random() < 0.1)
    m, since, _ = loiter_then_take_over(pair, scn, 5.0)
    pair.run_until(40.0)
    assert m.counters.dropped_ticks > 0                  # blind ticks happened
    joins = assert_took_over(pair, m, scn, since)
    assert len(joins) == scn.n_followers and pair.min_separation() >= scn.safe_distance_m


def test_a_silent_fleet_is_reported_again_while_the_supervisor_waits():
    """The fleet goes silent (killed, unplugged): the supervisor waits for it (one back on its clock flies on),
    so its formation clock stops and ``--duration`` cannot end the run; it said so once, after 3 s, and then
    nothing. It now repeats it every 30 s, saying that it waits and how to stop it."""
    scn = short(200.0, faults=())
    pair = PeerPair(scn, GAINS, drop=lambda k, t: t > 5.0)
    pair.run_until(75.0)
    silent = [e.text for e in pair.texts() if e.text.startswith("no telemetry for")]
    assert len(silent) == 3 and silent[0] == "no telemetry for 3 s (wall)"
    assert all("still waiting for the fleet" in text and "SIGTERM" in text for text in silent[1:])
    assert [int(text.split()[3]) for text in silent[1:]] == [34, 65]


def test_another_supervisors_heartbeat_is_said_once():
    """A second ``supervise`` listening on a port a flying supervisor's telemetry reaches (its GCS port) took the
    fleet over as "a fleet in flight" without a word; both then commanded the followers. A HEARTBEAT with our own
    sysid from elsewhere is now said, once."""
    from mavform.link.codec import MavCodec

    pair = PeerPair(short(4.0, faults=()), GAINS)
    pair.run_until(2.0)
    assert not pair.first_text("another supervisor")
    other = MavCodec(200, 191)
    beat = other.encode(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                          0, 0, mavlink.MAV_STATE_ACTIVE, 3))
    for _ in range(5):
        pair.machine.receive_datagram(beat, ("127.0.0.1", 31999), pair.t_s, 0)
    pair.run_until(3.0)
    said = [e for e in pair.texts() if "another supervisor" in e.text]
    assert len(said) == 1 and "127.0.0.1:31999" in said[0].text and said[0].severity == mavlink.MAV_SEVERITY_WARNING
    assert pair.machine.counters.errors == 0


def test_the_run_ends_at_its_duration_not_a_tick_later():
    """``demo --lockstep --duration 20``: the fleet's next sample came before the shell stopped, and was ticked:
    the log ended at 20.02 s and UAV 2's fault at 20.0 s was 'never detected' (offline: 'after the end')."""
    pair = PeerPair(short(3.0, faults=()), GAINS, duration_s=3.0)
    pair.run_until(5.0)
    m = pair.machine
    finished = [e for e in pair.events if isinstance(e, Finished)]
    assert len(finished) == 1 and finished[0].t_s == pytest.approx(3.0)
    assert m.finished and m.t_s == pytest.approx(3.0)


def test_samples_from_a_second_address_are_ignored_while_the_route_streams():
    """A probe on an unsigned link: a forger sending sysid 3's LOCAL_POSITION_NED (2 m off, one step ahead) from its
    own address moved the follower's route after 3 samples and took its setpoints; all four detectors fired, 111
    funnel violations. Now its samples are counted, the first said, and the formation flies on."""
    from mavform.link.codec import MavCodec

    pair = PeerPair(short(10.0, faults=()), GAINS)
    forger, orig = MavCodec(3, 1), pair._to_machine

    def with_forger(k, data, now_s):
        orig(k, data, now_s)
        if k != 2 or not 3.0 <= pair.t_s < 7.0:
            return
        for m in MavCodec(250, 190).decode(data):
            if m.get_type() == "LOCAL_POSITION_NED":
                for _ in range(4):              # 200 Hz against the vehicle's 50
                    fake = forger.encode(mavlink.MAVLink_local_position_ned_message(
                        m.time_boot_ms + 20, m.x + 2.0, m.y, m.z, m.vx, m.vy, m.vz))
                    pair.machine.receive_datagram(fake, ("127.0.0.1", 31000), now_s, 0)
    pair._to_machine = with_forger
    pair.run_until(10.0)
    m = pair.machine
    said = [e for e in pair.texts() if "heard from two addresses" in e.text]
    assert len(said) == 1 and "sysid 3" in said[0].text and "127.0.0.1:31000" in said[0].text
    assert m.counters.routes_moved == 0 and m.counters.foreign_source >= 4 * 150
    assert m.outbox.routes[3] == (0, pair.addr(2))
    assert not m.core.detector.detected.any() and len(m.core.funnels.violations) == 0
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) < 0.05
