"""metrics.json (DESIGN §7) from a :class:`~mavform.runlog.RunLog`; pure.

A field is null only where it does not apply (docs/scenarios.md, "metrics.json"): ``*_after_5s_m`` for a run
shorter than 5 s; ``settle_time_s`` when the error never stays below 1 m; ``min_interval_s`` with fewer than two
observer events; a fault event's ``magnitude`` and estimates when the fault starts after the run or the true
fault is unknown (a supervisor run without the simulator's truth), ``detect_delay_s`` unless ``detection`` is
``"detected"``, ``onset_run_s`` (the onset on the run's clock) when it is not known (a take-over that could not
place the fault on its clock: ``fault_metrics``), ``active_at_start`` when not even that is known; ``threshold``
for an infinite γ; ``envelope_saturations`` when the log cannot know it (the
supervisor's tlog: only the SITL sees its envelope); ``within_certified_range`` when the run's log does not
carry the controller's verdict; an event's ``guaranteed_*`` unless it is a scheduled step and its UAV's first fault
(``guaranteed_detection_s`` also when that step is below the guaranteed level).
"""

from __future__ import annotations

import math

import numpy as np

from mavform.core.detection import step_detection_level, step_detection_time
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
        outside = None                   # after 5 s, out of its funnel (out of the formation, joining): in e
        if log.in_funnel is not None and late.any():
            outside = _outside_funnel_s(t, log.in_funnel[:, i], AFTER_S, np.inf)
        per_uav.append({"id": i + 1,
                        "mean_abs_err_m": float(e.mean()), "max_abs_err_m": float(e.max()),
                        "mean_abs_err_after_5s_m": float(e[late].mean()) if late.any() else None,
                        "max_abs_err_after_5s_m": float(e[late].max()) if late.any() else None,
                        "outside_funnel_after_5s_s": outside})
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
    """A fault the metrics judge detection against: a scheduled one, or one injected live (by PARAM_SET).

    ``onset_s`` is what the scenario (in the vehicle's flight time τ) or the log (live: in t) says; ``onset_run_s``
    its onset on the run's clock t (negative: before the formation start; None: unknown); ``start_s`` the time
    detection is judged from: ``max(onset_run_s, 0)``, 0 for a fault acting at the start, inf for one that cannot
    have started by the end, None when unknown; ``clock`` how ``onset_run_s`` was placed."""

    spec = None         # the scenario's FaultSpec of a scheduled fault

    def __init__(self, uav: int, onset_s, kind: str, onset_run_s=None, active=None, clock="run", start_s=None):
        self.uav, self.onset_s, self.kind, self.clock = uav, onset_s, kind, clock
        self.onset_run_s, self.active_at_start = onset_run_s, active
        if start_s is None and onset_run_s is not None:
            start_s = max(onset_run_s, 0.0)
        self.start_s = start_s


_ACTIVE_PARAMS = ("SIM_FLT_AX", "SIM_FLT_AY", "SIM_FLT_AZ", "SIM_FLT_DELTA")


def _scheduled(log: RunLog, f, t_end: float) -> _Fault:
    """A scheduled fault placed on the run's clock (docs/supervisor.md "tlog and metrics"): its onset is in the
    vehicle's flight time τ, which is t when this supervisor armed the fleet (or offline); at a take-over τ − t is
    known from the vehicle's announcement of a scheduled fault's activation (``meta["flight_time_at_start_s"]``),
    else the fault parameters it reported at the start tell whether a fault already acted; else the onset is
    unknown, unless τ ≤ time_boot (τ counts only the flown steps) puts it after the run."""
    meta = log.meta
    if meta.get("armed_by_supervisor", True):
        return _Fault(f.uav, f.onset_s, f.kind, f.onset_s, f.onset_s <= 0.0, "flight time = run time")
    i = f.uav - 1
    tau0 = (meta.get("flight_time_at_start_s") or [None] * log.n)[i]
    if tau0 is not None:
        o = round(f.onset_s - tau0, 6)
        return _Fault(f.uav, f.onset_s, f.kind, o, o <= 0.0, "vehicle's activation announcement")
    params = (meta.get("fault_params_at_start") or [None] * log.n)[i]
    if params is not None and any(params.get(p, 0.0) for p in _ACTIVE_PARAMS) \
            and f.onset_s <= params.get("SIM_FLT_START", math.inf) + 1e-3:     # (a REAL32 on the wire)
        return _Fault(f.uav, f.onset_s, f.kind, None, True, "fault parameters at the start", start_s=0.0)
    active = False if params is not None else None
    t0_ms = meta.get("t0_ms")
    if t0_ms is not None and f.onset_s > t0_ms / 1000.0 + t_end:
        return _Fault(f.uav, f.onset_s, f.kind, None, False, "flight time <= time_boot", start_s=math.inf)
    return _Fault(f.uav, f.onset_s, f.kind, None, active, "unknown")


