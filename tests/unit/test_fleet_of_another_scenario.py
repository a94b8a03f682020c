"""A fleet of another scenario than the supervisor's (mavform-sitl started with another --scenario, or changed
from a GCS), peer pair, lockstep, no socket:

* the SITL's wind bound, a contract with the scenario (FleetEvents.vehicle_param): a fleet whose SIM_DIST_MAX is
  above the scenario's d̄ is said, at the start and when a GCS changes it; a fleet of the same scenario is not;
* a fleet whose scheduled faults are not the scenario's (read_runlog's ``fault_schedule_mismatch``): its
  followers are judged against the faults it announced, not against the file's.
"""

from __future__ import annotations

import dataclasses

from mavform.core.gains import hand_gains
from mavform.metrics import fault_metrics
from mavform.plant.world import fleet_faults, fleet_wind
from mavform.scenario_model import FaultSpec
from mavform.supervisor.tlog import read_runlog
from peer_pair import PeerPair, short

WIND_TEXT = "its wind bound SIM_DIST_MAX"


def _windy(scn, d_bar: float):
    return dataclasses.replace(scn, disturbance=dataclasses.replace(scn.disturbance, d_bar_mps2=d_bar))


def test_a_fleet_of_a_windier_scenario_is_said_for_every_follower_before_its_first_alarm():
    scn = short(3.0, faults=[])
    pair = PeerPair(scn, hand_gains(), fleet_scn=_windy(scn, 1.5))
    pair.run_until(4.2)
    for uav in range(1, scn.n_followers + 1):
        warned = pair.texts_about(uav, WIND_TEXT)
        assert len(warned) == 1, (uav, [t.text for t in pair.texts()])
        assert "1.5 m/s² is above this scenario's d̄ 0.6 m/s²" in warned[0].text
        alarms = pair.texts_about(uav, "fault detected")
        assert all(a.t_s >= warned[0].t_s for a in alarms)
    assert pair.machine.windy == {1, 2, 3, 4}            # what the run folder's summary names


def test_the_fleet_of_the_scenario_is_not_warned_of():
    scn = short(3.0, faults=[])
    pair = PeerPair(scn, hand_gains())
    pair.run_until(4.2)
    assert not [t for t in pair.texts() if "SIM_DIST_MAX" in t.text]
    assert pair.first_text("formation start") is not None


def test_a_gcs_that_raises_the_wind_bound_is_said_and_the_way_back_too():
    scn = short(6.0, faults=[])
    pair = PeerPair(scn, hand_gains())
    pair.run_until(3.0)
    pair.gcs_param_set(4, "SIM_DIST_MAX", 2.0)
    pair.gcs_param_set(4, "SIM_DIST_MAX", 2.0)        # the same value again: said once
    pair.run_until(4.0)
    pair.gcs_param_set(4, "SIM_DIST_MAX", 0.6)
    pair.gcs_param_set(3, "SIM_DIST_MAX", 0.3)         # a calmer fleet: nothing to say
    pair.run_until(5.0)
    wind = pair.texts_about(4, "SIM_DIST_MAX")
    assert [("above" in t.text, "again" in t.text) for t in wind] == [(True, False), (False, True)]
    assert wind[0].t_s < wind[1].t_s
    assert not [t for uav in (1, 2, 3) for t in pair.texts_about(uav, "SIM_")]


def _step(uav: int, onset_s: float) -> FaultSpec:
    return FaultSpec(uav=uav, onset_s=onset_s, amplitude_mps2=(2.0, 1.0, 0.0), shape=("const",) * 3,
                     omega_radps=(0.0,) * 3, delta=0.0)


def _flown(tmp_path, scn, fleet_scn):
    pair = PeerPair(scn, hand_gains(), tlog=tmp_path / "sup.tlog", fleet_scn=fleet_scn)
    pair.run_until(1.2 + scn.duration_s)
    pair.close_tlog()
    log = read_runlog(tmp_path / "sup.tlog", scn, truth=(fleet_faults(scn), fleet_wind(scn)))
    return log, fault_metrics(log, scn)


def test_a_fleet_with_other_faults_is_judged_by_the_faults_it_flew(tmp_path):
    """The supervisor's scenario has a step on UAV 1 at 2 s; the fleet's, one on UAV 4 at 1.5 s. Before, the
    detection of UAV 4's real fault was a "false alarm" and UAV 1's fault that never acted "never detected"."""
    scn = short(4.0, faults=[_step(1, 2.0)])
    log, fm = _flown(tmp_path, scn, dataclasses.replace(scn, faults=(_step(4, 1.5),)))
    assert log.meta["fault_schedule_mismatch"] == [{"uav": 1, "announced_s": None, "scenario_s": 2.0},
                                                   {"uav": 4, "announced_s": 1.5, "scenario_s": None}]
    assert log.f_true is None                     # the file's replay is not what was flown
    assert fm["false_alarms"] == 0
    [ev] = fm["events"]
    assert (ev["uav"], ev["kind"], ev["onset_run_s"], ev["detection"]) == (4, "announced", 1.5, "detected")
    assert 0 < ev["detect_delay_s"] < 0.5


def test_a_fleet_of_the_scenario_s_faults_is_judged_by_the_file(tmp_path):
    scn = short(4.0, faults=[_step(1, 2.0), _step(4, 1.5)])
    log, fm = _flown(tmp_path, scn, None)
    assert log.meta["fault_schedule_mismatch"] == [] and log.f_true is not None
    assert [(ev["uav"], ev["kind"], ev["detection"]) for ev in fm["events"]] == [(1, "step", "detected"),
                                                                               (4, "step", "detected")]
    assert fm["false_alarms"] == 0


def test_plot_tlog_says_why_the_truth_is_missing(tmp_path):
    """It said "the supervisor took over a flying fleet, mf_armed = 0" of a fleet this supervisor had armed."""
    import subprocess
    import sys
    from pathlib import Path

    scn = short(4.0, faults=[_step(1, 2.0)])
    _flown(tmp_path, scn, dataclasses.replace(scn, faults=(_step(4, 1.5),)))
    script = Path(__file__).resolve().parents[2] / "gcs_scripts" / "plot_tlog"
    as_file = tmp_path / "supervisor.toml"         # the supervisor's scenario, as a file
    as_file.write_text('base = "paper"\n[scenario]\nduration_s = 4.0\n[[faults]]\nuav = 1\nonset_s = 2.0\n'
                       'amplitude_mps2 = [2.0, 1.0, 0.0]\nshape = ["const", "const", "const"]\n')
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "sup.tlog"), "--out", str(tmp_path / "f"),
                           "--scenario", str(as_file)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert ("missing: the fault truth f + d (the scheduled faults the fleet announced for UAV 1, 4 are not this "
            "scenario's: give --scenario the fleet's)") in proc.stdout
