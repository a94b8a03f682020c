"""Scenarios: frozen dataclasses loaded from TOML, validated with the field name in every error.

The built-in default is ``mavform/scenarios/paper.toml`` (the paper's Section 5 as pinned in
``shared/scenario-paper.md``). Frame: ENU (x east, y north, z up), SI units.

A file means what it says (docs/scenarios.md): it is complete on its own, or it names the scenario it changes with
``base = "paper"`` (a built-in name or a ``.toml`` path relative to the file) and is layered over it
(:func:`layered`). The validation of a complete document is in :mod:`mavform.scenario_schema`.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mavform.errors import ScenarioError

FAULT_SHAPES = ("const", "sin", "one_minus_cos", "ramp")
_SHAPE_KIND = {"const": "step", "sin": "sine", "one_minus_cos": "sine", "ramp": "ramp"}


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
        """What the fault is: ``loss`` for δ > 0, then the additive part's shapes (``step``, ``sine``, ``ramp``),
        joined by ``+``: ``step``, ``loss``, ``loss+sine``, ``step+ramp`` ... (``one_minus_cos`` is a sine)."""
        parts = ["loss"] if self.delta else []
        shapes = {_SHAPE_KIND[s] for s, a in zip(self.shape, self.amplitude_mps2) if a}
        return "+".join(parts + [k for k in ("step", "sine", "ramp") if k in shapes])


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
# loading: files, bases, layering

def parse_scenario(doc: dict, source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document into a :class:`Scenario` (errors name the field).

    A ``base`` in ``doc`` is applied first (a built-in name, or a path relative to ``source``'s folder)."""
    from mavform.scenario_schema import validate

    here = Path(source).parent if source.endswith(".toml") else Path.cwd()
    merged, inherited = _with_base(doc, here, ())
    try:
        return validate(merged, source, Path(source).stem if source.endswith(".toml") else "scenario")
    except ScenarioError as exc:
        raise _blame_the_base(exc, inherited, doc.get("base")) from None


def preflight(scn: Scenario) -> None:
    """Checks before flight: Assumption 1 on the graph and the separation condition (10) (ERRATA 14)."""
    from mavform.core.detection import check_threshold
    from mavform.core.graph import Topology
    from mavform.core.ppc import FunnelSpec, check_separation

    check_threshold(scn)
    Topology(scn.adjacency, scn.pinning).check()
    check_separation(scn.offsets_m, FunnelSpec.from_scenario(scn.funnel), scn.safe_distance_m)


def builtin_dir() -> Path:
    return Path(__file__).resolve().parent / "scenarios"


def default_scenario_path() -> Path:
    return builtin_dir() / "paper.toml"


def builtin_names() -> list[str]:
    """The names a ``base`` may give: the stems of ``mavform/scenarios/*.toml``."""
    return sorted(p.stem for p in builtin_dir().glob("*.toml"))


def _read_toml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {str(path)!r}: invalid TOML ({exc})") from None


def _base_path(base, here: Path) -> Path:
    names = builtin_names()
    if isinstance(base, str) and base in names:
        return builtin_dir() / f"{base}.toml"
    if isinstance(base, str) and base.endswith(".toml"):
        return (here / base).resolve()
    raise ScenarioError(f"base: expected a built-in scenario ({', '.join(names)}) or a .toml path, got {base!r}")


def _with_base(doc: dict, here: Path, seen: tuple[Path, ...]) -> tuple[dict, set[str]]:
    """``doc`` with its ``base`` chain applied, and the fields it inherited (``table.key``, ``table`` for a
    whole table or array)."""
    if "base" not in doc:
        return doc, set()
    path = _base_path(doc["base"], here)
    if path in seen:
        raise ScenarioError(f"base: {doc['base']!r} is a base of itself")
    base, _ = _with_base(_read_toml(path), path.parent, seen + (path,))
    own = {k: v for k, v in doc.items() if k != "base"}
    inherited = set()
    for key, value in base.items():
        if key not in own:
            inherited.add(key)
        elif isinstance(value, dict) and isinstance(own[key], dict):
            inherited.update(f"{key}.{k}" for k in value if k not in own[key])
    merged = layered(own, base)
    if "scenario" in merged and "name" not in own.get("scenario", {}):
        merged["scenario"] = {k: v for k, v in merged["scenario"].items() if k != "name"}   # the file's own name
    return merged, inherited


def _blame_the_base(exc: ScenarioError, inherited: set[str], base) -> ScenarioError:
    """``exc`` with a note when the field it names came from the base, not from the file."""
    match = re.match(r"([A-Za-z_]+)(?:\[\d+\])?(?:\.([A-Za-z_0-9]+))?", str(exc))
    if not inherited or not match:
        return exc
    table, key = match.groups()
    if table in inherited or f"{table}.{key}" in inherited:
        field_name = table if table in inherited else f"{table}.{key}"
        return type(exc)(f"{exc} ({field_name} comes from base {base!r}: this file does not set it; "
                         f"give it here to match the file's other changes)")
    return exc


def layered(doc: dict, base: dict) -> dict:
    """``doc`` over ``base``: keys merge within a table (the file's replace the base's); an array
    (``[[faults]]``) replaces the base's whole, ``faults = []`` removes them."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for key, value in doc.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario TOML file; ``None`` gives the built-in paper scenario.

    A file is complete on its own or names its base (``base = "paper"``); see :func:`layered` and
    docs/scenarios.md. Its name defaults to the file's stem.
    """
    path = default_scenario_path() if path is None else Path(path)
    return parse_scenario(_read_toml(path), source=str(path))