def _faults(log: RunLog, scn) -> list:
    t_end = float(log.t[-1])
    # a follower whose fleet announced another schedule than the scenario's (meta["fault_schedule_mismatch"]: a
    # fleet of another --scenario): judged against the fault it announced (kind and size unknown), not the file's
    other = {m["uav"]: m["announced_s"] for m in log.meta.get("fault_schedule_mismatch") or ()}
    faults = []
    for f in scn.faults:
        if f.uav not in other:
            faults.append(_scheduled(log, f, t_end))
            faults[-1].spec = f
    faults += [_Fault(uav, tau, "announced", tau, tau <= 0.0, "the fleet's announcement")
               for uav, tau in sorted(other.items()) if tau is not None]
    for lf in log.meta.get("live_faults", ()):
        kind = "live loss" if lf["param"] == "SIM_FLT_DELTA" else "live step"
        faults.append(_Fault(int(lf["uav"]), float(lf["onset_s"]), kind, float(lf["onset_s"]), False))
    for i, params in enumerate(log.meta.get("fault_params_at_start") or ()):
        # a fault acting at the start that no scheduled one explains (set by PARAM_SET before the start): onset_s
        # 0, the start (when it began before is not known)
        if params and any(params.get(p, 0.0) for p in _ACTIVE_PARAMS) and not any(
                f.uav == i + 1 and f.active_at_start for f in faults):
            kind = "live loss" if params.get("SIM_FLT_DELTA", 0.0) else "live step"
            faults.append(_Fault(i + 1, 0.0, kind, None, True, "fault parameters at the start", start_s=0.0))
    return faults


