"""The summary printed at the end of a run (mavform/cli/runfolder.py ``summary_table``) says what metrics.json's
fault events say: a normal run's lines as they always were, a take-over's faults on the run's clock (active at
the start, an onset not placed, unattributed detections) — docs/supervisor.md "Fault onsets at a take-over"."""

import pytest

from mavform.cli.runfolder import summary_table


def _metrics(events: list, false_alarms: int = 0, unattributed: int = 0) -> dict:
    return {"proposed": {
        "per_uav": [{"id": i + 1, "mean_abs_err_m": 0.01, "max_abs_err_m": 0.03, "mean_abs_err_after_5s_m": 0.004,
                     "max_abs_err_after_5s_m": 0.028} for i in range(4)],
        "settle_time_s": 0.94, "min_separation_m": 36.6, "funnel_violations": 0,
        "fault": {"false_alarms": false_alarms, "unattributed_detections": unattributed, "threshold": 0.1333,
                  "events": events},
        "event_trigger": {"fraction_of_samples": [0.2, 0.19, 0.17, 0.2], "rule": "dynamic", "min_interval_s": 0.04}}}


def _event(uav, kind, onset_s, detection, delay=None, *, onset_run_s=None, active=None, clock, magnitude=None,
           rms=None):
    return {"uav": uav, "kind": kind, "onset_s": onset_s, "onset_run_s": onset_run_s, "active_at_start": active,
            "onset_clock": clock, "magnitude": magnitude, "detection": detection, "detect_delay_s": delay,
            "estimate_rms_after_detect": rms, "estimate_rms_vs_fault": rms}


def _fault_lines(text: str) -> list[str]:
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("fault detection"))
    return lines[start:-1]


RUN = "flight time = run time"


def test_a_normal_run_prints_what_it_always_printed():
    events = [_event(1, "step", 10.0, "detected", 0.02, onset_run_s=10.0, active=False, clock=RUN,
                     magnitude=2.69, rms=0.104),
              _event(2, "loss", 20.0, "after_end", onset_run_s=20.0, active=False, clock=RUN),
              _event(3, "loss+sine", 15.0, "already_detected", onset_run_s=15.0, active=False, clock=RUN,
                     magnitude=2.1, rms=0.137),
              _event(4, "live step", 3.5, "not_detected", onset_run_s=3.5, active=False, clock="run",
                     magnitude=0.0)]
    assert _fault_lines(summary_table(_metrics(events, false_alarms=1))) == [
        "fault detection (γ = 0.133): false alarms 1",
        "  UAV 1 step      at  10.0 s: detected after 0.02 s; estimate RMS vs f+d 0.104 m/s² (4% of 2.69)",
        "  UAV 2 loss      at  20.0 s: after the end of the run",
        "  UAV 3 loss+sine at  15.0 s: already detected (an earlier fault of this UAV); "
        "estimate RMS vs f+d 0.137 m/s² (7% of 2.10)",
        "  UAV 4 live step at   3.5 s: never detected; estimate RMS vs f+d n/a"]


def test_metrics_without_the_take_over_fields_print_as_before():
    old = {"uav": 2, "kind": "loss", "onset_s": 20.0, "magnitude": None, "detect_delay_s": None,
           "estimate_rms_after_detect": None, "estimate_rms_vs_fault": None}
    assert _fault_lines(summary_table(_metrics([old])))[1] == "  UAV 2 loss      at  20.0 s: after the end of the run"


TAKEOVER = [
    _event(1, "step", 4.0, "detected", 0.06, onset_run_s=-12.3, active=True, clock="vehicle's activation announcement"),
    _event(2, "step", 4.0, "detected", 0.04, active=True, clock="fault parameters at the start"),
    _event(3, "step", 11.0, "detected", 0.05, onset_run_s=3.2, active=False, clock="vehicle's activation announcement"),
    _event(4, "loss", 15.0, "onset_unknown", clock="unknown"),
    _event(4, "loss+sine", 40.0, "onset_unknown", clock="unknown"),
    _event(2, "loss", 90.0, "after_end", active=False, clock="flight time <= time_boot"),
    _event(1, "live step", 0.0, "detected", 0.0, active=True, clock="fault parameters at the start"),
]


