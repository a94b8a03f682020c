"""metrics.json (DESIGN §7) from a :class:`~mavform.runlog.RunLog`; pure.

A field is null only where it does not apply (docs/scenarios.md, "metrics.json"): ``*_after_5s_m`` for a run
shorter than 5 s; ``settle_time_s`` when the error never stays below 1 m; ``min_interval_s`` with fewer than two
observer events; a fault event's ``magnitude`` and estimates when the fault starts after the run or the true
fault is unknown (a supervisor run without the simulator's truth), ``detect_delay_s`` unless ``detection`` is
``"detected"``; ``threshold`` for an infinite γ; ``envelope_saturations`` when the log cannot know it (the
supervisor's tlog: only the SITL sees its envelope); ``within_certified_range`` when the run's log does not
carry the controller's verdict.
"""

from __future__ import annotations

import math

import numpy as np

from mavform.core.ppc import FunnelSpec
from mavform.runlog import RunLog

SETTLE_THRESHOLD_M = 1.0
AFTER_S = 5.0


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def settle_time(t: np.ndarray, err: np.ndarray, threshold: float = SETTLE_THRESHOLD_M) -> float | None:
    """First time after which every follower's position error stays below ``threshold``."""
    bad = np.any(err >= threshold, axis=1)
    if not bad.any():
        return float(t[0])
    last = int(np.flatnonzero(bad)[-1])
    return float(t[last + 1]) if last + 1 < len(t) else None


def min_separation(log: RunLog) -> float:
    """Smallest distance between any two vehicles, leader included, over the run."""
    pos = np.concatenate([log.leader[:, None, :3], log.xi[:, :, :3]], axis=1)
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    dist = np.linalg.norm(diff, axis=3)
    iu = np.triu_indices(pos.shape[1], 1)
    return float(dist[:, iu[0], iu[1]].min())


def funnel_violations(log: RunLog, spec: FunnelSpec) -> int:
    """Follower-samples with any component outside its funnel M ρ(t) of (9): the funnels the supervisor flew when
    the log has them (``log.bound``, counted only while the follower was in its funnel), else the nominal one."""
    if log.bound is not None:
        outside = np.any(np.abs(log.h) >= log.bound, axis=2)
        if log.in_funnel is not None:
            outside &= log.in_funnel
        return int(outside.sum())
    bound = spec.M * spec.rho(log.t)                      # (K, 6)
    outside = np.abs(log.h) >= bound[:, None, :]
    return int(np.any(outside, axis=2).sum())


def controller_metrics(log: RunLog, scn) -> dict:
    t, err = log.t, log.position_error
    late = t >= AFTER_S
    per_uav = []
    for i in range(log.n):
        e = err[:, i]
        per_uav.append({"id": i + 1,
                        "mean_abs_err_m": float(e.mean()), "max_abs_err_m": float(e.max()),
                        "mean_abs_err_after_5s_m": float(e[late].mean()) if late.any() else None,
                        "max_abs_err_after_5s_m": float(e[late].max()) if late.any() else None})
    spec = FunnelSpec.from_scenario(scn.funnel)
    return {
        "per_uav": per_uav,
        "settle_time_s": settle_time(t, err),
        "min_separation_m": min_separation(log),
        "funnel_violations": funnel_violations(log, spec),
        "fault": fault_metrics(log, scn),
        "event_trigger": trigger_metrics(log, scn),
        "guard": {"activations": int(log.guard_events), "funnel_reinitialisations": int(log.funnel_reinits)},
        "envelope_saturations": (None if log.envelope_saturations is None
                                 else int(log.envelope_saturations)),
        "within_certified_range": log.meta.get("within_certified_range"),
    }


class _Fault:
    """A fault the metrics judge detection against: a scheduled one, or one injected live (by PARAM_SET)."""

    def __init__(self, uav: int, onset_s: float, kind: str):
        self.uav, self.onset_s, self.kind = uav, onset_s, kind


def _faults(log: RunLog, scn) -> list:
    faults = [_Fault(f.uav, f.onset_s, f.kind) for f in scn.faults]
    for lf in log.meta.get("live_faults", ()):
        kind = "live loss" if lf["param"] == "SIM_FLT_DELTA" else "live step"
        faults.append(_Fault(int(lf["uav"]), float(lf["onset_s"]), kind))
    return faults


def fault_metrics(log: RunLog, scn) -> dict:
    """False alarms and one event per scheduled or live-injected fault (DESIGN §7).

    The detector latches per UAV (``detect_time`` is its first detection), so an event's detection window is from
    its onset to the onset of the UAV's next fault: a detection in it gives ``detect_delay_s`` from this fault's
    onset; one before the onset, after an earlier fault of the UAV, is ``"detection": "already_detected"``
    (delay null: no delay is invented); none in the window is ``"not_detected"`` (or ``"after_end"`` when the
    fault starts after the run). A false alarm is a detection before the UAV's first fault (or with none).
    """
    t = log.t
    detect = log.detect_time if log.detect_time is not None else np.full(log.n, np.nan)
    faults = _faults(log, scn)
    first_onset: dict[int, float] = {}
    for f in faults:
        first_onset[f.uav] = min(first_onset.get(f.uav, np.inf), f.onset_s)
    false_alarms = sum(1 for i in range(log.n)
                       if np.isfinite(detect[i]) and detect[i] < first_onset.get(i + 1, np.inf))
    events = []
    for spec in faults:
        i = spec.uav - 1
        after = t >= spec.onset_s
        next_onset = min((f.onset_s for f in faults if f.uav == spec.uav and f.onset_s > spec.onset_s),
                         default=np.inf)
        ev = {"uav": spec.uav, "kind": spec.kind, "onset_s": spec.onset_s, "magnitude": None,
              "detection": "after_end", "detect_delay_s": None, "estimate_rms_after_detect": None,
              "estimate_rms_vs_fault": None}
        if not after.any():
            events.append(ev)
            continue
        if log.f_true is not None:
            ev["magnitude"] = float(np.sqrt(np.mean(np.sum(log.f_true[after, i] ** 2, axis=1))))
        td = detect[i]
        if np.isfinite(td) and spec.onset_s <= td < next_onset:
            ev["detection"], ev["detect_delay_s"] = "detected", float(td - spec.onset_s)
        elif np.isfinite(td) and td < spec.onset_s and first_onset[spec.uav] < spec.onset_s:
            ev["detection"] = "already_detected"
        else:
            ev["detection"] = "not_detected"
        if ev["detection"] != "not_detected":
            window = t >= max(td, spec.onset_s) + 2.0
            if window.any() and log.f_true is not None:
                lumped = log.f_true[window, i] + (log.d_true[window, i] if log.d_true is not None else 0.0)
                ev["estimate_rms_after_detect"] = float(
                    np.sqrt(np.mean(np.sum((lumped - log.f_hat[window, i]) ** 2, axis=1))))
                ev["estimate_rms_vs_fault"] = float(
                    np.sqrt(np.mean(np.sum((log.f_true[window, i] - log.f_hat[window, i]) ** 2, axis=1))))
        events.append(ev)
    return {"false_alarms": false_alarms, "threshold": _finite(log.gamma), "events": events}


def trigger_metrics(log: RunLog, scn) -> dict:
    fractions = log.triggers.mean(axis=0)
    gaps = []
    for i in range(log.n):
        times = log.t[log.triggers[:, i]]
        if len(times) > 1:
            gaps.append(np.diff(times).min())
    return {"fraction_of_samples": [float(f) for f in fractions],
            "min_interval_s": float(min(gaps)) if gaps else None,
            "rule": scn.control.trigger, "hold": scn.control.trigger_hold}
