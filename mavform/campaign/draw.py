"""One random scenario from a numpy Generator: the draw shared by the seed sweep and the campaign; pure.

:class:`DrawSpec` holds the ranges a draw takes its values from; its defaults are the seed sweep's
(docs/robustness.md, "What a draw varies") and the built-in campaign family ``paper``
(:mod:`mavform.campaign.families`) states the same numbers plus the leader's ranges. What one draw varies
(:func:`draw_scenario`; everything else is the base scenario, the paper's Section 5):

* **followers** N uniform in ``followers``;
* **graph** :func:`~mavform.core.graph.random_pinned_digraph` of a kind in ``graph_kinds`` (``tree``, ``chain``,
  ``cross``: cross edges, cycles allowed), unit weights with probability ``unit_weight_probability``, else
  weights U[0.5, 1.5];
* **offsets** a jittered grid behind the leader: pitch U[``pitch_m``], jitter ±``jitter`` of it per horizontal
  axis, ±``vertical_m`` vertical; redrawn until every pair is ≥ ``min_spacing_m`` apart, condition (10) holds
  (:func:`~mavform.core.ppc.check_separation`: with the paper's funnel it needs ≥ 41.2 m) and every follower is
  ≥ ½·reach + d_s from the leader;
* **sampling** rate U{``rate_hz``} Hz, T = 1 / rate;
* **Γ** log-uniform on ``gamma_gain`` (validation accepts Γ > 0.5, ERRATA 4);
* **wind** d̄ U[``d_bar_mps2``]; the sine, fast-sine and noise levels are the paper's fractions of d̄ times a
  level U[``wind_level``];
* **gain perturbations** the base's W, M; ΔL amplitude U[``observer_amplitude``]; frequency
  U[``perturbation_radps``];
* **faults** ``fault_count`` of them, each on a random follower (several on one follower add up), onset
  U[``onset_first_s``, duration − ``onset_before_end_s``], kind uniform in ``fault_kinds``. Additive magnitudes
  U[``magnitude_dbar``]·d̄ (≥ 2.03 d̄ is guaranteed visible, ERRATA 6); a sine peaks at that magnitude
  (ω U[``omega_radps``], ``sin`` or ``one_minus_cos``); a ramp grows at U[``ramp_rate_dbar_per_s``]·d̄ per s,
  slowed so that it ends at ≤ ``ramp_end_mps2``; δ U[``delta``] (a follower's losses ≤ ``max_loss_per_uav``,
  else the loss part is dropped);
* **optional, drawn last** (so a spec without them draws exactly the sweep's scenarios): the leader's radius,
  speed and climb (U[``leader_radius_m``] …) and a factor U[``wind_omega_scale``] on every wind frequency.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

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
AUTHORITY_TRIES = 100


@dataclass(frozen=True)
class DrawSpec:
    """The ranges of one draw (closed intervals ``(lo, hi)``; integer ranges include both ends). Units in the
    names; see the module docstring for how each is used."""

    followers: tuple[int, int] = N_RANGE
    graph_kinds: tuple[str, ...] = GRAPH_CHOICES
    unit_weight_probability: float = 0.5
    pitch_m: tuple[float, float] = PITCH_RANGE_M
    jitter: float = 0.1
    vertical_m: float = 5.0
    min_spacing_m: float = MIN_SPACING_M
    rate_hz: tuple[int, int] = RATE_HZ_RANGE
    gamma_gain: tuple[float, float] = GAMMA_RANGE
    d_bar_mps2: tuple[float, float] = D_BAR_RANGE_MPS2
    wind_level: tuple[float, float] = WIND_LEVEL_RANGE
    observer_amplitude: tuple[float, float] = (0.5, 1.0)
    perturbation_radps: tuple[float, float] = (0.5, 2.0)
    fault_count: tuple[int, int] = FAULT_COUNT_RANGE
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    onset_first_s: float = ONSET_FIRST_S
    onset_before_end_s: float = ONSET_BEFORE_END_S
    magnitude_dbar: tuple[float, float] = FAULT_MAGNITUDE_DBAR
    ramp_rate_dbar_per_s: tuple[float, float] = RAMP_RATE_DBAR_PER_S
    ramp_end_mps2: float = RAMP_END_MPS2
    delta: tuple[float, float] = DELTA_RANGE
    max_loss_per_uav: float = MAX_LOSS_PER_UAV
    omega_radps: tuple[float, float] = OMEGA_RANGE_RADPS
    leader_radius_m: tuple[float, float] | None = None
    leader_speed_mps: tuple[float, float] | None = None
    leader_climb_mps: tuple[float, float] | None = None
    wind_omega_scale: tuple[float, float] | None = None
    #: redraw a draw's faults (up to :data:`AUTHORITY_TRIES` times) until every follower keeps the control
    #: authority the formation needs (``mavform.authority``: (1 − δ) u_max ≥ ‖a_L − f_a‖ + d̄ at every t);
    #: False: faults may exceed it (the sweep's ``--any-authority``; campaigns unless their family says so)
    within_authority: bool = False


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def draw_offsets(rng: np.random.Generator, n: int, funnel: Funnel, safe_distance_m: float,
                 max_tries: int = 10_000, spec: DrawSpec = DrawSpec()) -> np.ndarray:
    """(n, 3) offsets on a jittered grid behind the leader that pass (10) and keep clear of the leader (m)."""
    fspec = FunnelSpec.from_scenario(funnel)
    reach = 2.0 * float(np.linalg.norm(fspec.M[:3] * fspec.rho0[:3]))
    cols = int(math.ceil(math.sqrt(n))) + 1
    rows = int(math.ceil(n / cols)) + 1
    cells = np.array([(r, c) for r in range(1, rows + 1) for c in range(cols)], dtype=float)
    for _ in range(max_tries):
        pitch = rng.uniform(*spec.pitch_m)
        pick = cells[rng.choice(len(cells), size=n, replace=False)]
        offsets = np.column_stack([-pitch * pick[:, 0], pitch * (pick[:, 1] - (cols - 1) / 2), np.zeros(n)])
        offsets[:, :2] += rng.uniform(-spec.jitter, spec.jitter, (n, 2)) * pitch
        offsets[:, 2] = rng.uniform(-spec.vertical_m, spec.vertical_m, n)
        offsets = np.round(offsets, 2)          # what the scenario file holds is what is checked
        pair = np.linalg.norm(offsets[:, None] - offsets[None], axis=2)[np.triu_indices(n, 1)]
        leader_clearance = np.linalg.norm(offsets, axis=1).min() - 0.5 * reach - safe_distance_m
        if (pair.size and pair.min() < spec.min_spacing_m) or leader_clearance < 0:
            continue
        try:
            check_separation(offsets, fspec, safe_distance_m)
        except FunnelError:
            continue
        return offsets
    raise FunnelError(f"draw_offsets: no valid formation for {n} followers in {max_tries} draws")


def _draw_faults(rng: np.random.Generator, n: int, d_bar: float, duration_s: float,
                 spec: DrawSpec = DrawSpec()) -> list[dict]:
    """``spec.fault_count`` faults as [[faults]] tables, in onset order (several on one follower add up)."""
    count = int(rng.integers(spec.fault_count[0], spec.fault_count[1] + 1))
    draws = sorted(((float(np.round(rng.uniform(spec.onset_first_s, duration_s - spec.onset_before_end_s), 2)),
                     int(rng.integers(1, n + 1)), str(rng.choice(spec.fault_kinds))) for _ in range(count)))
    losses: dict[int, float] = {}
    out = []
    for onset, uav, kind in draws:
        table: dict = {"uav": uav, "onset_s": onset}
        parts = kind.split("+")
        if "loss" in parts:
            delta = float(np.round(rng.uniform(*spec.delta), 3))
            if losses.get(uav, 0.0) + delta <= spec.max_loss_per_uav:
                losses[uav] = losses.get(uav, 0.0) + delta
                table["delta"] = delta
            parts = [p for p in parts if p != "loss"] or (["step"] if "delta" not in table else [])
        magnitude = rng.uniform(*spec.magnitude_dbar) * d_bar
        direction = _unit_vector(rng)
        if parts == ["step"]:
            table["amplitude_mps2"] = (magnitude * direction).round(4).tolist()
            table["shape"] = ["const"] * 3
        elif parts == ["sine"]:
            shape = str(rng.choice(["sin", "one_minus_cos"]))
            scale = 1.0 if shape == "sin" else 0.5                      # 1 − cos peaks at 2
            table["amplitude_mps2"] = (scale * magnitude * direction).round(4).tolist()
            table["shape"] = [shape] * 3
            table["omega_radps"] = [float(np.round(rng.uniform(*spec.omega_radps), 3))] * 3
        elif parts == ["ramp"]:
            rate = min(rng.uniform(*spec.ramp_rate_dbar_per_s) * d_bar, spec.ramp_end_mps2 / (duration_s - onset))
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


def _round(x: float, digits: int) -> float:
    return float(np.round(x, digits))


def draw_doc(rng: np.random.Generator, base: Scenario, *, seed: int = 0, duration_s: float = DURATION_S,
             spec: DrawSpec = DrawSpec(), name: str | None = None) -> tuple[dict, str, bool]:
    """The drawn scenario as a complete document (not yet validated), its graph kind and whether its weights
    are unit. ``seed`` becomes the scenario's seed; every other value comes from ``rng`` (module docstring)."""
    n = int(rng.integers(spec.followers[0], spec.followers[1] + 1))
    kind = str(rng.choice(spec.graph_kinds))
    unit = bool(rng.random() < spec.unit_weight_probability)
    top = random_pinned_digraph(rng, n, kind, unit_weights=unit)
    rate_hz = int(rng.integers(spec.rate_hz[0], spec.rate_hz[1] + 1))
    gamma_gain = _round(math.exp(rng.uniform(math.log(spec.gamma_gain[0]), math.log(spec.gamma_gain[1]))), 3)
    d_bar = _round(rng.uniform(*spec.d_bar_mps2), 3)
    level = float(rng.uniform(*spec.wind_level))
    paper = Disturbance()
    dist = replace(base.disturbance, d_bar_mps2=d_bar,
                   sine_amplitude_mps2=round(level * paper.sine_amplitude_mps2 / paper.d_bar_mps2 * d_bar, 4),
                   fast_amplitude_mps2=round(level * paper.fast_amplitude_mps2 / paper.d_bar_mps2 * d_bar, 4),
                   noise_std_mps2=round(level * paper.noise_std_mps2 / paper.d_bar_mps2 * d_bar, 4))
    offsets = draw_offsets(rng, n, base.funnel, base.safe_distance_m, spec=spec)
    observer_amplitude = _round(rng.uniform(*spec.observer_amplitude), 3)
    omega = _round(rng.uniform(*spec.perturbation_radps), 3)
    faults = _draw_faults(rng, n, d_bar, duration_s, spec)
    leader = base.leader
    for key in ("radius_m", "speed_mps", "climb_mps"):
        bounds = getattr(spec, f"leader_{key}")
        if bounds is not None:
            leader = replace(leader, **{key: _round(rng.uniform(*bounds), 3)})
    if spec.wind_omega_scale is not None:
        scale = float(rng.uniform(*spec.wind_omega_scale))
        dist = replace(dist, sine_omega_radps=tuple(_round(w * scale, 4) for w in dist.sine_omega_radps),
                       fast_omega_radps=_round(dist.fast_omega_radps * scale, 4))
    scn = replace(base, name=name or f"sweep-{seed}", seed=int(seed), duration_s=float(duration_s),
                  dt_s=1.0 / rate_hz, pinning=top.pinning, adjacency=top.adjacency, offsets_m=offsets,
                  gamma_gain=gamma_gain, disturbance=dist, observer_perturbation=observer_amplitude,
                  perturbation_omega_radps=omega, leader=leader, faults=())
    doc = scenario_doc(scn)
    doc["faults"] = faults
    return doc, kind, unit