def test_a_take_over_prints_its_faults_on_the_run_clock():
    """No fault reads "after the end of the run" but the one after the end, none is a false alarm; the take-over's
    run has no true fault (magnitude None), so no estimate RMS."""
    assert _fault_lines(summary_table(_metrics(TAKEOVER, unattributed=1))) == [
        "fault detection (γ = 0.133): false alarms 0, unattributed detections 1 (a fault onset unknown)",
        "  UAV 1 step      (active at the start, onset −12.3 s on the run's clock): detected after 0.06 s",
        "  UAV 2 step      (active at the start, onset before it, at 4.0 s of its flight time): detected after 0.04 s",
        "  UAV 3 step      at   3.2 s on the run's clock (11.0 s of its flight time): detected after 0.05 s",
        "  UAV 4 loss      at  15.0 s of its flight time: onset unknown (no fault clock)",
        "  UAV 4 loss+sine at  40.0 s of its flight time: onset unknown (no fault clock)",
        "  UAV 2 loss      at  90.0 s of its flight time: after the end of the run",
        "  UAV 1 live step (active at the start, onset before it): detected after 0.00 s"]


def test_an_unattributed_detection_is_named_with_its_time():
    """With the detection times (write_run_folder's document, as print_summary passes them): UAV 4's detection
    at 1.2 s is on its first unplaced fault's line only; a UAV with no detection says so."""
    lines = _fault_lines(summary_table(_metrics(TAKEOVER, unattributed=1),
                                       {"proposed": [0.06, 0.04, 3.25, 1.2]}))
    assert lines[4] == ("  UAV 4 loss      at  15.0 s of its flight time: onset unknown (no fault clock): "
                        "a detection at 1.2 s not attributed")
    assert lines[5] == "  UAV 4 loss+sine at  40.0 s of its flight time: onset unknown (no fault clock)"
    unknown_late = [_event(1, "step", 4.0, "detected", 0.06, onset_run_s=2.0, active=False,
                           clock="vehicle's activation announcement"),
                    _event(1, "loss", 30.0, "onset_unknown", clock="unknown"),
                    _event(2, "loss", 30.0, "onset_unknown", clock="unknown")]
    lines = _fault_lines(summary_table(_metrics(unknown_late), {"proposed": [2.06, None, None, None]}))
    assert lines[2] == "  UAV 1 loss      at  30.0 s of its flight time: onset unknown (no fault clock)"
    assert lines[3] == "  UAV 2 loss      at  30.0 s of its flight time: onset unknown (no fault clock): no detection"


@pytest.mark.parametrize("lockstep, wall_s, said", [(False, 2.4, True), (False, 0.9, False), (True, 2.4, False)])
def test_a_speedup_the_machine_could_not_give_is_said(monkeypatch, capsys, lockstep, wall_s, said):
    """demo --speedup 60 flew 40 s in 2.4 s (16.7x) and said only the wall time."""
    from pathlib import Path

    from mavform.cli import live

    monkeypatch.setattr(live, "summary_table", lambda *a, **k: "")
    link = {"ticks": 2064, "samples_missing": 0, "samples_dropped": 0, "errors": 0}
    doc = {"t_final_s": 40.1, "speedup": 60.0, "lockstep": lockstep, "controllers": {"proposed": {}}, "link": link}
    live.print_summary(doc, Path("out"), wall_s)
    out = capsys.readouterr().out
    assert ("--speedup 60 asked, 16.7x reached" in out) == said, out


@pytest.mark.parametrize("formations", [1, 2, 3])
def test_a_restarted_formation_says_the_metrics_are_of_the_first(monkeypatch, capsys, formations):
    """A real-time supervisor starved at load 6 lost the leader after 1 s and restarted: it flew 6 s and printed
    "flew 1.0 s in 9.0 s wall", the first formation's time, as if that were the flight."""
    from pathlib import Path

    from mavform.cli import live

    monkeypatch.setattr(live, "summary_table", lambda *a, **k: "")
    link = {"ticks": 493, "samples_missing": 0, "samples_dropped": 0, "errors": 0}
    doc = {"t_final_s": 1.0, "speedup": 1.0, "lockstep": False, "formations": formations,
           "controllers": {"proposed": {}}, "link": link}
    live.print_summary(doc, Path("out"), 9.0)
    out = capsys.readouterr().out
    if formations == 1:
        assert "flew 1.0 s in 9.0 s wall" in out and "restarted" not in out, out
    else:
        times = "time" if formations == 2 else "times"
        assert f"the formation restarted {formations - 1} {times} (" in out, out
        assert "the first formation flew 1.0 s (9.0 s wall in all);" in out, out


