"""Scenarios: frozen dataclasses loaded from TOML, validated with the field name in every error.

The built-in default is ``mavform/scenarios/paper.toml`` (the paper's Section 5 as pinned in
``shared/scenario-paper.md``). Frame: ENU (x east, y north, z up), SI units.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavform.errors import ScenarioError

FAULT_SHAPES = ("const", "sin", "one_minus_cos", "ramp")


@dataclass(frozen=True)
class Leader:
    kind: str = "spiral"
    radius_m: float = 100.0
    speed_mps: float = 20.0
    climb_mps: float = 1.5
    altitude_m: float = 100.0


@dataclass(frozen=True)
class Funnel:
    """Definition 2 for position (components 1-3) and velocity (4-6)."""

    position_rho0_m: float = 9.0
    position_rho_inf_m: float = 0.5
    velocity_rho0_mps: float = 12.0
    velocity_rho_inf_mps: float = 2.0
    decay_per_s: float = 0.6
    M: float = 1.0

    @property
    def rho0(self) -> np.ndarray:
        return np.repeat([self.position_rho0_m, self.velocity_rho0_mps], 3)

    @property
    def rho_inf(self) -> np.ndarray:
        return np.repeat([self.position_rho_inf_m, self.velocity_rho_inf_mps], 3)


@dataclass(frozen=True)
class Disturbance:
    d_bar_mps2: float = 0.6
    sine_amplitude_mps2: float = 0.25
    sine_omega_radps: tuple[float, float, float] = (0.4, 0.5, 0.7)
    fast_amplitude_mps2: float = 0.12
    fast_omega_radps: float = 1.3
    noise_std_mps2: float = 0.05
    noise_tau_s: float = 1.0


@dataclass(frozen=True)
class FaultSpec:
    """f = -delta u + u_a, u_a(tau) = amplitude * shape(omega tau), tau = t - onset (scenario table)."""

    uav: int
    onset_s: float
    amplitude_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape: tuple[str, str, str] = ("const", "const", "const")
    omega_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    delta: float = 0.0

    @property
    def kind(self) -> str:
        """DESIGN §7 kind: step / sine / ramp, 'mult' for a pure loss of effectiveness."""
        if not any(self.amplitude_mps2):
            return "mult"
        shapes = {s for s, a in zip(self.shape, self.amplitude_mps2) if a}
        if shapes <= {"const"}:
            return "step"
        if "ramp" in shapes:
            return "ramp"
        return "sine"


@dataclass(frozen=True)
class Control:
    """Implementation choices beyond the paper (docs/control.md); defaults are the sound variants."""

    gains: str = "synthesized"          # "synthesized" | "hand"
    observer_G: str = "designed"        # "designed" | "lmi" (LMI design, slower) | "printed" (the paper's G_i)
    trigger: str = "dynamic"            # "static" (23) | "dynamic" (ERRATA 11) | "periodic"
    trigger_hold: str = "model"         # "model" (held sample propagated by the model) | "zoh" (paper)
    gain_floor: float = 1.0             # ERRATA 16: linear floor on y (s >= sqrt(floor)); 1 = the certified s_lo; 0 = off
    r_cap_position: float = 0.95        # ERRATA 15: barrier cap, |r|/M, position components
    r_cap_velocity: float = 0.85        # ... velocity components
    leader_accel: str = "published"     # "published" (leader's target) | "derivative" | "none"
    compensate: str = "always"           # "after_detection" | "always" | "never"
    neighbour_signal: str = "S_j eps_j"  # ERRATA 13: "S_j eps_j" (29) or "S_i eps_j" (25)
    threshold: str = "sampled"          # detection γ: "sampled" (bounds the sampled residual) | "paper" (ERRATA 4)


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    duration_s: float
    dt_s: float
    pinning: np.ndarray            # (N,)
    adjacency: np.ndarray          # (N, N)
    leader: Leader
    offsets_m: np.ndarray          # (N, 3)
    safe_distance_m: float
    position_error_m: float
    velocity_error_mps: float
    funnel: Funnel
    gamma_gain: float
    eta: float
    pi_gain: float
    min_interval_s: float
    W: np.ndarray                  # (3, 3)
    M: np.ndarray                  # (3, 6)
    observer_perturbation: float
    perturbation_omega_radps: float
    disturbance: Disturbance
    command_limit_mps2: float
    faults: tuple[FaultSpec, ...]
    control: Control = field(default_factory=Control)
    source: str = "<built-in>"

    @property
    def n_followers(self) -> int:
        return int(self.pinning.shape[0])

    def with_followers(self, n: int) -> "Scenario":
        """A scenario with ``n`` followers (for large-fleet runs and benchmarks).

        The first followers keep the scenario's graph and offsets; every extra follower is pinned to the leader
        and linked both ways to the previous extra one, so H + C stays diagonalisable with a real spectrum
        (the extra block is symmetric), as the decomposed synthesis assumes. Extra offsets continue the
        V pattern 30 m further back per pair. Faults on followers beyond ``n`` are dropped.
        """
        if n == self.n_followers:
            return self
        if n < 1:
            raise ScenarioError(f"followers: expected at least 1, got {n}")
        k = min(n, self.n_followers)
        adjacency = np.zeros((n, n))
        pinning = np.ones(n)
        adjacency[:k, :k] = self.adjacency[:k, :k]
        pinning[:k] = self.pinning[:k]
        if k < self.n_followers and pinning[:k].sum() == 0:
            pinning[0] = 1.0
        for i in range(k + 1, n):
            adjacency[i, i - 1] = adjacency[i - 1, i] = 1.0
        offsets = np.zeros((n, 3))
        offsets[:k] = self.offsets_m[:k]
        for i in range(k, n):
            rank = 1 + i // 2
            offsets[i] = [-30.0 * rank, 30.0 * rank * (1 if i % 2 == 0 else -1), 0.0]
        faults = tuple(f for f in self.faults if f.uav <= n)
        return replace(self, pinning=pinning, adjacency=adjacency, offsets_m=offsets, faults=faults)


# ----------------------------------------------------------------------------------------------------------
# loading and validation

def _num(table: dict, key: str, where: str, *, positive: bool = False, nonneg: bool = False,
         default: Any = None) -> float:
    if key not in table:
        if default is not None:
            return float(default)
        raise ScenarioError(f"{where}.{key}: missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}.{key}: expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{where}.{key}: expected > 0, got {value!r}")
    if nonneg and value < 0:
        raise ScenarioError(f"{where}.{key}: expected >= 0, got {value!r}")
    return float(value)


def _array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: expected a numeric array of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ScenarioError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}: non-finite value")
    return arr


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key (expected one of: {', '.join(sorted(allowed))})")


def _table(doc: dict, key: str) -> dict:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table")
    return value


def _dataclass_from(cls, table: dict, where: str):
    names = {f.name: f for f in fields(cls)}
    _check_keys(table, set(names), where)
    kwargs = {}
    for name, f in names.items():
        if name not in table:
            continue
        default = f.default
        value = table[name]
        if isinstance(default, str):
            if not isinstance(value, str):
                raise ScenarioError(f"{where}.{name}: expected a string, got {value!r}")
            kwargs[name] = value
        elif isinstance(default, tuple):
            kwargs[name] = tuple(float(x) for x in _array(value, (len(default),), f"{where}.{name}"))
        else:
            kwargs[name] = _num(table, name, where)
    return cls(**kwargs)


def _fault(table: dict, i: int, n: int) -> FaultSpec:
    where = f"faults[{i}]"
    _check_keys(table, {"uav", "onset_s", "amplitude_mps2", "shape", "omega_radps", "delta"}, where)
    uav = table.get("uav")
    if not isinstance(uav, int) or isinstance(uav, bool) or not 1 <= uav <= n:
        raise ScenarioError(f"{where}.uav: expected a follower id 1..{n}, got {uav!r}")
    onset = _num(table, "onset_s", where, nonneg=True)
    amp = tuple(_array(table.get("amplitude_mps2", [0, 0, 0]), (3,), f"{where}.amplitude_mps2"))
    shape = table.get("shape", ["const"] * 3)
    if isinstance(shape, str):
        shape = [shape] * 3
    if not isinstance(shape, list) or len(shape) != 3 or any(s not in FAULT_SHAPES for s in shape):
        raise ScenarioError(f"{where}.shape: expected 3 of {FAULT_SHAPES}, got {shape!r}")
    omega = tuple(_array(table.get("omega_radps", [0, 0, 0]), (3,), f"{where}.omega_radps"))
    delta = _num(table, "delta", where, default=0.0)
    if not 0.0 <= delta <= 1.0:
        raise ScenarioError(f"{where}.delta: expected 0 <= delta <= 1, got {delta}")
    return FaultSpec(uav, onset, tuple(float(a) for a in amp), tuple(shape), tuple(float(w) for w in omega),
                     delta)


def parse_scenario(doc: dict, source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document into a :class:`Scenario` (errors name the field)."""
    _check_keys(doc, {"scenario", "graph", "leader", "formation", "initial", "funnel", "detection", "trigger",
                      "perturbation", "disturbance", "limits", "faults", "control"}, "scenario file")
    sc = _table(doc, "scenario")
    _check_keys(sc, {"name", "seed", "duration_s", "dt_s"}, "scenario")
    name = sc.get("name", Path(source).stem)
    seed = sc.get("seed", 1)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError(f"scenario.seed: expected a non-negative integer, got {seed!r}")
    duration = _num(sc, "duration_s", "scenario", positive=True, default=40.0)
    dt = _num(sc, "dt_s", "scenario", positive=True, default=0.02)
    if dt > 0.1:
        raise ScenarioError(f"scenario.dt_s: expected <= 0.1 s, got {dt}")

    graph = _table(doc, "graph")
    _check_keys(graph, {"pinning", "adjacency"}, "graph")
    if "pinning" not in graph:
        raise ScenarioError("graph.pinning: missing")
    pinning = np.asarray(graph["pinning"], dtype=float) if isinstance(graph["pinning"], list) else None
    if pinning is None or pinning.ndim != 1 or pinning.size == 0:
        raise ScenarioError(f"graph.pinning: expected a list of N pinning gains, got {graph['pinning']!r}")
    n = pinning.size
    pinning = _array(pinning, (n,), "graph.pinning")
    if np.any(pinning < 0):
        raise ScenarioError("graph.pinning: gains must be >= 0")
    adjacency = _array(graph.get("adjacency", np.zeros((n, n)).tolist()), (n, n), "graph.adjacency")
    if np.any(adjacency < 0):
        raise ScenarioError("graph.adjacency: weights must be >= 0")
    if np.any(np.diag(adjacency) != 0):
        raise ScenarioError("graph.adjacency: the diagonal must be zero (no self-loops)")

    leader = _dataclass_from(Leader, _table(doc, "leader"), "leader")
    if leader.kind not in ("spiral", "line", "circle"):
        raise ScenarioError(f"leader.kind: expected 'spiral', 'circle' or 'line', got {leader.kind!r}")
    if leader.speed_mps <= 0 or (leader.kind != "line" and leader.radius_m <= 0):
        raise ScenarioError("leader.speed_mps / leader.radius_m: expected > 0")

    form = _table(doc, "formation")
    _check_keys(form, {"offsets_m", "safe_distance_m"}, "formation")
    if "offsets_m" not in form:
        raise ScenarioError("formation.offsets_m: missing")
    offsets = _array(form["offsets_m"], (n, 3), "formation.offsets_m")
    ds = _num(form, "safe_distance_m", "formation", positive=True, default=10.0)

    init = _table(doc, "initial")
    _check_keys(init, {"position_error_m", "velocity_error_mps"}, "initial")
    pe = _num(init, "position_error_m", "initial", nonneg=True, default=5.0)
    ve = _num(init, "velocity_error_mps", "initial", nonneg=True, default=3.0)

    funnel = _dataclass_from(Funnel, _table(doc, "funnel"), "funnel")
    for f_ in fields(Funnel):
        if getattr(funnel, f_.name) <= 0:
            raise ScenarioError(f"funnel.{f_.name}: expected > 0, got {getattr(funnel, f_.name)}")
    if funnel.position_rho_inf_m > funnel.position_rho0_m or funnel.velocity_rho_inf_mps > funnel.velocity_rho0_mps:
        raise ScenarioError("funnel: rho_inf must not exceed rho0 (Definition 2 needs a decreasing funnel)")
    if pe >= funnel.M * funnel.position_rho0_m or ve >= funnel.M * funnel.velocity_rho0_mps:
        raise ScenarioError("initial: the initial errors must lie inside the funnel M*rho(0)")

    det = _table(doc, "detection")
    _check_keys(det, {"gamma_gain"}, "detection")
    gamma_gain = _num(det, "gamma_gain", "detection", positive=True, default=5.0)
    if gamma_gain <= 0.5:
        raise ScenarioError("detection.gamma_gain: expected > 0.5 so that Gamma - sym(Lambda) > 0 (ERRATA 4)")

    trig = _table(doc, "trigger")
    _check_keys(trig, {"eta", "pi_gain", "min_interval_s"}, "trigger")
    eta = _num(trig, "eta", "trigger", nonneg=True, default=0.5)
    if eta > 1:
        raise ScenarioError(f"trigger.eta: expected 0 <= eta <= 1, got {eta}")
    pi_gain = _num(trig, "pi_gain", "trigger", positive=True, default=1.0)
    l0 = _num(trig, "min_interval_s", "trigger", positive=True, default=0.025)

    pert = _table(doc, "perturbation")
    _check_keys(pert, {"W", "M", "observer_amplitude", "frequency_radps"}, "perturbation")
    W = _array(pert.get("W", np.eye(3).tolist()), (3, 3), "perturbation.W")
    Mp = _array(pert.get("M", np.zeros((3, 6)).tolist()), (3, 6), "perturbation.M")
    obs_amp = _num(pert, "observer_amplitude", "perturbation", nonneg=True, default=0.0)
    pert_w = _num(pert, "frequency_radps", "perturbation", nonneg=True, default=1.0)

    dist = _dataclass_from(Disturbance, _table(doc, "disturbance"), "disturbance")
    if dist.d_bar_mps2 <= 0:
        raise ScenarioError("disturbance.d_bar_mps2: expected > 0 (the detection threshold needs it)")
    if dist.noise_tau_s <= 0:
        raise ScenarioError("disturbance.noise_tau_s: expected > 0")

    lim = _table(doc, "limits")
    _check_keys(lim, {"command_mps2"}, "limits")
    u_max = _num(lim, "command_mps2", "limits", positive=True, default=30.0)

    raw_faults = doc.get("faults", [])
    if not isinstance(raw_faults, list) or not all(isinstance(f, dict) for f in raw_faults):
        raise ScenarioError("faults: expected an array of tables ([[faults]])")
    faults = tuple(_fault(f, i, n) for i, f in enumerate(raw_faults))

    control = _dataclass_from(Control, _table(doc, "control"), "control")
    _check_choice(control.gains, ("synthesized", "hand"), "control.gains")
    _check_choice(control.observer_G, ("designed", "lmi", "printed"), "control.observer_G")
    _check_choice(control.trigger, ("static", "dynamic", "periodic"), "control.trigger")
    _check_choice(control.trigger_hold, ("model", "zoh"), "control.trigger_hold")
    _check_choice(control.leader_accel, ("published", "derivative", "none"), "control.leader_accel")
    _check_choice(control.compensate, ("after_detection", "always", "never"), "control.compensate")
    _check_choice(control.neighbour_signal, ("S_j eps_j", "S_i eps_j"), "control.neighbour_signal")
    for cap in ("r_cap_position", "r_cap_velocity"):
        if not 0 < getattr(control, cap) < 1:
            raise ScenarioError(f"control.{cap}: expected 0 < cap < 1, got {getattr(control, cap)}")
    if not 0 <= control.gain_floor <= 1:
        raise ScenarioError(f"control.gain_floor: expected 0 <= floor <= 1, got {control.gain_floor}")

    scn = Scenario(name=str(name), seed=seed, duration_s=duration, dt_s=dt, pinning=pinning,
                    adjacency=adjacency, leader=leader, offsets_m=offsets, safe_distance_m=ds,
                    position_error_m=pe, velocity_error_mps=ve, funnel=funnel, gamma_gain=gamma_gain,
                    eta=eta, pi_gain=pi_gain, min_interval_s=l0, W=W, M=Mp, observer_perturbation=obs_amp,
                    perturbation_omega_radps=pert_w, disturbance=dist, command_limit_mps2=u_max,
                    faults=faults, control=control, source=source)
    preflight(scn)
    return scn


