"""Seed sweep: random scenarios drawn from a numpy Generator, flown offline, summarised as rates.

Pure: every random draw comes from ``numpy.random.default_rng(seed)``; the clock (for a run's wall time) is a
parameter; no files are written (``benchmarks/bench_seed_sweep.py`` runs the sweep and writes the summary;
docs/robustness.md has the measured numbers).

What one draw varies (:func:`draw_scenario`; everything else is the base scenario, the paper's Section 5):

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
  ≤ 0.9, else the loss part is dropped).

A loss δ has ‖f‖ = δ‖u‖, which may stay below the detectable level when the follower's command is small: each
fault event therefore also records the peak of the true ‖f‖ and when it first exceeded d̄ + γ/G_d (the level a
constant fault must exceed to be guaranteed seen), so that a miss can be told apart from a miss in principle.
"""

from __future__ import annotations

import math
from dataclasses import asdict, fields, replace

import numpy as np

from mavform.core.detection import sampled_threshold
from mavform.core.graph import random_pinned_digraph
from mavform.core.ppc import FunnelSpec, check_separation
from mavform.errors import FunnelError
from mavform.scenario_model import Disturbance, Funnel, Scenario
from mavform.scenario_schema import LEADER_KEYS, validate

N_RANGE = (3, 12)
GRAPH_CHOICES = ("tree", "chain", "cross")
RATE_HZ_RANGE = (40, 50)
GAMMA_RANGE = (0.6, 20.0)
D_BAR_RANGE_MPS2 = (0.3, 1.0)
WIND_LEVEL_RANGE = (0.5, 2.0)
PITCH_RANGE_M = (25.0, 70.0)
MIN_SPACING_M = 25.0
FAULT_COUNT_RANGE = (1, 4)
FAULT_KINDS = ("step", "loss", "sine", "ramp", "loss+step", "loss+sine")
FAULT_MAGNITUDE_DBAR = (2.5, 5.0)
RAMP_RATE_DBAR_PER_S = (1.0, 3.0)
RAMP_END_MPS2 = 10.0
DELTA_RANGE = (0.2, 0.5)
MAX_LOSS_PER_UAV = 0.9
OMEGA_RANGE_RADPS = (0.5, 2.0)
ONSET_FIRST_S = 6.0
ONSET_BEFORE_END_S = 8.0
DURATION_S = 40.0
#: acceptance (the issue): detection delay of a step ≤ 0.5 s, of every other kind ≤ 1.5 s;
#: max error after 5 s ≤ 0.5 m
STEP_DELAY_S = 0.5
OTHER_DELAY_S = 1.5
ERROR_AFTER_5S_M = 0.5
Z_95 = 1.959963984540054
#: Γ bins of the summary's delay table (edges; the last bin includes GAMMA_RANGE[1])
GAMMA_BINS = (0.6, 1.0, 2.0, 5.0, 20.0 + 1e-9)
#: a funnel violation before this time is in the initial transient (every onset is ≥ ONSET_FIRST_S)
AFTER_FAULT_FREE_S = 5.0


# ----------------------------------------------------------------------------------------------------------
# drawing a scenario

