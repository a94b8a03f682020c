"""What the fleet does that the supervisor must notice and say (the sans-I/O machine against the pure fleet model,
:mod:`peer_pair`): an airframe that refuses the output, a fleet larger than the scenario, a signing fleet and no
key, a vehicle that restarts, a ground station that moves or disarms the leader, a fleet of another seed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.core.gains import hand_gains
from mavform.link.codec import mavlink
from mavform.scenario import load_scenario
from mavform.supervisor.state import Finished, FState, Phase, SupervisorOptions
from peer_pair import PeerPair, short
from sitl.autopilot import Mode

GAINS = hand_gains()


@pytest.mark.parametrize("output", ["px4-attitude", "ardupilot-attitude"])
def test_an_attitude_output_refused_by_the_fleet_stops_before_arming(output, caplog):
    caplog.set_level("INFO", logger="mavform.supervisor.machine")
    """The ideal airframe refuses SET_ATTITUDE_TARGET (it takes accelerations): a supervisor that flew on would
    command a formation of aircraft flying their own guidance (8.5 m of separation in a real-time trial). It
    stops at the first refusal, before arming anything, with one line saying what to do."""
    from mavform.supervisor.state import Aborted

    from sitl.fleet_model import FleetConfig, FleetModel

    scn = short(10.0, faults=())
    pair = PeerPair(scn, GAINS, options=SupervisorOptions(set_timeout_s=0.01, output=output))
    pair.fleet = FleetModel(scn, FleetConfig(autopilot=output.split("-")[0]))     # the output's own autopilot
    pair.run_until(3.0)
    aborted = [e for e in pair.events if isinstance(e, Aborted)]
    assert len(aborted) == 1
    assert "--airframe realistic" in aborted[0].reason and "--output accel" in aborted[0].reason
    assert pair.machine.phase is not Phase.RUN and pair.machine.t_s is None
    assert not any(v.autopilot.armed for v in pair.fleet.vehicles)
    # the vehicle's 100-character refusal arrives in 50-character chunks and is logged whole, once per vehicle
    logged = [r.getMessage() for r in caplog.records if "refused: the ideal airframe" in r.getMessage()]
    assert logged and all(m.endswith("(--airframe realistic)") for m in logged), logged
    assert not any(r.getMessage().startswith("sysid 2: ies acc") for r in caplog.records)


def test_a_fleet_larger_than_the_scenario_is_said_once_and_its_extra_vehicles_left_alone():
    """mavform-sitl --followers 8 against a supervisor of the 4-follower scenario: one warning naming the extra
    sysids and the option that flies them; the four scenario followers fly, the others stay disarmed."""
    scn = short(6.0, faults=())
    pair = PeerPair(scn, GAINS, followers=8)
    pair.run_until(4.0)
    said = [e.text for e in pair.texts() if "more vehicle" in e.text]
    assert said == ["4 more vehicle(s) heard (sysid 6..9) than the scenario's 5 vehicles: not flown "
                    "(supervise --followers 8 flies a fleet that large)"]
    armed = [v.autopilot.armed for v in pair.fleet.vehicles]
    assert all(armed[:5]) and not any(armed[5:])


def test_followers_option_extends_the_scenario_as_the_fleet_does():
    import argparse

    from mavform.cli.options import load_inputs

    ns = argparse.Namespace(scenario=None, seed=None, duration=None, gains="hand", followers=8)
    inputs = load_inputs(ns)
    assert inputs.scn.n_followers == 8 and inputs.departures["followers"] == 8
    np.testing.assert_array_equal(inputs.scn.offsets_m, load_scenario().with_followers(8).offsets_m)


def test_a_signed_fleet_and_a_supervisor_without_the_key_stop_before_any_command():
    """The vehicles sign and refuse unsigned commands: without the key nothing can be armed. One Aborted that
    names the option, nothing armed (a supervisor that went on 'flew' a formation of disarmed aircraft)."""
    from mavform.supervisor.state import Aborted

    scn = short(6.0, faults=())
    pair = PeerPair(scn, GAINS, fleet_signing_key=bytes(range(32)))
    pair.run_until(3.0)
    aborted = [e for e in pair.events if isinstance(e, Aborted)]
    assert len(aborted) == 1 and "--signing-key" in aborted[0].reason
    assert pair.machine.t_s is None and not any(v.autopilot.armed for v in pair.fleet.vehicles)
    assert pair.setpoints_to == {}                           # not one command went to a vehicle


def _old_samples(pair, k: int, times_ms, addr=None) -> None:
    """LOCAL_POSITION_NED of vehicle k at ``times_ms`` (its clock begun again), from its own address."""
    from mavform.link.codec import MavCodec

    codec = MavCodec(k + 1, 1)
    for tb in times_ms:
        msg = mavlink.MAVLink_local_position_ned_message(int(tb), 0.0, 0.0, -100.0, 20.0, 0.0, 0.0)
        pair.machine.receive_datagram(codec.encode(msg), addr or pair.addr(k), pair.t_s, 0)
    pair._pump()


def test_a_fleet_restarted_under_the_supervisor_ends_the_formation_cleanly():
    """The fleet stops and starts again (time_boot_ms from 0): the supervisor's sets are the vehicles' clock, so
    the formation ends (followers told to hold) with one Aborted, and nothing of the new clock reaches the
    formation: no false alarm, no violation (a trial had 19 s blind, then 3 false alarms and 139 violations)."""
    from mavform.supervisor.state import Aborted
    from sitl.fleet_model import FleetConfig, FleetModel

    scn = short(30.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(8.0)
    m = pair.machine
    assert m.phase is Phase.RUN
    pair.fleet = FleetModel(scn, FleetConfig())           # a new fleet process: every clock from 0
    pair._last = [(v.mode, v.autopilot.armed) for v in pair.fleet.vehicles]
    pair.run_until(1.0)
    aborted = [e for e in pair.events if isinstance(e, Aborted)]
    assert len(aborted) == 1 and "the leader (sysid 1) restarted" in aborted[0].reason
    assert m.phase is Phase.HOLD and not m.core.detector.detected.any()
    assert len(m.core.funnels.violations) == 0


def test_a_follower_that_restarts_leaves_the_formation_and_a_stray_old_packet_does_not():
    scn = short(20.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(6.0)
    m = pair.machine
    _old_samples(pair, 2, [100, 100, 120, 140, 140, 160, 90])      # stray or replayed: no run of 10 newer ones
    assert not m.restarted and (m.fstate == FState.ACTIVE).all()
    _old_samples(pair, 2, range(200, 400, 20), addr=("127.0.0.1", 9999))    # a run, but not from its route
    assert not m.restarted
    _old_samples(pair, 2, [90])
    _old_samples(pair, 2, range(200, 400, 20))                       # 10 in a row, each newer: UAV 2 restarted
    assert m.restarted == {2} and m.fstate[1] == FState.LOST
    assert any("UAV 2: restarted" in t.text and "out of the formation" in t.text for t in pair.texts())
    pair.run_until(12.0)
    assert m.phase is Phase.RUN and m.fstate[1] == FState.LOST and (np.delete(m.fstate, 1) == FState.ACTIVE).all()
    assert len(m.core.funnels.violations) == 0 and not m.core.detector.detected.any()


def test_a_gcs_that_loiters_the_leader_and_resumes_its_mission_keeps_the_formation():
    """A GCS puts the leader in LOITER for 12 s, then back in MISSION. The mission resumes from where the leader
    is (sitl/guidance.py), its return to the path limited: the leader's command stays near the spiral's 4 m/s²
    (it asked 58 m/s² when the mission went on from where its reference had got to), and the formation follows
    with no funnel violation and no false alarm."""
    scn = short(40.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(8.0)
    leader_u = []
    assert pair.gcs_set_mode(0, "LOITER") == [0]
    while pair.t_s < 20.0:
        pair.step()
        leader_u.append(float(np.linalg.norm(pair.fleet.u[0])))
    assert pair.gcs_set_mode(0, "MISSION") == [0]
    while pair.t_s < 38.0:
        pair.step()
        leader_u.append(float(np.linalg.norm(pair.fleet.u[0])))
    m = pair.machine
    assert max(leader_u) <= 4.0 + 4.0 + 1e-9                 # the reference's 4 m/s² plus the limited correction
    assert len(m.core.funnels.violations) == 0 and not m.core.detector.detected.any()
    assert float(np.linalg.norm(m.last_result.h[:, :3], axis=1).max()) <= 0.5
    guidance = pair.fleet.vehicles[0].guidance
    ref_p = guidance.reference.at(pair.fleet.vehicles[0].flight_time_s - guidance.mission_offset_s)[0]
    assert float(np.linalg.norm(pair.fleet.state.position[0] - ref_p)) < 5.0     # back on its path


def test_a_leader_disarmed_by_a_gcs_holds_the_followers_and_the_duration_still_ends_the_run():
    """A GCS force-disarms the leader in flight: nothing to fly the formation on, so the followers are told to
    hold (they chased a falling or frozen leader: 2466 violating samples, 60 m errors in a trial); the leader's
    clock runs on, so --duration ends the run instead of a silent wait."""
    scn = short(30.0, faults=())
    pair = PeerPair(scn, GAINS, duration_s=20.0)
    pair.run_until(8.0)
    assert pair.gcs_arm(0, arm=False, force=True) == [0]
    pair.run_until(20.0)
    assert not any(isinstance(e, Finished) for e in pair.events)      # formation time 18.8 s
    pair.run_until(22.5)
    m = pair.machine
    assert m.phase is Phase.HOLD
    assert any("leader disarmed" in t.text for t in pair.texts())
    assert all(v.mode is Mode.LOITER for v in pair.fleet.vehicles[1:])
    assert len(m.core.funnels.violations) == 0
    assert any(isinstance(e, Finished) for e in pair.events)


@pytest.mark.parametrize("fleet_seed, autopilot", [(1, "px4"), (5, "px4"), (1, "ardupilot"), (5, "ardupilot")])
def test_a_fleet_started_with_another_seed_gets_no_made_up_truth(fleet_seed, autopilot, tmp_path):
    """Every start asks the followers their SIM_DIST_SEED: a fleet of another --seed flies another wind, so the
    run's tlog replays no true fault or wind for it (the estimate errors were against a wind that never blew).
    The INT32 answer is read as each autopilot encodes it: PX4 bytewise, ArduPilot a C cast."""
    from mavform.plant.world import fleet_faults, fleet_wind
    from mavform.supervisor.tlog import read_runlog
    from sitl.fleet_model import FleetConfig, FleetModel

    scn = short(4.0, faults=())
    pair = PeerPair(scn, GAINS, tlog=tmp_path / "sup.tlog")
    pair.fleet = FleetModel(dataclasses.replace(scn, seed=fleet_seed), FleetConfig(autopilot=autopilot))
    pair._last = [(v.mode, v.autopilot.armed) for v in pair.fleet.vehicles]
    pair.run_until(4.0)
    pair.close_tlog()
    log = read_runlog(tmp_path / "sup.tlog", scn, truth=(fleet_faults(scn), fleet_wind(scn)))
    if fleet_seed == scn.seed:
        assert log.meta["wind_seed_mismatch"] == [] and log.f_true is not None
    else:
        assert log.meta["wind_seed_mismatch"] == [1, 2, 3, 4] and log.f_true is None and log.d_true is None


def test_a_fleet_streaming_at_another_rate_is_asked_for_the_scenario_s():
    """mavform-sitl --rate-hz 25 (PX4 streams LOCAL_POSITION_NED at 30 Hz on an onboard link): the supervisor asks
    every vehicle for one sample per T (MAV_CMD_SET_MESSAGE_INTERVAL), so that no tick runs blind. Before, every
    other tick of the run was dead-reckoned, silently (500 blind ticks in 20 s of a real-time trial)."""
    from mavform.link.wire import ID_LOCAL_POSITION_NED
    from sitl.telemetry import Link

    scn = short(6.0, faults=())
    pair = PeerPair(scn, GAINS, fleet_rate_hz=25.0)
    pair.run_until(6.0)
    intervals = [v.tele.streams[Link.SUPERVISOR][ID_LOCAL_POSITION_NED].interval_ms for v in pair.fleet.vehicles]
    assert intervals == [20.0] * 5
    m = pair.machine
    assert m.phase is Phase.RUN and m.counters.dropped_ticks == 0 and m.counters.ticks > 250
    assert not [e for e in pair.texts() if "blind" in e.text]


def test_telemetry_slower_than_the_scenario_s_period_is_said_once():
    """A fleet that steps at 40 ms (its scenario's dt_s) cannot stream at the supervisor's 20 ms, whatever it is
    asked: one warning, a second after the start, naming the period that arrives, the blind ticks and both ways
    out."""
    scn = short(8.0, faults=())
    pair = PeerPair(scn, GAINS, fleet_scn=dataclasses.replace(scn, dt_s=0.04))
    pair.run_until(8.0)
    said = [e.text for e in pair.texts() if "blind" in e.text]
    assert len(said) == 1
    assert said[0].startswith("telemetry every 40 ms, not every 20 ms (the scenario's T): 49 of the first 99 ticks")
    assert "--rate-hz 50" in said[0] and "dt_s = 0.04" in said[0]
    assert pair.machine.counters.dropped_ticks > 100


def test_setpoints_that_miss_their_steps_are_said_once_and_their_end_too():
    """Every setpoint 4 steps late from 2 s to 6 s (what a fleet stepping faster than the supervisor answers
    gives: mavform-sitl --speedup 25 without --lockstep flew to 5.9 m of separation, silently): one warning for
    all four followers, once the 2 s average passes a half, and one line when they are on time again."""
    scn = short(12.0, faults=())
    pair = PeerPair(scn, GAINS, delay=lambda k, t: 4 if 3.2 <= t < 7.2 else 0)     # fleet time; t = 0 at 1.2 s
    pair.run_until(13.0)
    late = [e for e in pair.texts() if e.text.startswith("setpoints late")]
    back = [e for e in pair.texts() if e.text.startswith("setpoints on time again")]
    assert len(late) == 1
    assert late[0].text.startswith("setpoints late: UAV 1, 2, 3, 4 flew setpoints 3 or more steps old (≥ 60 ms)")
    assert "--lockstep" in late[0].text and pair.machine.counters.setpoints_stale > 4 * 150
    assert 2.0 + 1.0 < late[0].t_s < 2.0 + 2.0                  # the 2 s average passes 1/2 after 1.4 s
    assert len(back) == 1 and back[0].text == "setpoints on time again: UAV 1, 2, 3, 4"
    assert 6.0 + 2.5 < back[0].t_s < 6.0 + 3.5                  # and from 0.86 below 1/5 after 2.9 s


def test_setpoints_from_another_client_are_said_as_not_the_supervisor_s():
    """A second client (sysid 255 on the GCS link: an offboard script, a GCS) streams its own setpoints to UAV 2
    from 4 s to 6 s; the vehicle flies whichever came last, about every other step. Said as setpoints that are
    none of the supervisor's commands, naming another client (before: "setpoints late ... --lockstep", the wrong
    end to look at), for UAV 2 alone, and one line when it flies the supervisor's again."""
    from mavform.link.codec import MavCodec
    from sitl.fleet_model import Link

    pair = PeerPair(short(12.0, faults=()), GAINS)
    pair.run_until(5.2)
    other = MavCodec(255, 190)
    while pair.t_s < 7.2:                                    # fleet time; the formation's t = 0 at 1.2 s
        sp = mavlink.MAVLink_set_position_target_local_ned_message(
            pair.fleet.time_boot_ms, 3, 1, mavlink.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 3.0, 0.0, 0.0, 0, 0)
        pair.fleet.receive(2, Link.GCS, other.encode(sp), ("127.0.0.1", 14550))
        pair.step()
    pair.run_until(12.0)
    said = [e.text for e in pair.texts() if "setpoints" in e.text]
    assert len(said) == 2, said
    assert said[0].startswith("setpoints not the supervisor's: UAV 2 flew setpoints that are none of its last 8 "
                              "commands") and "another client" in said[0]
    assert said[1] == "flying the supervisor's setpoints again: UAV 2"
    assert pair.machine.counters.setpoints_unmatched > 40
    assert not pair.machine.core.funnels.violations


