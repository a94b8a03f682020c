"""Scheduled faults as the scenario writes them: several per UAV add up in the plant at their own onsets, the
metrics report one event per fault, labelled by what it is, and never invent a detection delay."""

import dataclasses

import numpy as np
import pytest

from mavform.gains_default import default_gains
from mavform.metrics import controller_metrics, fault_metrics
from mavform.plant.physics import Faults
from mavform.plant.world import FaultSchedule, fleet_faults
from mavform.reproduce import simulate
from mavform.scenario import load_scenario

TWO_ON_ONE = """base = "paper"
[scenario]
duration_s = 24.0
[[faults]]
uav = 1
onset_s = 10.0
delta = 0.3
[[faults]]
uav = 1
onset_s = 16.0
amplitude_mps2 = [1.0, -0.5, 0.0]
[[faults]]
uav = 2
onset_s = 12.0
amplitude_mps2 = [1.5, 0.0, 0.0]
delta = 0.2
"""


@pytest.fixture
def two_on_one(tmp_path):
    path = tmp_path / "two_on_one.toml"
    path.write_text(TWO_ON_ONE)
    return load_scenario(path)


def test_two_faults_on_one_uav_both_act_at_their_own_onsets(two_on_one):
    faults = fleet_faults(two_on_one)
    assert isinstance(faults, FaultSchedule) and len(faults.layers) == 1
    u = np.full((5, 3), 2.0)                            # leader + 4 followers
    np.testing.assert_array_equal(faults.total(u, 9.9), np.zeros((5, 3)))
    np.testing.assert_allclose(faults.total(u, 12.0)[1], [-0.6, -0.6, -0.6])               # the loss alone
    np.testing.assert_allclose(faults.total(u, 20.0)[1], [-0.6 + 1.0, -0.6 - 0.5, -0.6])   # loss + step
    np.testing.assert_allclose(faults.total(u, 20.0)[2], [-0.4 + 1.5, -0.4, -0.4])         # loss+step, one fault
    assert not faults.total(u, 20.0)[[0, 3, 4]].any()
    # per-vehicle times (the SITL's flight times) agree with a scalar time
    np.testing.assert_array_equal(faults.total(u, np.full(5, 20.0)), faults.total(u, 20.0))


def test_the_row_holds_the_first_fault_and_a_live_fault_replaces_the_schedule(two_on_one):
    faults = fleet_faults(two_on_one)
    assert faults.onset[1] == 10.0 and faults.delta[1] == 0.3          # what SIM_FLT_* mirror
    faults.set(1, amplitude=(0.0, 0.0, 0.5), onset=30.0)                 # as a PARAM_SET of SIM_FLT_AZ does
    u = np.ones((5, 3))
    assert not faults.total(u, 25.0)[1].any()
    np.testing.assert_allclose(faults.total(u, 31.0)[1], [0.0, 0.0, 0.5])


def test_paper_faults_are_what_they_were():
    """One fault per UAV: no layer, the same total as the plain Faults rows."""
    scn = load_scenario()
    faults = fleet_faults(scn)
    assert faults.layers == []
    plain = Faults.none(5)
    for f in scn.faults:
        plain.set(f.uav, amplitude=f.amplitude_mps2, shape=f.shape, omega=f.omega_radps, delta=f.delta,
                  onset=f.onset_s)
    u = np.random.default_rng(0).normal(size=(5, 3))
    for t in (0.0, 10.0, 15.5, 20.0, 33.3):
        np.testing.assert_array_equal(faults.total(u, t), plain.total(u, t))


def test_metrics_one_event_per_fault_and_no_invented_delay(two_on_one):
    scn = two_on_one
    log = simulate(scn, default_gains(scn, "hand"))
    m = controller_metrics(log, scn)
    fault = m["fault"]
    assert fault["false_alarms"] == 0
    first, second, other = fault["events"]
    assert (first["kind"], second["kind"], other["kind"]) == ("loss", "step", "loss+step")
    assert first["detection"] == "detected" and 0 <= first["detect_delay_s"] < 1.0
    assert second["detection"] == "already_detected" and second["detect_delay_s"] is None
    assert other["detection"] == "detected" and other["detect_delay_s"] < 1.0
    # the second fault's magnitude is that of the total fault after its own onset (loss + step)
    after = log.t >= 16.0
    assert second["magnitude"] == pytest.approx(np.sqrt(np.mean(np.sum(log.f_true[after, 0] ** 2, axis=1))))
    assert second["magnitude"] > first["magnitude"] * 0.5
    assert m["within_certified_range"] is True and m["envelope_saturations"] == 0

    # the detector latches: detected only after the second onset, the first fault is "not_detected" and the
    # second's delay is counted from its own onset
    late = dataclasses.replace(log, detect_time=np.array([17.0, log.detect_time[1], np.nan, np.nan]))
    first, second, _ = fault_metrics(late, scn)["events"]
    assert first["detection"] == "not_detected" and first["detect_delay_s"] is None
    assert second["detection"] == "detected" and second["detect_delay_s"] == pytest.approx(1.0)
    # a detection before the UAV's first fault is a false alarm, not an "already detected"
    early = dataclasses.replace(log, detect_time=np.array([5.0, log.detect_time[1], np.nan, np.nan]))
    fm = fault_metrics(early, scn)
    assert fm["false_alarms"] == 1 and fm["events"][0]["detection"] == "not_detected"


