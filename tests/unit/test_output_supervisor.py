"""The supervisor's outputs and its per-autopilot mode table (issue 11), through the machine and the fleet model
joined without sockets (tests/peer_pair.py), on the realistic airframe."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavform.adapters.realisable import Realisable
from mavform.core.gains import hand_gains
from mavform.link.codec import mavlink as M
from mavform.scenario import load_scenario
from mavform.supervisor import SupervisorOptions, autopilots
from mavform.supervisor.state import SupervisorError
from peer_pair import PeerPair
from sitl.autopilot import Mode
from sitl.fleet_model import FleetConfig, FleetModel


def test_mode_numbering_follows_the_heartbeat_autopilot():
    assert autopilots.set_mode_params(M.MAV_AUTOPILOT_PX4, "OFFBOARD") == (6.0, 0.0)
    assert autopilots.set_mode_params(None, "LOITER") == (4.0, 3.0)                 # not heard yet: PX4
    assert autopilots.set_mode_params(M.MAV_AUTOPILOT_ARDUPILOTMEGA, "OFFBOARD") == (15.0, 0.0)   # GUIDED
    assert autopilots.set_mode_params(M.MAV_AUTOPILOT_ARDUPILOTMEGA, "LOITER") == (12.0, 0.0)
    assert autopilots.set_mode_params(M.MAV_AUTOPILOT_ARDUPILOTMEGA, "MISSION") == (10.0, 0.0)    # AUTO
    assert autopilots.offboard_mode(M.MAV_AUTOPILOT_ARDUPILOTMEGA) == 15
    assert autopilots.describe(M.MAV_AUTOPILOT_ARDUPILOTMEGA, 15) == "GUIDED"


def test_unknown_output_is_refused():
    with pytest.raises(SupervisorError, match="px4-attitude"):
        SupervisorOptions(output="rates").check()


def test_the_default_accel_output_on_an_airframe_with_attitude_loops_is_refused_before_arming():
    """The realistic airframe flies acceleration setpoints through its attitude loops, where the paper's law
    diverges (mavform demo --airframe realistic with accel: 4.8 m of separation, 46-85 m of error). Each
    vehicle says so when a setpoint stream starts; with the output left to its default the supervisor stops in
    the warm-up, nothing armed; with --output accel asked for, it says it once and flies."""
    from mavform.supervisor.receive import ACCEL_LAGGED
    from mavform.supervisor.state import Aborted
    from sitl.vehicle import ACCEL_LAGGED_TEXT

    assert ACCEL_LAGGED_TEXT.startswith(ACCEL_LAGGED) and len(ACCEL_LAGGED) <= 50    # in the first chunk
    scn = dataclasses.replace(load_scenario(), duration_s=3.0)
    for output in (None, "accel"):
        pair = PeerPair(scn, hand_gains(), options=SupervisorOptions(set_timeout_s=0.01, output=output),
                        duration_s=3.0)
        pair.fleet = FleetModel(scn, FleetConfig(airframe="realistic"))
        pair.run_until(4.3)
        aborted = [e for e in pair.events if isinstance(e, Aborted)]
        said = [e.text for e in pair.texts() if "through its attitude loops" in e.text]
        if output is None:
            assert len(aborted) == 1 and "use --output px4-attitude (PX4)" in aborted[0].reason
            assert not any(v.autopilot.armed for v in pair.fleet.vehicles)
        else:
            assert not aborted and len(said) == 1 and "--output accel as asked" in said[0]
            assert not [e for e in pair.texts() if e.text.startswith("setpoints")]    # its echo is no command
            assert pair.machine.counters.setpoints_unmatched == 0
            assert all(v.mode is Mode.OFFBOARD for v in pair.fleet.vehicles[1:])


def test_the_demo_takes_px4_attitude_for_an_airframe_with_attitude_loops_unless_told_accel():
    from mavform.cli.options import resolve_output

    scn = load_scenario()
    assert resolve_output(scn, None, None) == ("accel", "ideal", "px4")
    assert resolve_output(scn, None, "realistic") == ("px4-attitude", "realistic", "px4")
    assert resolve_output(scn, None, "jsbsim:J3Cub") == ("px4-attitude", "jsbsim:J3Cub", "px4")
    assert resolve_output(scn, "accel", "realistic") == ("accel", "realistic", "px4")
    assert resolve_output(scn, "ardupilot-attitude", None) == ("ardupilot-attitude", "realistic", "ardupilot")


@pytest.mark.parametrize("output,autopilot,says", [
    ("ardupilot-attitude", "px4", "runs PX4 (its HEARTBEAT says so), but --output ardupilot-attitude is ArduPilot's"),
    ("ardupilot-slew", "px4", "runs PX4"),
    ("px4-attitude", "ardupilot", "runs ArduPilot (its HEARTBEAT says so), but --output px4-attitude is PX4's")])
def test_an_attitude_output_for_the_other_autopilot_is_refused_at_discovery(output, autopilot, says):
    """An attitude output speaks one autopilot's interface. Before, --output ardupilot-attitude against PX4
    vehicles armed them, had OFFBOARD refused 13 times, flew 10 s of nothing (followers in POSCTL, 100-180 m
    of "error") and exited 0. Now: refused once every vehicle is heard, before anything is armed."""
    from mavform.supervisor.state import Aborted

    scn = dataclasses.replace(load_scenario("scenarios/paper-realistic.toml"), duration_s=3.0)
    pair = PeerPair(scn, hand_gains(), options=SupervisorOptions(set_timeout_s=0.01, output=output), duration_s=3.0)
    pair.fleet = FleetModel(scn, FleetConfig(autopilot=autopilot, airframe="realistic"))
    pair.run_until(3.0)
    aborted = [e for e in pair.events if isinstance(e, Aborted)]
    assert len(aborted) == 1 and says in aborted[0].reason and "mavform-sitl with --autopilot" in aborted[0].reason
    assert not any(v.autopilot.armed for v in pair.fleet.vehicles)                # nothing was armed


@pytest.mark.parametrize("output,autopilot", [("px4-attitude", "px4"), ("ardupilot-attitude", "ardupilot")])
def test_attitude_output_flies_the_matching_profile_without_sockets(output, autopilot):
    scn = dataclasses.replace(load_scenario("scenarios/paper-realistic.toml"), duration_s=3.0)
    # no --duration: the peer pair does not stop the supervisor, which ticks nothing after its end (the last sample
    # asserted answered below is 4.28 s, after a 3 s formation that started at 1.2 s)
    pair = PeerPair(scn, hand_gains(), options=SupervisorOptions(set_timeout_s=0.01, output=output))
    pair.fleet = FleetModel(scn, FleetConfig(autopilot=autopilot, airframe="realistic"))
    pair.run_until(4.3)
    m = pair.machine
    assert m.output == output and isinstance(m.core.realisable, Realisable)
    assert m.counters.errors == 0 and m.counters.saturated_ticks > 0         # clipped, and reported
    assert all(v.mode is Mode.OFFBOARD for v in pair.fleet.vehicles[1:])       # OFFBOARD / GUIDED
    assert pair.fleet.vehicles[0].mode is Mode.MISSION                         # AUTO on ArduPlane
    assert {v.attitude_time_boot_ms for v in pair.fleet.vehicles[1:]} == {pair.fleet.time_boot_ms - 20}
    assert all(v.counters.setpoints_accepted == 0 for v in pair.fleet.vehicles[1:])   # no accel setpoint
    assert np.isfinite(m.last_result.u).all()
    # the echo of an attitude output is what the attitude realised, never the command: not a late setpoint
    assert m.counters.echo_mismatch > 0 and not [e for e in pair.texts() if "setpoints late" in e.text]


def test_accel_output_builds_no_adapter():
    scn = load_scenario()
    pair = PeerPair(scn, hand_gains(), duration_s=1.0)
    assert pair.machine.output == "accel" and pair.machine.adapter is None and pair.machine.realisable is None


def test_the_tlog_carries_the_funnels_flown_so_a_reader_given_the_file_counts_against_them(tmp_path):
    """An attitude output flies the envelope design's funnels (ρ∞ 2 m, l 0.42 s⁻¹ here), not the file's
    (0.5 m, 0.6 s⁻¹): gcs_scripts/plot_tlog, given the file, drew the paper's funnel under a demo's errors and
    showed violations that were never flown. The supervisor publishes ρ∞, l, M at each start (mf_fspec); the
    reader's bounds are then the designed ones whichever scenario it is given."""
    from mavform.supervisor.tlog import read_runlog

    scn = dataclasses.replace(load_scenario(), duration_s=4.0)
    pair = PeerPair(scn, hand_gains(), options=SupervisorOptions(set_timeout_s=0.01, output="px4-attitude"),
                    duration_s=4.0, tlog=tmp_path / "sup.tlog")
    pair.fleet = FleetModel(scn, FleetConfig(airframe="realistic"))
    pair.run_until(5.2)
    designed = pair.machine.scn
    pair.close_tlog()
    assert not np.allclose(designed.funnel.rho_inf, scn.funnel.rho_inf)
    as_flown = read_runlog(tmp_path / "sup.tlog", designed)
    given_the_file = read_runlog(tmp_path / "sup.tlog", scn)
    assert np.isfinite(as_flown.bound[-1]).all()
    np.testing.assert_allclose(given_the_file.bound, as_flown.bound, rtol=1e-6)
