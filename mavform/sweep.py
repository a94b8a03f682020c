"""Seed sweep: random scenarios drawn from a numpy Generator, flown offline, summarised as rates.

Pure: every random draw comes from ``numpy.random.default_rng(seed)``; the clock (for a run's wall time) is a
parameter; no files are written (``benchmarks/bench_seed_sweep.py`` runs the sweep and writes the summary;
docs/robustness.md has the measured numbers).

What one draw varies (:func:`~mavform.campaign.draw.draw_scenario`, shared with ``mavform campaign`` and
re-exported here with its ranges and :func:`wilson` / :func:`distribution`; everything else is the base scenario, the
paper's Section 5):

* **followers** N uniform in 3 … 12;
* **graph** :func:`~mavform.core.graph.random_pinned_digraph` of kind ``tree``, ``chain`` or ``cross`` (cross
  edges, cycles allowed), unit weights or weights in [0.5, 1.5] (one half each);
* **offsets** a jittered grid behind the leader: pitch U[25, 70] m, jitter ±10 % of it per horizontal axis,
  ±5 m vertical; redrawn until every pair is ≥ 25 m apart, condition (10) holds
  (:func:`~mavform.core.ppc.check_separation`: with the paper's funnel it needs ≥ 41.2 m) and every
  follower is ≥ ½·reach + d_s from the leader;
* **sampling** rate U{40 … 50} Hz, T = 1 / rate;
* **Γ** log-uniform on [0.6, 20]: validation accepts Γ > 0.5 (Γ − sym(Λ) ≻ 0, ERRATA 4) and the sampled
  threshold keeps its margin for every Γ (``check_threshold``); 20 is the largest Γ the detection tests cover;
* **wind** d̄ U[0.3, 1.0] m/s²; the sine, fast-sine and noise levels are the paper's fractions of d̄ times a
  level U[0.5, 2] (above ≈ 1.4 the wind is often clipped at d̄);
* **gain perturbations** on: the paper's W, M; ΔL amplitude U[0.5, 1]; frequency U[0.5, 2] rad/s;
* **faults** 1 … 4, each on a random follower (several on one follower add up), onset
  U[6 s, duration − 8 s], kind ``step``, ``loss``, ``sine``, ``ramp``, ``loss+step`` or ``loss+sine``
  (uniform). Additive magnitudes U[2.5, 5]·d̄, above the ≈ 2.03 d̄ a constant fault needs to be guaranteed
  visible (ERRATA 6); a sine peaks at that magnitude (ω U[0.5, 2] rad/s, ``sin`` or ``one_minus_cos``); a ramp
  grows at U[1, 3]·d̄ per s, slowed so that it ends at ≤ RAMP_END_MPS2; δ U[0.2, 0.5] (a follower's losses
  ≤ 0.9, else the loss part is dropped). By default (``run_one(within_authority=True)``) a fault set that takes
  a follower beyond its control authority (:mod:`mavform.authority`) is redrawn from the same generator.

A loss δ has ‖f‖ = δ‖u‖, which may stay below the detectable level when the follower's command is small: each
fault event therefore also records the peak of the true ‖f‖ and when it first exceeded d̄ + γ/G_d (the level a
constant fault must exceed to be guaranteed seen), so that a miss can be told apart from a miss in principle.
"""

from __future__ import annotations

import math

import numpy as np

from mavform.campaign.draw import (  # noqa: F401  (the draw's ranges and helpers, re-exported for the sweep's users)
    D_BAR_RANGE_MPS2, DELTA_RANGE, DURATION_S, FAULT_COUNT_RANGE, FAULT_KINDS, FAULT_MAGNITUDE_DBAR, GAMMA_RANGE,
    GRAPH_CHOICES, MAX_LOSS_PER_UAV, MIN_SPACING_M, N_RANGE, OMEGA_RANGE_RADPS, ONSET_BEFORE_END_S, ONSET_FIRST_S,
    PITCH_RANGE_M, RAMP_END_MPS2, RAMP_RATE_DBAR_PER_S, RATE_HZ_RANGE, WIND_LEVEL_RANGE, draw_offsets,
    draw_scenario, graph_label, hop_depth, scenario_doc, wind_level,
)
from mavform.campaign.stats import Z_95, distribution, wilson  # noqa: F401  (re-exported)
from mavform.core.detection import sampled_threshold, step_detection_time
from mavform.core.ppc import FunnelSpec
from mavform.scenario_model import Scenario