def fault_metrics(log: RunLog, scn) -> dict:
    """False alarms and one event per scheduled or live-injected fault (DESIGN §7).

    Every fault is judged on the run's clock t from its ``start_s`` (:func:`_scheduled`: its onset in t, 0 for a
    fault already acting at the formation start — ``active_at_start`` — whose delay is then from t = 0). The
    detector latches per UAV (``detect_time`` is its first detection), so an event's detection window is from
    its start to the start of the UAV's next fault: a detection in it gives ``detect_delay_s``; one before the
    start, after an earlier fault of the UAV, is ``"detection": "already_detected"`` (delay null: no delay is
    invented); none in the window is ``"not_detected"`` (or ``"after_end"`` when the fault starts after the run,
    or so close to its end that the detector saw no sample after it: at its last sample, or within the lagged
    estimator's ``meta["estimator_lag_s"]`` of it);
    a fault whose onset cannot be placed on t is ``"onset_unknown"``. A false alarm is a detection before the
    UAV's first fault (or with none); one before it on a UAV with a fault of unknown onset is neither a false alarm
    nor a detection: ``unattributed_detections``.
    """
    t = log.t
    lag = float(log.meta.get("estimator_lag_s") or 0.0)       # the supervisor's detector runs this far behind
    seen = t[t <= t[-1] - lag + 1e-9] if t.size else t          # the samples the detector has taken
    detect = log.detect_time if log.detect_time is not None else np.full(log.n, np.nan)
    faults = _faults(log, scn)
    first_start: dict[int, float] = {}
    unknown = {f.uav for f in faults if f.start_s is None}
    for f in faults:
        if f.start_s is not None:
            first_start[f.uav] = min(first_start.get(f.uav, np.inf), f.start_s)
    early = [i for i in range(log.n) if np.isfinite(detect[i]) and detect[i] < first_start.get(i + 1, np.inf)]
    false_alarms = sum(1 for i in early if i + 1 not in unknown)
    events = []
    for spec in faults:
        i = spec.uav - 1
        ev = {"uav": spec.uav, "kind": spec.kind, "onset_s": spec.onset_s, "onset_run_s": spec.onset_run_s,
              "active_at_start": spec.active_at_start, "onset_clock": spec.clock, "magnitude": None,
              "detection": "after_end", "detect_delay_s": None, "outside_funnel_s": None,
              "estimate_rms_after_detect": None, "estimate_rms_vs_fault": None}
        ev.update(_guarantee(spec, scn, first=not any(f.uav == spec.uav for f in faults[:len(events)])))
        events.append(ev)
        if spec.start_s is None:
            ev["detection"] = "onset_unknown"
            continue
        start = spec.start_s
        after = t >= start
        if not (seen > start).any():      # no sample the detector saw after the onset: not judged
            continue
        next_start = min((f.start_s for f in faults if f.uav == spec.uav and f.start_s is not None
                          and f.start_s > start), default=np.inf)
        # the true f is the scenario's replay (mavform.supervisor.tlog): a live fault is not in it, so its size and
        # the estimate's error against it are unknown (None), not those of "a fault of size 0"
        truth = log.f_true if not spec.kind.startswith("live") else None
        if truth is not None:
            ev["magnitude"] = float(np.sqrt(np.mean(np.sum(truth[after, i] ** 2, axis=1))))
        td = detect[i]
        if np.isfinite(td) and start <= td < next_start:
            ev["detection"], ev["detect_delay_s"] = "detected", float(td - start)
            if log.in_funnel is not None:    # of the delay, the time the follower was not flown in its funnel
                ev["outside_funnel_s"] = _outside_funnel_s(t, log.in_funnel[:, i], start, td)
        elif np.isfinite(td) and td < start and first_start[spec.uav] < start:
            ev["detection"] = "already_detected"
        else:
            ev["detection"] = "not_detected"
        if ev["detection"] != "not_detected":
            window = t >= max(td, start) + 2.0
            if window.any() and truth is not None:
                lumped = log.f_true[window, i] + (log.d_true[window, i] if log.d_true is not None else 0.0)
                ev["estimate_rms_after_detect"] = float(
                    np.sqrt(np.mean(np.sum((lumped - log.f_hat[window, i]) ** 2, axis=1))))
                ev["estimate_rms_vs_fault"] = float(
                    np.sqrt(np.mean(np.sum((log.f_true[window, i] - log.f_hat[window, i]) ** 2, axis=1))))
    return {"false_alarms": false_alarms, "unattributed_detections": len(early) - false_alarms,
            "threshold": _finite(log.gamma), "events": events}


def _guarantee(fault: _Fault, scn, *, first: bool) -> dict:
    """What the detector guarantees for a scheduled step (docs/control.md): ``guaranteed_level_mps2``, the size
    above which a constant fault is seen for every wind within d̄, and ``guaranteed_detection_s``, the time from
    its onset within which this one is (null below the level). Both null for any other fault, and for a step that
    is not its UAV's first fault (an earlier fault's part of the residual may cancel it)."""
    out = {"guaranteed_level_mps2": None, "guaranteed_detection_s": None}
    spec = fault.spec
    if spec is None or spec.kind != "step" or not first:
        return out
    args = (scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s)
    out["guaranteed_level_mps2"] = step_detection_level(*args, rule=scn.control.threshold)
    size = float(np.linalg.norm(spec.amplitude_mps2))
    out["guaranteed_detection_s"] = _finite(step_detection_time(*args, size, rule=scn.control.threshold))
    return out


def _outside_funnel_s(t: np.ndarray, in_funnel: np.ndarray, start: float, end: float) -> float:
    """Seconds of [start, end) in which the follower was out of its funnel (out of the formation, joining, lost):
    a GCS that loiters a follower as its fault begins makes the delay the operator's, not the detector's (the
    detector does not run for a follower the supervisor does not fly)."""
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if t.size > 1 else 0.0))    # each sample's share of the run
    return float(np.sum(dt[(t >= start) & (t < end) & ~in_funnel]))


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
