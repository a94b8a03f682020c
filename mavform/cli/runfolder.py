"""A run folder: where it goes (:func:`new_run_dir`), what it holds (:func:`write_run_folder`: metrics.json,
DESIGN §7, and the figures) and the summary printed at the end of a run (:func:`summary_table`).

Written by ``reproduce`` (three controllers, offline) and by ``demo`` / ``supervise`` (the proposed controller,
from the supervisor's tlog) the same way.

Not in :mod:`mavform.runlog`: that module holds the :class:`~mavform.runlog.RunLog` arrays that the metrics, the
figures and the tlog reader are built on, so a writer that uses them there would make an import cycle.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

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


def claim_run_dir(out: str | Path | None, kind: str) -> tuple[Path, str | None]:
    """The folder of a new run, created: ``out`` if it does not exist or is empty, else — a run folder is never
    overwritten — ``out-2``, ``out-3`` … (the first that does not exist yet); without ``out``
    :func:`new_run_dir`. Returns the folder and, when it is not ``out``, a note saying why."""
    if out is None:
        path = new_run_dir(kind)
        path.mkdir(parents=True, exist_ok=True)
        return path, None
    out = Path(out)
    if out.is_dir() and not any(out.iterdir()):
        return out, None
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


def write_run_folder(out_dir: Path, scn, logs: dict[str, RunLog], *, gains_source: str, extra: dict,
                     figures: bool = True) -> dict:
    """metrics.json for the controllers in ``logs`` (name → RunLog; ``"proposed"`` gives ``t_final_s``), then
    the figures unless ``figures`` is False. ``extra`` goes into the document between the gains and the
    controllers. Returns the document, with the figure paths under ``"figures"`` (not in the file)."""
    metrics = {name: controller_metrics(log, scn) for name, log in logs.items()}
    doc = {"scenario": scn.name, "seed": scn.seed, "t_final_s": float(logs["proposed"].t[-1]),
           "gains": gains_source, **extra, "controllers": metrics}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / METRICS_JSON).write_text(json.dumps(doc, indent=2))
    if figures:
        from mavform.report import write_figures   # matplotlib is loaded only when figures are drawn

        doc["figures"] = [str(p) for p in write_figures(logs, scn, out_dir, metrics)]
    return doc


def summary_table(metrics: dict) -> str:
    """The per-controller table and the fault-detection lines of ``metrics`` (controller → DESIGN §7 dict)."""
    short = any(p["mean_abs_err_after_5s_m"] is None for m in metrics.values() for p in m["per_uav"])
    keys = ("mean_abs_err_m", "max_abs_err_m") if short else ("mean_abs_err_after_5s_m", "max_abs_err_after_5s_m")
    window = "over the run" if short else "after 5 s"
    lines = [f"{'controller':24s} {'settle[s]':>9s} {'viol':>5s} {'minsep[m]':>9s}   per-UAV mean/max error {window} [m]"]
    for name, m in metrics.items():
        errs = "  ".join(f"{p[keys[0]]:.3f}/{p[keys[1]]:.3f}" for p in m["per_uav"])
        settle = "never" if m["settle_time_s"] is None else f"{m['settle_time_s']:.2f}"
        lines.append(f"{name:24s} {settle:>9s} {m['funnel_violations']:5d} {m['min_separation_m']:9.1f}   {errs}")
    prop = metrics.get("proposed")
    if prop:
        fault = prop["fault"]
        lines.append(f"\nfault detection (γ = {fault['threshold']:.3f}): false alarms {fault['false_alarms']}")
        for ev in fault["events"]:
            if ev["magnitude"] is None:
                lines.append(f"  UAV {ev['uav']} {ev['kind']:9s} at {ev['onset_s']:5.1f} s: after the end of the run")
                continue
            rms = ev["estimate_rms_after_detect"]
            if rms is None:
                rel = "n/a"
            elif ev["magnitude"] > 0:
                rel = f"{rms:.3f} m/s² ({rms / ev['magnitude']:.0%} of {ev['magnitude']:.2f})"
            else:                                   # a fault that never grew (a loss on a zero command)
                rel = f"{rms:.3f} m/s² (of a fault of size 0)"
            if ev.get("detection") == "already_detected":
                seen = "already detected (an earlier fault of this UAV)"
            else:
                seen = "never detected" if ev["detect_delay_s"] is None else f"detected after {ev['detect_delay_s']:.2f} s"
            lines.append(f"  UAV {ev['uav']} {ev['kind']:9s} at {ev['onset_s']:5.1f} s: {seen}; "
                         f"estimate RMS vs f+d {rel}")
        trig = prop["event_trigger"]
        gap = "n/a" if trig["min_interval_s"] is None else f"{trig['min_interval_s']:.3f} s"
        lines.append("observer events: " + ", ".join(f"{f:.0%}" for f in trig["fraction_of_samples"])
                     + f" of samples ({trig['rule']} rule), min interval {gap}")
    return "\n".join(lines)