def test_metrics_fields_not_applicable_are_null(two_on_one):
    scn = dataclasses.replace(two_on_one, duration_s=3.0)
    log = simulate(scn, default_gains(scn, "hand"))
    log.meta.pop("within_certified_range")
    log.envelope_saturations = None                     # as from a supervisor tlog (the SITL's envelope)
    m = controller_metrics(log, scn)
    assert m["per_uav"][0]["mean_abs_err_after_5s_m"] is None
    assert m["within_certified_range"] is None and m["envelope_saturations"] is None
    for ev in m["fault"]["events"]:                     # every fault starts after the run
        assert ev["detection"] == "after_end" and ev["magnitude"] is None and ev["detect_delay_s"] is None



def test_a_fault_at_the_last_sample_is_after_the_end_not_missed(two_on_one):
    """`mavform supervise --duration 20` on the paper's scenario ends at UAV 2's onset (20 s): with no sample
    after it, the fault cannot have been seen, and it is not a missed detection."""
    onset = two_on_one.faults[0].onset_s
    scn = dataclasses.replace(two_on_one, duration_s=onset)
    log = simulate(scn, default_gains(scn, "hand"))
    assert log.t[-1] == pytest.approx(onset)
    ev = fault_metrics(log, scn)["events"][0]
    assert ev["detection"] == "after_end" and ev["detect_delay_s"] is None
    longer = dataclasses.replace(two_on_one, duration_s=onset + 0.1)
    ev = fault_metrics(simulate(longer, default_gains(longer, "hand")), longer)["events"][0]
    assert ev["detection"] in ("detected", "not_detected")             # judged once samples follow the onset


def test_a_fault_inside_the_estimators_lag_at_the_end_is_after_the_end(two_on_one):
    """Over the wire the detector runs ``estimator_lag_s`` behind (80 ms in real time): a fault 1-3 samples before
    the end of a supervisor run was reported 'never detected' (an attitude output, --duration 10), though the
    detector never took a sample after it. It is judged only where the detector has seen one."""
    onset = two_on_one.faults[0].onset_s
    scn = dataclasses.replace(two_on_one, duration_s=onset + 0.06)          # 3 samples after the onset
    log = simulate(scn, default_gains(scn, "hand"))
    log.meta["estimator_lag_s"] = 0.08
    assert fault_metrics(log, scn)["events"][0]["detection"] == "after_end"
    log.meta["estimator_lag_s"] = 0.04                                      # it saw the onset's next sample
    assert fault_metrics(log, scn)["events"][0]["detection"] in ("detected", "not_detected")


GUARANTEES = """base = "paper"
[scenario]
duration_s = 14.0
[[faults]]
uav = 1
onset_s = 8.0
amplitude_mps2 = [2.0, -1.0, 0.0]
[[faults]]
uav = 2
onset_s = 8.0
amplitude_mps2 = [0.3, 0.0, 0.0]
[[faults]]
uav = 3
onset_s = 8.0
delta = 0.3
[[faults]]
uav = 3
onset_s = 11.0
amplitude_mps2 = [3.0, 0.0, 0.0]
"""


def test_a_step_carries_the_detection_time_the_detector_guarantees_and_meets_it(tmp_path):
    """metrics.json and the summary say, for a UAV's first fault when it is a step, the size above which a step is
    seen for every wind within d̄ and the time within which this one is (docs/control.md); the run meets it."""
    from mavform.cli.runfolder import summary_table
    from mavform.core.detection import step_detection_level, step_detection_time

    path = tmp_path / "g.toml"
    path.write_text(GUARANTEES)
    scn = load_scenario(path)
    log = simulate(scn, default_gains(scn, "hand"))
    big, small, loss, second = fault_metrics(log, scn)["events"]
    args = (scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s)
    level = step_detection_level(*args)
    assert 2.0 * scn.disturbance.d_bar_mps2 < level < 2.1 * scn.disturbance.d_bar_mps2      # ≈ 2.03 d̄ (ERRATA 6)
    assert big["guaranteed_level_mps2"] == small["guaranteed_level_mps2"] == pytest.approx(level)
    within = step_detection_time(*args, float(np.hypot(2.0, 1.0)))
    assert 0.0 < within < 0.5 and big["guaranteed_detection_s"] == pytest.approx(within)
    assert big["detection"] == "detected" and big["detect_delay_s"] <= within
    assert small["guaranteed_detection_s"] is None                  # 0.3 m/s² is below the level: nothing promised
    for ev in (loss, second):       # a loss, and a step after an earlier fault of its UAV: no guarantee said
        assert ev["guaranteed_level_mps2"] is None and ev["guaranteed_detection_s"] is None
    text = summary_table({"proposed": controller_metrics(log, scn)})
    assert f"UAV 1 step      at   8.0 s: detected after {big['detect_delay_s']:.2f} s (guaranteed within " \
           f"{within:.2f} s)" in text
    assert f"(a step below the {level:.2f} m/s² a detection is guaranteed for)" in text
