"""Gain sets for the law (26) and the observer (21), and the documented hand design.

Coordinates (docs/control.md): K1, K2 act on the *normalised* PPC signal

    y_i = D∞ S_i ε_i,   D∞ = diag((M ρ_∞,c)²),

so that near the origin and at the end of the funnel y_i ≈ h_i: K is then read in plain PD units (m/s² per m,
per m/s). The paper's K acting on S_i ε_i directly is ``K @ D∞`` (:meth:`GainSet.paper_K1`). Near the origin
y_c = s_c² h_c with the PPC factor s_c² = (ρ_∞,c/ρ_c)² · g(r_c) (g ≥ 1 grows toward the funnel edge) and the
gain floor (ERRATA 16) keeps s_c ≥ s_floor; ``s_range`` is the range of s over which the design is certified.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from mavform.core.graph import laplacian
from mavform.core.model import G_PRINTED, LAMBDA, PFRAK, zoh_double_integrator
from mavform.errors import MavformError

__all__ = ["G_PRINTED", "LAMBDA", "PFRAK", "GainSet", "hand_gains", "hand_observer", "observer_error_matrix",
           "perturbation_in_y", "sampled_radius"]


@dataclass(frozen=True)
class GainSet:
    """K1, K2 (3×6, on the normalised PPC signal), L (6×6), G (3×6) and what certifies them."""

    K1: np.ndarray
    K2: np.ndarray
    L: np.ndarray
    G: np.ndarray
    s_range: tuple[float, float]
    source: str                       # "hand" | "synthesized" | "file:<path>"
    rho: float | None = None          # tracking-loop H∞ level (LMI)
    verified_hinf: float | None = None
    rho_composite: float | None = None
    solver: str | None = None
    status: str | None = None
    solve_time_s: float | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        for name, shape in (("K1", (3, 6)), ("K2", (3, 6)), ("L", (6, 6)), ("G", (3, 6))):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise MavformError(f"gains.{name}: expected shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise MavformError(f"gains.{name}: non-finite entry")
            object.__setattr__(self, name, value)
        lo, hi = self.s_range
        if not 0 <= lo <= hi:
            raise MavformError(f"gains.s_range: expected 0 <= lo <= hi, got {self.s_range}")

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("K1", "K2", "L", "G"):
            d[k] = getattr(self, k).tolist()
        d["s_range"] = list(self.s_range)
        extra = d.pop("extra")
        d.update(extra)
        return d

    @classmethod
    def from_json(cls, d: dict, source: str = "file") -> "GainSet":
        """The gain set of a gains.json document (DESIGN §9) already parsed; reading the file is
        :func:`mavform.gainsfile.read_gains`'s job (core does no I/O)."""
        if not isinstance(d, dict):
            raise MavformError(f"expected a JSON object with K1, K2, L, G, s_range, got a {type(d).__name__}")
        missing = [k for k in ("K1", "K2", "L", "G", "s_range") if k not in d]
        if missing:
            raise MavformError(f"missing key {missing[0]!r}")
        arrays = {}
        for name in ("K1", "K2", "L", "G"):
            try:
                arrays[name] = np.asarray(d[name], dtype=float)
            except (TypeError, ValueError):
                raise MavformError(f"gains.{name}: expected a matrix of numbers, got {d[name]!r:.60}") from None
        s_range = d["s_range"]
        if not (isinstance(s_range, (list, tuple)) and len(s_range) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in s_range)):
            raise MavformError(f"gains.s_range: expected [lo, hi] (two numbers), got {s_range!r:.60}")
        return cls(arrays["K1"], arrays["K2"], arrays["L"], arrays["G"], (float(s_range[0]), float(s_range[1])),
                   source, d.get("rho"), d.get("verified_hinf"), d.get("rho_composite"), d.get("solver"),
                   d.get("status"), d.get("solve_time_s"))


def observer_error_matrix(L: np.ndarray, G: np.ndarray) -> np.ndarray:
    """The 9×9 error system of (22) with Ξ̃* = Ξ* − Ξ: [[Λ + 𝔓G − L, 𝔓], [−G(Λ + 𝔓G), −G𝔓]] (DESIGN §9)."""
    A = LAMBDA + PFRAK @ G
    return np.block([[A - L, PFRAK], [-G @ A, -G @ PFRAK]])