def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def draw_offsets(rng: np.random.Generator, n: int, funnel: Funnel, safe_distance_m: float,
                 max_tries: int = 10_000) -> np.ndarray:
    """(n, 3) offsets on a jittered grid behind the leader that pass (10) and keep clear of the leader (m)."""
    spec = FunnelSpec.from_scenario(funnel)
    reach = 2.0 * float(np.linalg.norm(spec.M[:3] * spec.rho0[:3]))
    cols = int(math.ceil(math.sqrt(n))) + 1
    rows = int(math.ceil(n / cols)) + 1
    cells = np.array([(r, c) for r in range(1, rows + 1) for c in range(cols)], dtype=float)
    for _ in range(max_tries):
        pitch = rng.uniform(*PITCH_RANGE_M)
        pick = cells[rng.choice(len(cells), size=n, replace=False)]
        offsets = np.column_stack([-pitch * pick[:, 0], pitch * (pick[:, 1] - (cols - 1) / 2), np.zeros(n)])
        offsets[:, :2] += rng.uniform(-0.1, 0.1, (n, 2)) * pitch
        offsets[:, 2] = rng.uniform(-5.0, 5.0, n)
        pair = np.linalg.norm(offsets[:, None] - offsets[None], axis=2)[np.triu_indices(n, 1)]
        leader_clearance = np.linalg.norm(offsets, axis=1).min() - 0.5 * reach - safe_distance_m
        if pair.min() < MIN_SPACING_M or leader_clearance < 0:
            continue
        try:
            check_separation(offsets, spec, safe_distance_m)
        except FunnelError:
            continue
        return np.round(offsets, 2)
    raise FunnelError(f"draw_offsets: no valid formation for {n} followers in {max_tries} draws")


def _draw_faults(rng: np.random.Generator, n: int, d_bar: float, duration_s: float) -> list[dict]:
    """1 … 4 faults as [[faults]] tables, in onset order (several on one follower add up)."""
    count = int(rng.integers(FAULT_COUNT_RANGE[0], FAULT_COUNT_RANGE[1] + 1))
    draws = sorted(((float(np.round(rng.uniform(ONSET_FIRST_S, duration_s - ONSET_BEFORE_END_S), 2)),
                     int(rng.integers(1, n + 1)), str(rng.choice(FAULT_KINDS))) for _ in range(count)))
    losses: dict[int, float] = {}
    out = []
    for onset, uav, kind in draws:
        table: dict = {"uav": uav, "onset_s": onset}
        parts = kind.split("+")
        if "loss" in parts:
            delta = float(np.round(rng.uniform(*DELTA_RANGE), 3))
            if losses.get(uav, 0.0) + delta <= MAX_LOSS_PER_UAV:
                losses[uav] = losses.get(uav, 0.0) + delta
                table["delta"] = delta
            parts = [p for p in parts if p != "loss"] or (["step"] if "delta" not in table else [])
        magnitude = rng.uniform(*FAULT_MAGNITUDE_DBAR) * d_bar
        direction = _unit_vector(rng)
        if parts == ["step"]:
            table["amplitude_mps2"] = (magnitude * direction).round(4).tolist()
            table["shape"] = ["const"] * 3
        elif parts == ["sine"]:
            shape = str(rng.choice(["sin", "one_minus_cos"]))
            scale = 1.0 if shape == "sin" else 0.5                      # 1 − cos peaks at 2
            table["amplitude_mps2"] = (scale * magnitude * direction).round(4).tolist()
            table["shape"] = [shape] * 3
            table["omega_radps"] = [float(np.round(rng.uniform(*OMEGA_RANGE_RADPS), 3))] * 3
        elif parts == ["ramp"]:
            rate = min(rng.uniform(*RAMP_RATE_DBAR_PER_S) * d_bar, RAMP_END_MPS2 / (duration_s - onset))
            table["amplitude_mps2"] = (rate * direction).round(4).tolist()
            table["shape"] = ["ramp"] * 3
        out.append(table)
    return out