def preflight(scn: Scenario) -> None:
    """Checks before flight: Assumption 1 on the graph and the separation condition (10) (ERRATA 14)."""
    from mavform.core.detection import check_threshold
    from mavform.core.graph import Topology
    from mavform.core.ppc import FunnelSpec, check_separation

    check_threshold(scn)
    Topology(scn.adjacency, scn.pinning).check()
    check_separation(scn.offsets_m, FunnelSpec.from_scenario(scn.funnel), scn.safe_distance_m)


def _check_choice(value: str, choices: tuple[str, ...], where: str) -> None:
    if value not in choices:
        raise ScenarioError(f"{where}: expected one of {choices}, got {value!r}")


def default_scenario_path() -> Path:
    return Path(__file__).resolve().parent / "scenarios" / "paper.toml"


def _read_toml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: invalid TOML ({exc})") from None


def layered(doc: dict, base: dict) -> dict:
    """``doc`` over ``base``: each table's keys replace the base's; arrays (``[[faults]]``) replace whole."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for key, value in doc.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario TOML file; ``None`` gives the built-in paper scenario.

    A file is layered over the built-in scenario (:func:`layered`): it needs to say only what it changes, e.g.
    ``[funnel] decay_per_s = 1.0``. Its name defaults to the file's stem.
    """
    builtin = default_scenario_path()
    base = _read_toml(builtin)
    if path is None:
        return parse_scenario(base, source=str(builtin))
    path = Path(path)
    doc = _read_toml(path)
    merged = layered(doc, base)
    merged["scenario"].setdefault("name", path.stem)
    if "name" not in doc.get("scenario", {}):
        merged["scenario"]["name"] = path.stem
    return parse_scenario(merged, source=str(path))