#: acceptance (the issue): detection delay of a step ≤ 0.5 s, of every other kind ≤ 1.5 s;
#: max error after 5 s ≤ 0.5 m
STEP_DELAY_S = 0.5
OTHER_DELAY_S = 1.5
ERROR_AFTER_5S_M = 0.5
#: Γ bins of the summary's delay table (edges; the last bin includes GAMMA_RANGE[1])
GAMMA_BINS = (0.6, 1.0, 2.0, 5.0, 20.0 + 1e-9)
#: a funnel violation before this time is in the initial transient (every onset is ≥ ONSET_FIRST_S)
AFTER_FAULT_FREE_S = 5.0


def authority_limited(row: dict) -> bool:
    """The run's faults take a follower beyond its control authority (:mod:`mavform.authority`: a negative
    margin (1 − δ) u_max − ‖a_L − f_a‖ − d̄ at some t, derived from the scenario, not from the run). With the
    sweep's default draw (``within_authority``) no run is; with ``--any-authority`` these are a class reported
    apart, their runs still in the headline rates."""
    return bool(row.get("beyond_authority"))


# ----------------------------------------------------------------------------------------------------------
# one run

def designed_bound(log, scn: Scenario, gains) -> np.ndarray:
    """Each follower's funnel M ρ_i(t) (K, N, 6) as the law opened it at t = 0 (:meth:`FormationCore.start_rho0`,
    ``control.funnel_start``), undecayed by nothing: the prescribed performance the run is held to. The offline
    loop starts every follower in the graph, so this is the start of its first tick, recomputed from the log."""
    from mavform.core.formation import FormationCore
    from mavform.plant.trajectory import Reference, tracking_accel

    core = FormationCore(scn, gains)
    x0 = log.leader[0]
    a0 = core.leader_accel.update(0.0, x0[3:], tracking_accel(Reference.from_leader(scn.leader), 0.0, x0[:3],
                                                                x0[3:]))
    funnels = core.funnels
    funnels.start(log.h[0], rho0_min=core.start_rho0(0.0, log.h[0], a0))
    spec = funnels.spec
    excess = (funnels.rho0 - spec.rho_inf)[None] * np.exp(-spec.decay * log.t[:, None])[:, None, :]
    return spec.M * (excess + spec.rho_inf)


def _violations(log, scn: Scenario, bound: np.ndarray | None = None) -> tuple[float | None, list[int]]:
    """(first time any follower leaves its funnel ``bound`` (K, N, 6), default the nominal M ρ(t), the followers
    that ever do)."""
    if bound is None:
        spec = FunnelSpec.from_scenario(scn.funnel)
        bound = (spec.M * spec.rho(log.t))[:, None, :]
    outside = np.any(np.abs(log.h) >= bound, axis=2)       # (K, N)
    if not outside.any():
        return None, []
    return float(log.t[np.flatnonzero(outside.any(axis=1))[0]]), [int(i) + 1 for i in np.flatnonzero(
        outside.any(axis=0))]


def _event_rows(log, scn: Scenario, metrics: dict, level: float) -> list[dict]:
    rows = []
    norm_f = np.linalg.norm(log.f_true, axis=2) if log.f_true is not None else None
    for k, (spec, ev) in enumerate(zip(scn.faults, metrics["fault"]["events"])):
        next_onset = next((f.onset_s for f in scn.faults[k + 1:] if f.uav == spec.uav), math.inf)
        window = (log.t >= spec.onset_s) & (log.t < next_onset)
        row = {"uav": spec.uav, "kind": spec.kind, "onset_s": spec.onset_s, "delta": spec.delta,
               "amplitude_mps2": float(np.linalg.norm(spec.amplitude_mps2)),
               "omega_radps": spec.omega_radps[0], "shape": spec.shape[0],
               "magnitude_rms_mps2": ev["magnitude"], "detection": ev["detection"],
               "detect_delay_s": ev["detect_delay_s"], "peak_f_mps2": None, "detectable_after_s": None,
               "delay_from_detectable_s": None,
               # a step's detection time guaranteed for every wind ‖d‖ ≤ d̄ (mavform.core.detection)
               "guaranteed_s": (step_detection_time(scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s,
                                                    float(np.linalg.norm(spec.amplitude_mps2)),
                                                    rule=scn.control.threshold)
                                if spec.kind == "step" else None)}
        if norm_f is not None and window.any():
            f_i = norm_f[window, spec.uav - 1]
            row["peak_f_mps2"] = float(f_i.max())
            above = np.flatnonzero(f_i > level)
            if above.size:
                row["detectable_after_s"] = float(log.t[window][above[0]] - spec.onset_s)
                if ev["detect_delay_s"] is not None:
                    row["delay_from_detectable_s"] = ev["detect_delay_s"] - row["detectable_after_s"]
        rows.append(row)
    return rows