def scenario_doc(scn: Scenario) -> dict:
    """A complete scenario document (the tables of docs/scenarios.md, no ``base``) equal to ``scn``."""
    leader = {"kind": scn.leader.kind, **{k: getattr(scn.leader, k) for k in LEADER_KEYS[scn.leader.kind]}}
    faults = [{"uav": f.uav, "onset_s": f.onset_s, "amplitude_mps2": list(f.amplitude_mps2),
               "shape": list(f.shape), "omega_radps": list(f.omega_radps), "delta": f.delta}
              for f in scn.faults]
    return {
        "scenario": {"name": scn.name, "seed": scn.seed, "duration_s": scn.duration_s, "dt_s": scn.dt_s},
        "graph": {"pinning": scn.pinning.tolist(), "adjacency": scn.adjacency.tolist()},
        "leader": leader,
        "formation": {"offsets_m": scn.offsets_m.tolist(), "safe_distance_m": scn.safe_distance_m},
        "initial": {"position_error_m": scn.position_error_m, "velocity_error_mps": scn.velocity_error_mps},
        "funnel": {f.name: getattr(scn.funnel, f.name) for f in fields(Funnel)},
        "detection": {"gamma_gain": scn.gamma_gain},
        "trigger": {"eta": scn.eta, "pi_gain": scn.pi_gain, "min_interval_s": scn.min_interval_s},
        "perturbation": {"W": scn.W.tolist(), "M": scn.M.tolist(),
                         "observer_amplitude": scn.observer_perturbation,
                         "frequency_radps": scn.perturbation_omega_radps},
        "disturbance": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(scn.disturbance).items()},
        "limits": {"command_mps2": scn.command_limit_mps2},
        "faults": faults,
        "control": asdict(scn.control),
    }


def draw_scenario(rng: np.random.Generator, base: Scenario, *, seed: int = 0,
                  duration_s: float = DURATION_S) -> Scenario:
    """A random scenario (the table in the module docstring) over ``base``, validated like a scenario file.

    ``seed`` becomes the scenario's seed (initial errors, wind phases and noise); every other draw comes from
    ``rng``.
    """
    n = int(rng.integers(N_RANGE[0], N_RANGE[1] + 1))
    kind = str(rng.choice(GRAPH_CHOICES))
    unit = bool(rng.random() < 0.5)
    top = random_pinned_digraph(rng, n, kind, unit_weights=unit)
    rate_hz = int(rng.integers(RATE_HZ_RANGE[0], RATE_HZ_RANGE[1] + 1))
    gamma_gain = float(np.round(math.exp(rng.uniform(math.log(GAMMA_RANGE[0]), math.log(GAMMA_RANGE[1]))), 3))
    d_bar = float(np.round(rng.uniform(*D_BAR_RANGE_MPS2), 3))
    level = float(rng.uniform(*WIND_LEVEL_RANGE))
    paper = Disturbance()
    dist = replace(base.disturbance, d_bar_mps2=d_bar,
                   sine_amplitude_mps2=round(level * paper.sine_amplitude_mps2 / paper.d_bar_mps2 * d_bar, 4),
                   fast_amplitude_mps2=round(level * paper.fast_amplitude_mps2 / paper.d_bar_mps2 * d_bar, 4),
                   noise_std_mps2=round(level * paper.noise_std_mps2 / paper.d_bar_mps2 * d_bar, 4))
    offsets = draw_offsets(rng, n, base.funnel, base.safe_distance_m)
    observer_amplitude = float(np.round(rng.uniform(0.5, 1.0), 3))
    omega = float(np.round(rng.uniform(0.5, 2.0), 3))
    faults = _draw_faults(rng, n, d_bar, duration_s)
    scn = replace(base, name=f"sweep-{seed}", seed=int(seed), duration_s=float(duration_s),
                  dt_s=1.0 / rate_hz, pinning=top.pinning, adjacency=top.adjacency, offsets_m=offsets,
                  gamma_gain=gamma_gain, disturbance=dist, observer_perturbation=observer_amplitude,
                  perturbation_omega_radps=omega,
                  faults=())
    doc = scenario_doc(scn)
    doc["faults"] = faults
    drawn = validate(doc, f"<sweep seed {seed}>", scn.name)
    return replace(drawn, source=f"sweep:{kind}:{'unit' if unit else 'random'}")


# ----------------------------------------------------------------------------------------------------------
# one run

def wind_level(dist: Disturbance) -> float:
    """The wind's sine level as a multiple of the paper's fraction of d̄ (what :func:`draw_scenario` drew)."""
    paper = Disturbance()
    return dist.sine_amplitude_mps2 / (paper.sine_amplitude_mps2 / paper.d_bar_mps2 * dist.d_bar_mps2)