def hand_observer(pole: float = 15.0, g: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """G = [0 | g I₃] and a structured L placing the per-axis observer error poles at −pole (triple).

    Per axis the error system of (22) is 3×3 in (p̃, ṽ, ξ̃); with L = [[l1 I, 0], [l3 I, l4 I]] its characteristic
    polynomial is (s + l1)[(s − a)(s + g) + g²] + l3 (s + g), a = g − l4; matching (s + p)³ gives
    b = g − a = 3p²/g − p³/g², l1 = 3p − b, l3 = 3p² − g b − 3p b + b² (derivation in docs/control.md).
    """
    b = 3 * pole**2 / g - pole**3 / g**2
    l1, l4 = 3 * pole - b, b
    l3 = 3 * pole**2 - g * b - 3 * pole * b + b * b
    I3 = np.eye(3)
    L = np.block([[l1 * I3, np.zeros((3, 3))], [l3 * I3, l4 * I3]])
    G = np.hstack([np.zeros((3, 3)), g * I3])
    return L, G


def hand_gains(kp: float = 9.0, kv: float = 6.0, s_range: tuple[float, float] = (1.0, 1.5)) -> GainSet:
    """The documented hand design (before/alongside the LMI synthesis).

    K1 = K2 = [kp I₃, kv I₃] on the normalised signal: with the default gain floor (s ≥ 1) every mode of
    (H + C) ⊗ 𝔓K is a damped double integrator, s² + λ kv s + λ kp, for λ in spec(H + C) (real, 0.83 … 4.48 on
    the Section 5 graph). kp = 9, kv = 6 (pole placement: ωn = 3 rad/s, ζ = 1 at λ = 1) gives ωn = 2.7 rad/s,
    ζ = 0.91 at the slowest mode (λ = 0.83) and keeps λ_max kv s_hi² T = 1.2 < 2 in the sampled loop for
    s ≤ s_hi = 1.5; it stays Hurwitz at both perturbation vertices (ΔK = ±W M', kp ∈ [5.8, 12.2]).
    The observer: :func:`hand_observer` (error poles at −15, τ ≈ 0.07 s; a slower observer cannot follow the
    time-varying fault of Section 5 to 10 %: the estimation error of a triple pole at −p to a signal of
    frequency ω is ≈ 3ω/p).
    """
    K = np.hstack([kp * np.eye(3), kv * np.eye(3)])
    L, G = hand_observer()
    return GainSet(K, K.copy(), L, G, s_range, "hand")


def perturbation_in_y(scn) -> tuple[np.ndarray, np.ndarray]:
    """W and M' = M D∞⁻¹, D∞ = diag((M ρ∞,c)²): ΔK in the coordinates of y (module docstring)."""
    d_inf = (scn.funnel.M * scn.funnel.rho_inf) ** 2
    return np.asarray(scn.W, float), np.asarray(scn.M, float) / d_inf[None, :]


def sampled_radius(gains: GainSet, scn) -> float:
    """Spectral radius of the law's sampled tracking loop on ``scn``: max |eig(Φ − λΓ(K1 + F W M'))| over the
    modes λ of H + C and F ∈ {−I, 0, +I}, at the funnel's least gain (S = I), with (Φ, Γ) the ZOH at
    ``scn.dt_s`` and M' = M D∞⁻¹ the perturbation in these coordinates. ≥ 1: the gains do not hold the sampled
    loop at T even before the funnel raises them (the synthesis refuses such gains with a margin; hand gains
    and a gains.json are not checked otherwise). Cheap: no LMI, no scipy."""
    phi, gam = zoh_double_integrator(scn.dt_s)
    lams = np.linalg.eigvals(laplacian(scn.adjacency) + np.diag(np.asarray(scn.pinning, dtype=float)))
    w, m_y = perturbation_in_y(scn)
    wm = w @ m_y
    ks = np.stack([gains.K1 + f * wm for f in (-1.0, 0.0, 1.0)])                     # (3, 3, 6)
    loops = phi[None, None] - lams[None, :, None, None] * np.einsum("ij,cjk->cik", gam, ks)[:, None]
    return float(np.abs(np.linalg.eigvals(loops.reshape(-1, 6, 6))).max())