def run_one(seed: int, base: Scenario | None = None, *, duration_s: float = DURATION_S, clock=None,
            within_authority: bool = True) -> dict:
    """Draw the scenario of ``seed`` (``default_rng(seed)``), synthesize its gains, fly it offline, summarise.

    ``base`` defaults to the built-in scenario. ``clock`` (a callable returning seconds, e.g.
    ``time.perf_counter``) times the run; without it ``wall_s`` is None. ``within_authority``: the draw's
    faults are redrawn until every follower keeps the authority the formation needs (``DrawSpec``; False:
    faults of any size, the draws of earlier sweeps). A run that raises is recorded with the error as a string
    (``"Type: message"``), never raised.
    """
    from mavform.authority import authority
    from mavform.campaign.draw import DrawSpec
    from mavform.gains_default import default_gains
    from mavform.metrics import controller_metrics, funnel_violations
    from mavform.reproduce import simulate

    start = clock() if clock else None
    row: dict = {"seed": int(seed), "error": None}
    try:
        if base is None:
            from mavform.scenario import load_scenario
            base = load_scenario()
        scn = draw_scenario(np.random.default_rng(seed), base, seed=seed, duration_s=duration_s,
                            spec=DrawSpec(within_authority=within_authority))
        auth = authority(scn)
        kind, unit = graph_label(scn)
        th = sampled_threshold(scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s)
        level = scn.disturbance.d_bar_mps2 + th.gamma / th.disturbance_gain
        pair = np.linalg.norm(scn.offsets_m[:, None] - scn.offsets_m[None], axis=2)[
            np.triu_indices(scn.n_followers, 1)]
        row.update({"n": scn.n_followers, "graph": kind, "unit_weights": unit,
                    "cross_edges": int((scn.adjacency > 0).sum() - (scn.n_followers - 1)),
                    "dt_s": scn.dt_s, "rate_hz": round(1.0 / scn.dt_s), "gamma_gain": scn.gamma_gain,
                    "d_bar_mps2": scn.disturbance.d_bar_mps2,
                    "wind_level": wind_level(scn.disturbance),
                    "threshold_m": th.gamma, "detectable_mps2": level, "min_spacing_m": float(pair.min()),
                    "perturbation": {"observer_amplitude": scn.observer_perturbation,
                                     "frequency_radps": scn.perturbation_omega_radps},
                    "faults": [dict(uav=f.uav, kind=f.kind, onset_s=f.onset_s) for f in scn.faults]})
        gains = default_gains(scn)
        log = simulate(scn, gains)
        spec = FunnelSpec.from_scenario(scn.funnel)
        nominal_first, nominal_uavs = _violations(log, scn)
        nominal_count = funnel_violations(log, spec)           # log.bound not set yet: the nominal funnel
        log.bound = designed_bound(log, scn, gains)
        m = controller_metrics(log, scn)
        first_violation, violation_uavs = _violations(log, scn, log.bound)
        rho0 = log.bound[0] / spec.M
        u_norm = np.linalg.norm(log.u, axis=2)                                                  # (K, N)
        saturated = u_norm >= scn.command_limit_mps2 * (1 - 1e-9)
        loss_saturated = []
        for i in range(scn.n_followers):
            onsets = [f.onset_s for f in scn.faults if f.uav == i + 1 and f.delta > 0]
            after = log.t >= min(onsets) if onsets else None
            loss_saturated.append(float(saturated[after, i].mean()) if onsets and after.any() else None)
        pos0 = spec.M[:3] * rho0[:, :3]
        reach = np.linalg.norm(pos0[:, None] + pos0[None], axis=2)
        dist = np.linalg.norm(scn.offsets_m[:, None] - scn.offsets_m[None], axis=2)
        iu = np.triu_indices(scn.n_followers, 1)
        first_onset: dict[int, float] = {}
        for f in scn.faults:
            first_onset.setdefault(f.uav, f.onset_s)
        healthy_peak = []
        for i in range(scn.n_followers):
            before = log.t < first_onset.get(i + 1, math.inf)
            healthy_peak.append(float(log.residual[before, i].max() / log.gamma) if before.any() else None)
        detect = log.detect_time
        row.update({
            "false_alarms": m["fault"]["false_alarms"],
            "false_alarm_uavs": [i + 1 for i in range(scn.n_followers)
                                 if np.isfinite(detect[i]) and detect[i] < first_onset.get(i + 1, math.inf)],
            "healthy_residual_peak_over_gamma": healthy_peak,
            "funnel_violations": m["funnel_violations"],
            "max_err_after_5s_m": [u["max_abs_err_after_5s_m"] for u in m["per_uav"]],
            "min_separation_m": m["min_separation_m"],
            "settle_time_s": m["settle_time_s"],
            "guard_activations": m["guard"]["activations"],
            "funnel_reinitialisations": m["guard"]["funnel_reinitialisations"],
            "envelope_saturations": m["envelope_saturations"],
            "within_certified_range": m["within_certified_range"],
            "max_command_mps2": float(u_norm.max()),
            "command_saturated_fraction": float(np.mean(saturated)),
            "first_violation_s": first_violation,
            "violation_uavs": violation_uavs,
            "funnel_violations_nominal": nominal_count,
            "first_violation_nominal_s": nominal_first,
            "violation_uavs_nominal": nominal_uavs,
            "funnel_start_widened": int(np.any(rho0 > spec.rho0 * (1 + 1e-12), axis=1).sum()),
            "funnel_rho0_max": [float(rho0[:, :3].max()), float(rho0[:, 3:].max())],
            # condition (10) with each follower's own ρ0
            "separation_margin_m": float((dist - reach)[iu].min() - scn.safe_distance_m),
            "loss_saturated_fraction": loss_saturated,
            "authority_margin_mps2": [round(float(x), 4) for x in auth.margin_mps2],
            "beyond_authority": auth.beyond,
            "depth": hop_depth(scn),
            "total_loss": [sum(f.delta for f in scn.faults if f.uav == i + 1)
                           for i in range(scn.n_followers)],
            "events": _event_rows(log, scn, m, level),
        })
    except Exception as exc:            # recorded, never raised: one bad draw must not end the sweep
        row["error"] = f"{type(exc).__name__}: {exc}"
    if clock:
        row["wall_s"] = clock() - start
    else:
        row["wall_s"] = None
    return row