def graph_label(scn: Scenario) -> tuple[str, bool]:
    """(graph kind, unit weights) recorded by :func:`draw_scenario` in ``scn.source``."""
    _, kind, weights = scn.source.split(":")
    return kind, weights == "unit"


def hop_depth(scn: Scenario) -> list[int | None]:
    """Each follower's distance in edges from the leader (1 = pinned), None if unreached."""
    n = scn.n_followers
    depth = [1 if scn.pinning[i] > 0 else None for i in range(n)]
    for _ in range(n):
        for i in range(n):
            for j in np.flatnonzero(scn.adjacency[i]):
                if depth[j] is not None and (depth[i] is None or depth[j] + 1 < depth[i]):
                    depth[i] = depth[j] + 1
    return depth


def _violations(log, scn: Scenario) -> tuple[float | None, list[int]]:
    """(first time any follower leaves the nominal funnel M ρ(t), the followers that ever do)."""
    spec = FunnelSpec.from_scenario(scn.funnel)
    outside = np.any(np.abs(log.h) >= (spec.M * spec.rho(log.t))[:, None, :], axis=2)       # (K, N)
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
               "delay_from_detectable_s": None}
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


def run_one(seed: int, base: Scenario | None = None, *, duration_s: float = DURATION_S, clock=None) -> dict:
    """Draw the scenario of ``seed`` (``default_rng(seed)``), synthesize its gains, fly it offline, summarise.

    ``base`` defaults to the built-in scenario. ``clock`` (a callable returning seconds, e.g.
    ``time.perf_counter``) times the run; without it ``wall_s`` is None. A run that raises is recorded with
    the error as a string (``"Type: message"``), never raised.
    """
    from mavform.gains_default import default_gains
    from mavform.metrics import controller_metrics
    from mavform.reproduce import simulate

    start = clock() if clock else None
    row: dict = {"seed": int(seed), "error": None}
    try:
        if base is None:
            from mavform.scenario import load_scenario
            base = load_scenario()
        scn = draw_scenario(np.random.default_rng(seed), base, seed=seed, duration_s=duration_s)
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
        m = controller_metrics(log, scn)
        first_violation, violation_uavs = _violations(log, scn)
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
            "max_command_mps2": float(np.linalg.norm(log.u, axis=2).max()),
            "command_saturated_fraction": float(np.mean(np.linalg.norm(log.u, axis=2)
                                                        >= scn.command_limit_mps2 * (1 - 1e-9))),
            "first_violation_s": first_violation,
            "violation_uavs": violation_uavs,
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

def wilson(k: int, n: int, z: float = Z_95) -> dict:
    """Wilson score interval of a rate k / n (95 % for the default z): {k, n, rate, lo, hi}; None if n = 0."""
    if n == 0:
        return {"k": k, "n": 0, "rate": None, "lo": None, "hi": None}
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, center - half)
    hi = 1.0 if k == n else min(1.0, center + half)
    return {"k": int(k), "n": int(n), "rate": p, "lo": lo, "hi": hi}


def distribution(values) -> dict:
    """{count, p50, p95, p99, max} of the finite values (None entries when there are none)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"count": 0, "min": None, "p50": None, "p95": None, "p99": None, "max": None}
    p50, p95, p99 = np.percentile(v, [50, 95, 99])
    return {"count": int(v.size), "min": float(v.min()), "p50": float(p50), "p95": float(p95),
            "p99": float(p99), "max": float(v.max())}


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
        "faults": len(events),
        "already_detected": sum(1 for e in events if e["detection"] == "already_detected"),
        "missed_per_fault": wilson(sum(1 for e in first if e["detection"] == "not_detected"), len(first)),
        "detected_within_limit": wilson(sum(1 for e in detected
                                            if e["detect_delay_s"] <= _delay_limit(e["kind"]) + 1e-9),
                                        len(detected)),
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