def draw_scenario(rng: np.random.Generator, base: Scenario, *, seed: int = 0, duration_s: float = DURATION_S,
                  spec: DrawSpec = DrawSpec(), name: str | None = None) -> Scenario:
    """A random scenario (:func:`draw_doc`) over ``base``, validated like a scenario file; its ``source`` is
    ``sweep:<graph kind>:<unit|random>`` (:func:`graph_label`)."""
    doc, kind, unit = draw_doc(rng, base, seed=seed, duration_s=duration_s, spec=spec, name=name)
    drawn = validate(doc, f"<sweep seed {seed}>", doc["scenario"]["name"])
    if spec.within_authority:
        from mavform.authority import authority

        tries = 0
        while authority(drawn).beyond:     # the same rng goes on: a seed still gives one scenario
            tries += 1
            if tries > AUTHORITY_TRIES:
                raise ValueError(f"draw of seed {seed}: no fault set within the control authority in "
                                 f"{AUTHORITY_TRIES} draws (faults.within_authority)")
            doc["faults"] = _draw_faults(rng, drawn.n_followers, drawn.disturbance.d_bar_mps2, duration_s, spec)
            drawn = validate(doc, f"<sweep seed {seed}>", doc["scenario"]["name"])
    return replace(drawn, source=f"sweep:{kind}:{'unit' if unit else 'random'}")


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