# ----------------------------------------------------------------------------------------------------------
# summary

def _delay_limit(kind: str) -> float:
    return STEP_DELAY_S if kind == "step" else OTHER_DELAY_S


def summarise(rows: list[dict]) -> dict:
    """Rates with Wilson 95 % intervals and distributions over the rows of :func:`run_one`.

    Rates: false alarms per follower-run; runs with a funnel violation; missed detections per fault (events
    ``detected`` or ``not_detected``; ``already_detected`` events, whose follower had latched before, are
    counted apart), also per kind; detections within the acceptance delay; followers whose max error after
    5 s is ≤ ERROR_AFTER_5S_M. Distributions (p50/p95/p99/max): detection delay per kind, delay after the
    true ‖f‖ first exceeded the detectable level, max error after 5 s per follower.
    """
    ok = [r for r in rows if r.get("error") is None]
    events = [e for r in ok for e in r["events"]]
    first = [e for e in events if e["detection"] in ("detected", "not_detected")]
    kinds = sorted({e["kind"] for e in events})
    errors_5s = [x for r in ok for x in r["max_err_after_5s_m"]]
    detected = [e for e in first if e["detection"] == "detected"]
    limited = [r for r in ok if authority_limited(r)]
    out = {
        "runs": len(rows),
        "runs_failed": wilson(len(rows) - len(ok), len(rows)),
        "errors": [{"seed": r["seed"], "error": r["error"]} for r in rows if r.get("error") is not None],
        "follower_runs": sum(r["n"] for r in ok),
        "false_alarms_per_follower_run": wilson(sum(r["false_alarms"] for r in ok), sum(r["n"] for r in ok)),
        "runs_with_false_alarm": wilson(sum(1 for r in ok if r["false_alarms"]), len(ok)),
        "funnel_violation_runs": wilson(sum(1 for r in ok if r["funnel_violations"]), len(ok)),
        "funnel_violation_runs_first_5s": wilson(
            sum(1 for r in ok if r["funnel_violations"] and r.get("first_violation_s") is not None
                and r["first_violation_s"] < AFTER_FAULT_FREE_S), len(ok)),
        "funnel_violation_runs_nominal": wilson(sum(1 for r in ok if r.get("funnel_violations_nominal")), len(ok)),
        "authority_limited_runs": wilson(len(limited), len(ok)),
        "authority_limited_seeds": [r["seed"] for r in limited],
        "funnel_violation_runs_authority_limited": wilson(sum(1 for r in limited if r["funnel_violations"]),
                                                          len(limited)),
        "funnel_violation_runs_other": wilson(
            sum(1 for r in ok if not authority_limited(r) and r["funnel_violations"]), len(ok) - len(limited)),
        "funnel_start_widened_followers": sum(r.get("funnel_start_widened", 0) for r in ok),
        "funnel_rho0_velocity_max": distribution([r["funnel_rho0_max"][1] for r in ok if "funnel_rho0_max" in r]),
        "funnel_rho0_position_max": distribution([r["funnel_rho0_max"][0] for r in ok if "funnel_rho0_max" in r]),
        "separation_margin_m": distribution([r.get("separation_margin_m") for r in ok]),
        "faults": len(events),
        "already_detected": sum(1 for e in events if e["detection"] == "already_detected"),
        "missed_per_fault": wilson(sum(1 for e in first if e["detection"] == "not_detected"), len(first)),
        "detected_within_limit": wilson(sum(1 for e in detected
                                            if e["detect_delay_s"] <= _delay_limit(e["kind"]) + 1e-9),
                                        len(detected)),
        "steps_within_guaranteed_time": wilson(
            sum(1 for e in detected if e["kind"] == "step" and e.get("guaranteed_s") is not None
                and e["detect_delay_s"] <= e["guaranteed_s"] + 1e-9),
            sum(1 for e in detected if e["kind"] == "step" and e.get("guaranteed_s") is not None)),
        "step_delay_over_guaranteed": distribution(
            [e["detect_delay_s"] / e["guaranteed_s"] for e in detected
             if e["kind"] == "step" and e.get("guaranteed_s") and math.isfinite(e["guaranteed_s"])]),
        "per_kind": {},
        "by_gamma": {},
        "max_err_after_5s_m": distribution(errors_5s),
        "followers_err_within_limit": wilson(sum(1 for x in errors_5s if x <= ERROR_AFTER_5S_M),
                                             len(errors_5s)),
        "healthy_residual_peak_over_gamma": distribution(
            [x for r in ok for x in r["healthy_residual_peak_over_gamma"]]),
        "min_separation_m": distribution([r["min_separation_m"] for r in ok]),
        "wall_s": distribution([r.get("wall_s") for r in rows]),
    }
    for lo, hi in zip(GAMMA_BINS[:-1], GAMMA_BINS[1:]):
        det = [e for r in ok if lo <= r["gamma_gain"] < hi for e in r["events"]
               if e["detection"] == "detected"]
        out["by_gamma"][f"{lo:g}-{hi:.3g}"] = {
            "within_limit": wilson(sum(1 for e in det
                                       if e["detect_delay_s"] <= _delay_limit(e["kind"]) + 1e-9), len(det)),
            "step_delay_s": distribution([e["detect_delay_s"] for e in det if e["kind"] == "step"]),
        }
    for kind in kinds:
        ev = [e for e in first if e["kind"] == kind]
        det = [e for e in ev if e["detection"] == "detected"]
        never = [e for e in ev if e["detection"] == "not_detected" and e["detectable_after_s"] is None]
        out["per_kind"][kind] = {
            "events": sum(1 for e in events if e["kind"] == kind),
            "first_on_uav": len(ev),
            "missed": wilson(len(ev) - len(det), len(ev)),
            "missed_never_above_detectable": len(never),
            "within_limit": wilson(sum(1 for e in det if e["detect_delay_s"] <= _delay_limit(kind) + 1e-9),
                                   len(det)),
            "limit_s": _delay_limit(kind),
            "delay_s": distribution([e["detect_delay_s"] for e in det]),
            "delay_from_detectable_s": distribution([e["delay_from_detectable_s"] for e in det]),
        }
    return out