def test_a_delay_spent_out_of_the_funnel_is_said_whose_it_is():
    """An ArduPlane follower loitered by a GCS 0.4 s before its fault and given back 9.8 s later was reported as
    'detected after 10.04 s', a detector's delay; it was found 0.3 s after it was flown again."""
    held = {**_event(3, "loss+sine", 15.0, "detected", 10.04, onset_run_s=15.0, active=False, clock=RUN),
            "outside_funnel_s": 10.0}
    flown = {**_event(1, "step", 10.0, "detected", 0.1, onset_run_s=10.0, active=False, clock=RUN),
             "outside_funnel_s": 0.0}
    lines = _fault_lines(summary_table(_metrics([flown, held])))
    assert lines[1] == "  UAV 1 step      at  10.0 s: detected after 0.10 s"
    assert lines[2] == ("  UAV 3 loss+sine at  15.0 s: detected after 10.04 s (10.0 s of it out of its funnel: "
                        "out of the formation or joining)")


def test_the_time_out_of_the_funnel_counts_the_samples_in_the_window_only():
    import numpy as np

    from mavform.metrics import _outside_funnel_s

    t = np.arange(0.0, 30.0, 0.02)
    flown = (t < 14.62) | (t >= 29.88)              # out at 14.62 s, joining from 24.78 s, in its funnel at 29.88 s
    assert _outside_funnel_s(t, flown, 15.0, 25.12) == pytest.approx(10.12, abs=0.021)
    assert _outside_funnel_s(t, flown, 5.0, 5.1) == 0.0
    assert _outside_funnel_s(t, np.ones_like(flown), 15.0, 25.12) == 0.0


def test_errors_that_include_time_out_of_the_funnel_are_marked():
    """The same trial: UAV 3's 5.7 / 29.0 m after 5 s were 15.3 s of LOITER and its join, printed as the law's."""
    metrics = _metrics([])
    per_uav = metrics["proposed"]["per_uav"]
    for p, outside in zip(per_uav, (0.0, None, 15.3, 0.02)):
        p["outside_funnel_after_5s_s"] = outside
    lines = summary_table(metrics).splitlines()
    assert lines[2].strip() == ("(after 5 s out of its funnel, out of the formation or joining, and in these "
                                "errors: UAV 3 15.3 s)")
    for p in per_uav:
        p["outside_funnel_after_5s_s"] = 0.0
    assert not summary_table(metrics).splitlines()[2].strip().startswith("(after 5 s")


@pytest.mark.parametrize("false_alarms", [0, 4])
def test_false_alarms_of_a_fleet_windier_than_the_scenario_are_tied_to_its_warning(monkeypatch, capsys,
                                                                                    false_alarms):
    """The warnings came at t = 0 and the summary's "false alarms 4" many lines later, unexplained."""
    from pathlib import Path

    from mavform.cli import live

    monkeypatch.setattr(live, "summary_table", lambda *a, **k: "")
    link = {"ticks": 300, "samples_missing": 0, "samples_dropped": 0, "errors": 0}
    doc = {"t_final_s": 6.0, "controllers": {"proposed": {"fault": {"false_alarms": false_alarms}}}, "link": link,
           "wind_bound_above_d_bar": [1, 3]}       # what supervisor_run_folder records from the machine
    live.print_summary(doc, Path("out"), 1.0)
    said = [line for line in capsys.readouterr().out.splitlines() if "wind bound" in line]
    assert said == ([] if not false_alarms else [
        "  (false alarms: the fleet's wind bound of UAV 1, 3 was above this scenario's d̄, for which the threshold "
        "is made: alarms are expected there)"])
