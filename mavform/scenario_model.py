"""The scenario's data: frozen dataclasses, one per table, and the checks before flight. Pure.

Loading (files, ``base`` layering) is in :mod:`mavform.scenario`, validation of a document in
:mod:`mavform.scenario_schema`. Frame: ENU (x east, y north, z up), SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from mavform.errors import ScenarioError

FAULT_SHAPES = ("const", "sin", "one_minus_cos", "ramp")
#: an extra follower of :meth:`Scenario.with_followers` is at least this far from every other slot: the V
#: pattern's spacing between ranks (30 m back, 30 m out)
EXTRA_SPACING_M = 30.0 * 2 ** 0.5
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
    funnel_start: str = "predicted"     # "predicted" (each funnel holds its follower's predicted start-up
    #                                     transient, mavform.core.ppc) | "measured" (first errors only: the paper's)
    threshold: str = "sampled"          # detection γ: "sampled" (bounds the sampled residual) | "paper" (ERRATA 4)
    output: str = "accel"               # what the supervisor sends (docs/autopilots.md): accel | px4-attitude |
    #                                     ardupilot-attitude | ardupilot-slew
    airframe: str = "ideal"             # what the SITL flies: ideal (the paper's) | realistic | jsbsim:<model>
    design: str = "envelope"            # law and funnel with an attitude output: "envelope" (mavform.core.envelope)
    #                                     | "paper" (the paper's, unchanged; it diverges through attitude loops)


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
        V pattern 30 m further back per pair, skipping a slot closer than :data:`EXTRA_SPACING_M` (the pattern's own
        spacing) to a taken one (a file's formation may hold the pattern's first slots). Faults on followers beyond
        ``n`` are dropped. The caller runs :func:`preflight` on the result (the separation condition (10)).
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
        slot = k                            # the V pattern's next candidate (its i-th slot: 30 m back per pair)
        for i in range(k, n):
            while True:                     # skip a candidate within the pattern's own spacing of a taken slot
                rank = 1 + slot // 2
                candidate = np.array([-30.0 * rank, 30.0 * rank * (1 if slot % 2 == 0 else -1), 0.0])
                slot += 1
                if np.linalg.norm(offsets[:i] - candidate, axis=1).min() >= EXTRA_SPACING_M - 1e-9:   # i >= k >= 1
                    break
            offsets[i] = candidate
        faults = tuple(f for f in self.faults if f.uav <= n)
        return replace(self, pinning=pinning, adjacency=adjacency, offsets_m=offsets, faults=faults)


def with_followers_checked(scn: Scenario, n: int, option: str = "--followers") -> tuple[Scenario, list[int]]:
    """:meth:`Scenario.with_followers` for a command line's ``--followers N``, checked as a file is
    (:func:`preflight`: it was not, and a file's formation extended by the V pattern could put two followers in
    one slot, flown 0.0 m apart); an error names the option. Returns the scenario and the UAVs whose faults were
    dropped (beyond ``n``), for the caller to say."""
    out = scn.with_followers(n)
    if out is scn:
        return out, []
    try:
        preflight(out)
    except ScenarioError as exc:
        raise type(exc)(f"{option} {n}: the formation extended to {n} followers fails: {exc}") from None
    return out, sorted({f.uav for f in scn.faults if f.uav > n})


def preflight(scn: Scenario) -> None:
    """Checks before flight: the detection threshold's margin, the leader's path inside the airframe's
    envelope, Assumption 1 on the graph and the separation condition (10) (ERRATA 14)."""
    from mavform.core.detection import check_threshold
    from mavform.core.envelope import check_leader_path
    from mavform.core.graph import Topology
    from mavform.core.ppc import FunnelSpec, check_separation

    check_threshold(scn)
    check_leader_path(scn)
    Topology(scn.adjacency, scn.pinning).check()
    check_separation(scn.offsets_m, FunnelSpec.from_scenario(scn.funnel), scn.safe_distance_m)
