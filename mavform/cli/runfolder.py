"""A run folder: where it goes (:func:`new_run_dir`), what it holds (:func:`write_run_folder`: metrics.json,
DESIGN §7, and the figures) and the summary printed at the end of a run (:func:`summary_table`).

Written by ``reproduce`` (three controllers, offline) and by ``demo`` / ``supervise`` (the proposed controller,
from the supervisor's tlog) the same way.

Not in :mod:`mavform.runlog`: that module holds the :class:`~mavform.runlog.RunLog` arrays that the metrics, the
figures and the tlog reader are built on, so a writer that uses them there would make an import cycle.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from mavform.errors import MavformError
from mavform.metrics import controller_metrics
from mavform.runlog import RunLog

METRICS_JSON = "metrics.json"
GAINS_JSON = "gains.json"
SUPERVISOR_TLOG = "supervisor.tlog"


def new_run_dir(kind: str, root: Path = Path("runs")) -> Path:
    """A new, not yet existing folder ``runs/<kind>-<local time>[-k]`` for a run's outputs."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = root / f"{kind}-{stamp}"
    k = 1
    while path.exists():
        path = root / f"{kind}-{stamp}-{k}"
        k += 1
    return path


def make_run_dir(out: str | Path | None, kind: str) -> Path:
    """The folder ``out`` (without it, :func:`new_run_dir`), created if need be; an ``out`` that is a file, or that
    cannot be created, is an error naming ``--out``."""
    path = new_run_dir(kind) if out is None else Path(out)
    _check_out(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MavformError(f"--out {path}: cannot create the folder ({exc.strerror})") from None
    return path


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise MavformError(f"--out {out}: exists and is not a folder")


def claim_run_dir(out: str | Path | None, kind: str) -> tuple[Path, str | None]:
    """The folder of a new run, created: ``out`` if it does not exist or is empty, else — a run folder is never
    overwritten — ``out-2``, ``out-3`` … (the first that does not exist yet); without ``out``
    :func:`new_run_dir`. Returns the folder and, when it is not ``out``, a note saying why."""
    if out is None:
        path = new_run_dir(kind)
        path.mkdir(parents=True, exist_ok=True)
        return path, None
    out = Path(out)
    _check_out(out)
    if out.is_dir() and not any(out.iterdir()):
        return out, None
    try:
        if not out.exists():
            try:
                out.mkdir(parents=True)
                return out, None
            except FileExistsError:         # another run took it meanwhile
                pass
        k = 2
        while True:
            path = out.with_name(f"{out.name}-{k}")
            try:
                path.mkdir(parents=True)
            except FileExistsError:
                k += 1
                continue
            return path, f"--out {out} is not empty (a run folder is never overwritten): this run is in {path}"
    except OSError as exc:
        raise MavformError(f"--out {out}: cannot create the folder ({exc.strerror})") from None


def write_run_folder(out_dir: Path, scn, logs: dict[str, RunLog], *, gains_source: str, extra: dict,
                     figures: bool = True) -> dict:
    """metrics.json for the controllers in ``logs`` (name → RunLog; ``"proposed"`` gives ``t_final_s``), then
    the figures unless ``figures`` is False. ``extra`` goes into the document between the gains and the
    controllers. Returns the document, with the figure paths under ``"figures"`` and each controller's first
    detection per UAV (s on the run's clock, None: none) under ``"detect_time_s"`` (neither in the file)."""
    metrics = {name: controller_metrics(log, scn) for name, log in logs.items()}
    doc = {"scenario": scn.name, "seed": scn.seed, "t_final_s": float(logs["proposed"].t[-1]),
           "gains": gains_source, **extra, "controllers": metrics}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / METRICS_JSON).write_text(json.dumps(doc, indent=2))
    doc["detect_time_s"] = {name: None if log.detect_time is None else
                            [float(td) if math.isfinite(td) else None for td in log.detect_time]
                            for name, log in logs.items()}
    if figures:
        from mavform.report import write_figures   # matplotlib is loaded only when figures are drawn

        doc["figures"] = [str(p) for p in write_figures(logs, scn, out_dir, metrics)]
    return doc