def test_a_follower_that_clamps_its_commands_leaves_the_formation_and_rejoins_when_put_back():
    """SIM_ACC_MAX lowered to 1 m/s² on UAV 2 from a GCS under the spiral's 4 m/s² turn: the vehicle flies every
    command clamped (its echo is the command scaled down along itself). Before, no word but "setpoints not the
    supervisor's", and the neighbours chased it: 227 funnel violations, 4.7 m of separation. Now one CRITICAL
    line, UAV 2 out of the graph and held (LOITER), the others in their funnels and apart; with its limit back
    and OFFBOARD from the GCS it rejoins."""
    scn = short(20.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.run_until(5.0)
    pair.gcs_param_set(2, "SIM_ACC_MAX", 1.0)
    pair.run_until(10.0)
    m = pair.machine
    said = [e.text for e in pair.texts() if "clamped" in e.text]
    assert len(said) == 1 and said[0].startswith("UAV 2: flies its commands clamped to 1.0 m/s²"), said
    assert "below the 4.6 m/s² the leader's path and the wind need: out of the formation" in said[0]
    assert not [e for e in pair.texts() if "setpoints" in e.text]
    assert m.fstate[1] == FState.OUT and pair.fleet.vehicles[2].mode is Mode.LOITER
    assert m.counters.clamped_out == 1 and m.counters.setpoints_clamped >= 10
    assert not m.core.funnels.violations
    assert pair.min_pair_m[np.triu_indices(5, 1)].min() > 30.0
    pair.gcs_param_set(2, "SIM_ACC_MAX", 30.0)
    assert pair.gcs_set_mode(2, "OFFBOARD") == [0]
    pair.run_until(16.0)
    assert m.fstate[1] in (FState.ACTIVE, FState.JOIN)
    assert [e for e in pair.texts() if e.text == "UAV 2: back in OFFBOARD, rejoining"]
    assert m.counters.clamped_out == 1


def test_a_limit_above_what_the_path_needs_is_said_but_not_a_take_out():
    """SIM_ACC_MAX 6 m/s² from the start: the start-up transient asks more and is clamped at most of its steps
    for a second, but 6 m/s² is above the 4.6 m/s² the spiral (4 m/s²) and the wind bound (0.6) need: one
    warning, the follower stays in the formation and converges (slower); no violation."""
    pair = PeerPair(short(12.0, faults=()), GAINS)
    pair.gcs_param_set(2, "SIM_ACC_MAX", 6.0)
    pair.run_until(12.0)
    m = pair.machine
    said = [e.text for e in pair.texts() if "clamped" in e.text]
    assert len(said) == 1 and "above the 4.6 m/s² the leader's path and the wind need: it stays" in said[0]
    assert m.counters.clamped_out == 0 and m.fstate[1] == FState.ACTIVE
    assert not m.core.funnels.violations


@pytest.mark.parametrize("steps", [0, 1, 2])
def test_setpoints_on_time_or_a_step_or_two_late_say_nothing(steps):
    """A step or two late is flown well (0.033 / 0.039 m after 5 s against 0.028 m) and is what a real-time
    link gives: the demo at --speedup 25 has half its setpoints a step late, a lossy relay most."""
    pair = PeerPair(short(8.0, faults=()), GAINS, delay=lambda k, t: steps if t > 1.5 else 0)
    pair.run_until(8.0)
    assert not [e for e in pair.texts() if "setpoints" in e.text]
    assert pair.machine.counters.setpoints_stale == 0
    assert (pair.machine.counters.echo_mismatch > 300) == (steps > 0)


def test_an_arduplane_follower_put_in_loiter_is_said_to_have_left_guided_not_offboard():
    """ArduPlane flies the formation in GUIDED: the out and rejoin texts name its modes, as its GCS does."""
    from sitl.fleet_model import FleetConfig, FleetModel

    scn = short(20.0, faults=())
    pair = PeerPair(scn, GAINS)
    pair.fleet = FleetModel(scn, FleetConfig(autopilot="ardupilot"))
    pair.run_until(5.0)
    assert pair.gcs_command(3, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 12.0, 0.0) == [0]      # LOITER 12
    pair.run_until(7.0)
    out = pair.texts_about(3, "out of the formation")
    assert out and "left GUIDED (operator or failsafe), now LOITER" in out[0].text, out
    assert pair.gcs_command(3, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 15.0, 0.0) == [0]      # GUIDED 15
    pair.run_until(9.0)
    assert pair.texts_about(3, "back in GUIDED, rejoining")
    assert not [e for e in pair.texts() if "OFFBOARD" in e.text]