#: how a normal run places a fault's onset (on the run's clock already): its summary line is the scenario's onset
_RUN_CLOCKS = (None, "run", "flight time = run time")


def _num(x: float) -> str:
    return f"{x:.1f}".replace("-", "−")


def _judged_from(ev: dict) -> float | None:
    """When the metrics judge detection of ``ev`` from, on the run's clock (mavform/metrics.py ``_Fault.start_s``):
    None for an onset not placed, inf for one after the run."""
    if ev.get("onset_clock") in _RUN_CLOCKS:
        return ev["onset_s"]
    if ev.get("detection") == "onset_unknown":
        return None
    if ev.get("onset_run_s") is not None:
        return max(ev["onset_run_s"], 0.0)
    return 0.0 if ev.get("active_at_start") else float("inf")


def _guaranteed(ev: dict) -> str:
    """`` (guaranteed within 0.14 s)`` for a step the detector guarantees, `` (below the 1.22 m/s² a detection is
    guaranteed for)`` for one it does not, else nothing (metrics ``guaranteed_*``, docs/control.md)."""
    level, within = ev.get("guaranteed_level_mps2"), ev.get("guaranteed_detection_s")
    if level is None:
        return ""
    if within is None:
        return f" (a step below the {level:.2f} m/s² a detection is guaranteed for)"
    return f" (guaranteed within {within:.2f} s)"


def _fault_where(ev: dict) -> str:
    """An event's fault and its onset: the scenario's (= the run's clock) in a normal run; at a take-over
    (``onset_clock`` other than the run's) on the run's clock where the metrics placed it, else in the vehicle's
    flight time, which schedules it (docs/supervisor.md "Fault onsets at a take-over")."""
    label = f"UAV {ev['uav']} {ev['kind']:9s}"
    if ev.get("onset_clock") in _RUN_CLOCKS:
        return f"{label} at {ev['onset_s']:5.1f} s"
    live = ev["kind"].startswith("live")
    if ev.get("active_at_start"):
        if ev.get("onset_run_s") is not None:
            return f"{label} (active at the start, onset {_num(ev['onset_run_s'])} s on the run's clock)"
        return f"{label} (active at the start, onset before it" + (
            ")" if live else f", at {_num(ev['onset_s'])} s of its flight time)")
    if ev.get("onset_run_s") is not None:
        return (f"{label} at {ev['onset_run_s']:5.1f} s on the run's clock "
                f"({_num(ev['onset_s'])} s of its flight time)")
    return f"{label} at {ev['onset_s']:5.1f} s of its flight time"


def _unplaced(ev: dict, events: list, detect_time_s) -> str:
    """What an ``onset_unknown`` event's line says: that, and — on its UAV's first such event, when the detection
    times are given — the UAV's detection if the metrics attributed it to no fault (before the UAV's first fault
    judged: one of ``unattributed_detections``), or that it has none."""
    text = "onset unknown (no fault clock)"
    same = [e for e in events if e["uav"] == ev["uav"]]
    if detect_time_s is None or len(detect_time_s) < ev["uav"] \
            or next(e for e in same if e["detection"] == "onset_unknown") is not ev:
        return text
    td = detect_time_s[ev["uav"] - 1]
    if td is None:
        return text + ": no detection"
    starts = [s for s in map(_judged_from, same) if s is not None]
    if td < min(starts, default=float("inf")):
        return text + f": a detection at {td:.1f} s not attributed"
    return text


def summary_table(metrics: dict, detect_time_s: dict | None = None) -> str:
    """The per-controller table and the fault-detection lines of ``metrics`` (controller → DESIGN §7 dict), as
    metrics.json's fault events say them (a take-over's too: ``active_at_start``, ``onset_run_s``,
    ``"onset_unknown"``, ``unattributed_detections``). ``detect_time_s`` (controller → each UAV's first detection
    on the run's clock or None, :func:`write_run_folder`'s document) names an unattributed detection's time."""
    short = any(p["mean_abs_err_after_5s_m"] is None for m in metrics.values() for p in m["per_uav"])
    keys = ("mean_abs_err_m", "max_abs_err_m") if short else ("mean_abs_err_after_5s_m", "max_abs_err_after_5s_m")
    window = "over the run" if short else "after 5 s"
    lines = [f"{'controller':24s} {'settle[s]':>9s} {'viol':>5s} {'minsep[m]':>9s}   per-UAV mean/max error {window} [m]"]
    for name, m in metrics.items():
        errs = "  ".join(f"{p[keys[0]]:.3f}/{p[keys[1]]:.3f}" for p in m["per_uav"])
        settle = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.2f}"
        lines.append(f"{name:24s} {settle:>9s} {m['funnel_violations']:5d} {m['min_separation_m']:9.1f}   {errs}")
        held = [f"UAV {p['id']} {p['outside_funnel_after_5s_s']:.1f} s" for p in m["per_uav"]
                if not short and (p.get("outside_funnel_after_5s_s") or 0.0) >= 0.05]
        if held:                        # a follower the operator held, or one joining: its errors are not the law's
            lines.append(f"{'':24s} (after 5 s out of its funnel, out of the formation or joining, and in these "
                         f"errors: {', '.join(held)})")
    prop = metrics.get("proposed")
    if prop:
        fault = prop["fault"]
        unattributed = fault.get("unattributed_detections") or 0
        lines.append(f"\nfault detection (γ = {fault['threshold']:.3f}): false alarms {fault['false_alarms']}"
                     + (f", unattributed detections {unattributed} (a fault onset unknown)" if unattributed else ""))
        for ev in fault["events"]:
            where, detection = _fault_where(ev), ev.get("detection")
            if detection == "onset_unknown":
                lines.append(f"  {where}: {_unplaced(ev, fault['events'], (detect_time_s or {}).get('proposed'))}")
                continue
            if detection == "after_end" or (detection is None and ev["magnitude"] is None):
                lines.append(f"  {where}: after the end of the run")
                continue
            if detection == "already_detected":
                seen = "already detected (an earlier fault of this UAV)"
            else:
                seen = "never detected" if ev["detect_delay_s"] is None else f"detected after {ev['detect_delay_s']:.2f} s"
                seen += _guaranteed(ev)
                outside = ev.get("outside_funnel_s") or 0.0
                if outside >= 0.05:             # the delay is not the detector's alone: say whose
                    seen += f" ({outside:.1f} s of it out of its funnel: out of the formation or joining)"
            if ev["magnitude"] is None:             # no true fault to compare with (a take-over's run)
                lines.append(f"  {where}: {seen}")
                continue
            rms = ev["estimate_rms_after_detect"]
            if rms is None:
                rel = "n/a"
            elif ev["magnitude"] > 0:
                rel = f"{rms:.3f} m/s² ({rms / ev['magnitude']:.0%} of {ev['magnitude']:.2f})"
            else:                                   # a fault that never grew (a loss on a zero command)
                rel = f"{rms:.3f} m/s² (of a fault of size 0)"
            lines.append(f"  {where}: {seen}; estimate RMS vs f+d {rel}")
        trig = prop["event_trigger"]
        gap = "n/a" if trig["min_interval_s"] is None else f"{trig['min_interval_s']:.3f} s"
        lines.append("observer events: " + ", ".join(f"{f:.0%}" for f in trig["fraction_of_samples"])
                     + f" of samples ({trig['rule']} rule), min interval {gap}")
    return "\n".join(lines)
