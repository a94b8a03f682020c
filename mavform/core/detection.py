"""Fault detection observer (15), residual ‖z‖ (16), threshold γ (18), vectorised over followers.

Discretisation (ERRATA 7). A naive Euler/ZOH step of (15) holds Ξ over the sample and carries a position bias of
about vT/2 (≈ 0.2 m at 20 m/s), above γ, so every vehicle would alarm at t = 0. Here the observer is discretised
exactly for the nominal inter-sample motion: between samples Ξ follows the double integrator with the held command,
Ξ(t_k + τ) = e^{Λτ}Ξ_k + Γ_u(τ) u_k, so z = Ξ − X̂ obeys ż = (Λ − Γ)z exactly and

    X̂_{k+1} = e^{ΛT} Ξ_k + Γ_u(T) u_k − e^{(Λ−Γ)T} z_k,    z_k = Ξ_k − X̂_k.

Faults and disturbances then show up only through the one-step prediction error, as in (16). With no fault and no
disturbance the residual is zero to rounding. X̂(0) = Ξ(0) (ERRATA 5), so z_0 = 0: there is no initial transient.

Threshold. The residual actually computed obeys, with A_z = e^{(Λ−Γ)T} and f + d the unknown input,

    z_{k+1} = A_z z_k + ∫₀ᵀ e^{Λτ}𝔓 (f + d)(t_{k+1} − τ) dτ,

so for any ‖d(t)‖ ≤ d̄ (not only a d held over the step) and f = 0, for every k,

    ‖z_k‖ ≤ d̄ G_d,    G_d = ‖(I − A_z)⁻¹ Γ_u(T)‖₂ = √(A² + B²),   B = T / (1 − e^{−ΓT}),
                       A = T² (e^{−ΓT} / (1 − e^{−ΓT})² + 1 / (2 (1 − e^{−ΓT}))),

the exact ℓ∞-induced gain (sup over d and time; attained by a constant d; :func:`residual_gains` proves it and
also reports the generic ℓ1 bound Σ_m ∫‖A_z^m e^{Λτ}𝔓‖₂ dτ). The continuous-time value is √(1/Γ⁴ + 1/Γ²): B
exceeds 1/Γ by the factor ΓT / (1 − e^{−ΓT}) ≈ 1 + ΓT/2. ``rule="sampled"`` (default) uses

    γ = (1 + THRESHOLD_MARGIN) (G_d (d̄ + ε_u) + G_n ε_n)        (:func:`sampled_threshold`, margin 3 %)

with ε_u the command error the detector does not see and ε_n the float32 telemetry rounding. The paper's
continuous-time γ = d̄ ‖𝔓‖ / λ_min(Γ − sym(Λ)) (ERRATA 4, = d̄ / 4.5 for Γ = 5I; ``rule="paper"``) does not bound
the sampled residual in general: at Γ = 6, T = 0.025 s a constant wind at d̄ settles at 1.0008 of it.
:func:`check_threshold` (scenario validation) refuses a rule whose γ does not exceed the bound.
A constant fault is guaranteed to be seen only when ‖f‖ exceeds about 2 d̄ (ERRATA 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from mavform.core.model import LAMBDA, PFRAK, exp_lambda, zoh_double_integrator
from mavform.errors import ScenarioError

THRESHOLD_RULES = ("sampled", "paper")
#: γ = (1 + THRESHOLD_MARGIN) · bound for ``rule="sampled"``
THRESHOLD_MARGIN = 0.03
#: Telemetry is float32 (LOCAL_POSITION_NED): round-to-nearest errors, half the float32 spacing for coordinates
#: below 4096 m (spacing 2⁻¹² m) and speeds below 64 m/s (spacing 2⁻¹⁸ m/s), on each of the 3 + 3 components.
ROUNDING_POSITION_M = 2.0 ** -13
ROUNDING_VELOCITY_MPS = 2.0 ** -19
#: Command error the detector does not see: FormationCore.tick corrects input differences above 1e-4 m/s² per axis
#: only; float32 command rounding (≤ 2⁻²⁰ m/s² below 32 m/s²) is inside that.
INPUT_ERROR_MPS2 = math.sqrt(3) * 1e-4


@dataclass(frozen=True)
class FaultDetected:
    """Event: follower ``uav`` (1-based) crossed the threshold at time ``t_s``."""

    t_s: float
    uav: int
    residual: float
    threshold: float


@dataclass(frozen=True)
class FaultCleared:
    """Event: follower ``uav`` (1-based) has stayed below ``CLEAR_FRACTION`` γ for ``CLEAR_HOLD_S`` up to ``t_s``."""

    t_s: float
    uav: int
    residual: float


#: hysteresis of the fault state: cleared after ‖z‖ < CLEAR_FRACTION·γ for CLEAR_HOLD_S (onset is ‖z‖ > γ). The
#: hysteresis is in time, not in level: a wind within d̄ alone keeps ‖z‖ up to 0.97 γ (the bound is attained), so
#: any level below γ may never be reached after a real fault has gone.
CLEAR_FRACTION = 1.0
CLEAR_HOLD_S = 1.0


@dataclass(frozen=True)
class SampledThreshold:
    """The derived threshold and its parts (m, the residual's unit; gains in s² for d, dimensionless for noise)."""

    gamma: float              # (1 + margin) · bound: the threshold used with rule "sampled"
    bound: float              # sup_k ‖z_k‖ over ‖d(t)‖ ≤ d̄, no fault, with the rounding terms
    disturbance_gain: float   # G_d: ℓ∞-induced gain from d to z of the sampled residual (exact)
    disturbance_gain_sum: float   # the generic ℓ1 bound Σ_m ∫‖A_z^m e^{Λτ}𝔓‖₂ dτ ≥ G_d (not used; reported)
    noise_gain: float         # G_n: the same from the measurement error n_k to z_k
    paper: float              # the continuous γ of ERRATA 4 (nan when Γ − sym(Λ) is not positive definite)
    margin: float


def paper_threshold(gamma_gain: float, d_bar: float) -> float:
    """γ = d̄ ‖𝔓‖ / λ_min(Γ − sym(Λ)) with Γ = gamma_gain · I₆ (ERRATA 4): the continuous-time analysis."""
    gamma = gamma_gain * np.eye(6)
    lam = np.linalg.eigvalsh(gamma - 0.5 * (LAMBDA + LAMBDA.T)).min()
    if lam <= 0:
        raise ValueError(f"detection.gamma_gain: Γ − sym(Λ) must be positive definite (λ_min = {lam:.3g})")
    return float(d_bar * np.linalg.norm(PFRAK, 2) / lam)


class ResidualGains(NamedTuple):
    """Gains of the sampled residual z_k (:func:`residual_gains`)."""

    disturbance: float        # G_d (s²): sup_k ‖z_k‖ / d̄ over all ‖d(t)‖ ≤ d̄; exact (attained by a constant d)
    disturbance_sum: float    # Σ_m ∫₀ᵀ ‖A_z^m e^{Λτ}𝔓‖₂ dτ: the generic ℓ1 bound (≥ G_d), for comparison
    noise: float              # G_n: from the measurement error n_k to z_k (ℓ1 bound)


def _step_kernel(gamma_gain: float, dt: float):
    """(A_z, Φ, Γ_u, e^{Λτ}𝔓 at τ = 0, T/4 … T (5, 6, 3), the trapezoid weights over those 4 panels (5,)): the
    sampled residual's transition, the plant's ZOH step, and what the bounds below integrate over a step."""
    a_z = exp_lambda(dt, gamma_gain)
    phi, gam_u = zoh_double_integrator(dt)
    tau = np.linspace(0.0, dt, 5)
    weights = np.full(5, dt / 4)
    weights[[0, -1]] = dt / 8
    e_tau = np.stack([exp_lambda(t) @ PFRAK for t in tau])
    return a_z, phi, gam_u, e_tau, weights


@lru_cache(maxsize=64)
def residual_gains(gamma_gain: float, dt: float, *, rel_tol: float = 1e-10) -> ResidualGains:
    """ℓ∞-induced gains of the sampled residual z_k from d (m/s² → m) and from a measurement error n_k (m → m).

    With A_z = e^{(Λ−Γ)T} and K_m(τ) = A_z^m e^{Λτ}𝔓, z_k = Σ_m ∫₀ᵀ K_m(τ) d(t_{k−m} − τ) dτ (z_0 = 0), so

        sup_{‖d(t)‖ ≤ d̄} ‖z_k‖ = d̄ sup_{‖v‖=1} Σ_m ∫₀ᵀ ‖K_m(τ)ᵀ v‖ dτ ≤ d̄ Σ_m ∫₀ᵀ ‖K_m(τ)‖₂ dτ   (the ℓ1 bound).

    Here K_m(τ) = e^{−mΓT} [(mT + τ) I; I] = [a I; b I] with a, b ≥ 0 (checked below), and for v = [v_p; v_v]
    ‖a v_p + b v_v‖ ≤ a‖v_p‖ + b‖v_v‖, so the sup is ≤ A‖v_p‖ + B‖v_v‖ ≤ √(A² + B²) with A, B the sums of a, b;
    a constant d along v_p = v_v attains it. The exact gain is therefore G_d = ‖Σ_m ∫K_m‖₂ = ‖(I − A_z)⁻¹ Γ_u(T)‖₂,
    the steady residual of a constant d per unit ‖d‖, for every k-horizon (the terms are ≥ 0, so the peak is the
    limit). Closed form: B = T / (1 − e^{−ΓT}), A = T² (e^{−ΓT} / (1 − e^{−ΓT})² + 1 / (2 (1 − e^{−ΓT}))).

    The ℓ1 bound (``disturbance_sum``; the trapezoid rule over 4 panels bounds each integral from above, the
    integrand being convex since e^{Λτ}𝔓 is affine in τ) is computed too, and used for G_d should the structure
    check ever fail. A measured Ξ_k + n_k gives z_k = e_k + n_k with e_{k+1} = A_z e_k + (A_z − e^{ΛT}) n_k + …,
    hence G_n = 1 + Σ_m ‖A_z^m (A_z − e^{ΛT})‖₂. The sums stop once a tail bound is below ``rel_tol`` of the sum,
    and the tail bound is added: with q = ‖A_z^p‖₂ < 1 (p the smallest such power; ρ(A_z) = e^{−ΓT} < 1) each term
    is ≤ q times the one p earlier, so the tail after N terms is ≤ (the last p terms) / (1 − q).
    """
    if not (gamma_gain > 0 and dt > 0):
        raise ValueError(f"residual_gains: expected gamma_gain > 0 and dt > 0, got {gamma_gain!r}, {dt!r}")
    a_z, phi, gam_u, e_tau, weights = _step_kernel(gamma_gain, dt)
    b_n = a_z - phi
    p, power = 1, a_z.copy()
    while np.linalg.norm(power, 2) >= 1.0:
        p, power = p + 1, power @ a_z
        if p > 100_000:
            raise ValueError(f"residual_gains: A_z not contractive in 1e5 steps (Γ = {gamma_gain}, T = {dt})")
    q = float(np.linalg.norm(power, 2))
    chunk = max(256, p)
    g_sum = g_n = 0.0
    scalar_blocks = True
    start = np.eye(6)                              # A_z^m at the start of the chunk
    while True:
        powers = np.empty((chunk, 6, 6))
        powers[0] = start
        for j in range(1, chunk):
            powers[j] = powers[j - 1] @ a_z
        start = powers[-1] @ a_z
        k_m = np.einsum("mij,qjk->mqik", powers, e_tau)                               # (chunk, 5, 6, 3)
        a, b = k_m[..., 0, 0], k_m[..., 3, 0]
        eye = np.eye(3)
        scalar_blocks &= bool(np.allclose(k_m[..., :3, :], a[..., None, None] * eye, rtol=0, atol=1e-12)
                              and np.allclose(k_m[..., 3:, :], b[..., None, None] * eye, rtol=0, atol=1e-12)
                              and a.min() >= 0 and b.min() >= 0)
        t_d = np.linalg.norm(k_m, 2, axis=(2, 3)) @ weights
        t_n = np.linalg.norm(powers @ b_n, 2, axis=(1, 2))
        g_sum, g_n = g_sum + t_d.sum(), g_n + t_n.sum()
        tail_d, tail_n = t_d[-p:].sum() / (1 - q), t_n[-p:].sum() / (1 - q)
        if tail_d <= rel_tol * g_sum and tail_n <= rel_tol * g_n:
            break
        chunk *= 2
    g_sum += tail_d
    exact = float(np.linalg.norm(np.linalg.solve(np.eye(6) - a_z, gam_u), 2))
    return ResidualGains(exact if scalar_blocks else float(g_sum), float(g_sum), float(1.0 + g_n + tail_n))


def measurement_error_m() -> float:
    """Bound on ‖n_k‖ (m; the 6-vector [p; v]) from the float32 telemetry rounding (ROUNDING_* above)."""
    return math.sqrt(3 * ROUNDING_POSITION_M ** 2 + 3 * ROUNDING_VELOCITY_MPS ** 2)


def sampled_threshold(gamma_gain: float, d_bar: float, dt: float, *,
                      margin: float = THRESHOLD_MARGIN) -> SampledThreshold:
    """γ = (1 + margin) (G_d (d̄ + ε_u) + G_n ε_n) for the residual the detector computes at sample period ``dt``.

    G_d, G_n from :func:`residual_gains`; ε_u = INPUT_ERROR_MPS2 (uncorrected command error, acts like d),
    ε_n = :func:`measurement_error_m` (float32 telemetry). z_0 = 0 (X̂(0) = Ξ(0)), so no initial transient.
    """
    gains = residual_gains(float(gamma_gain), float(dt))
    bound = gains.disturbance * (d_bar + INPUT_ERROR_MPS2) + gains.noise * measurement_error_m()
    try:
        paper = paper_threshold(gamma_gain, d_bar)
    except ValueError:
        paper = math.nan
    return SampledThreshold(float((1.0 + margin) * bound), float(bound), *map(float, gains), paper, margin)


def step_detection_time(gamma_gain: float, d_bar: float, dt: float, magnitude_mps2: float, *,
                        rule: str = "sampled", horizon_s: float = 600.0) -> float:
    """The time within which a constant fault of ``magnitude_mps2`` is detected for every wind ‖d(t)‖ ≤ d̄ (s from
    its onset; inf when it is not guaranteed to be seen at all).

    The residual is linear in f + d (module docstring): a constant f from the sample t_j on adds
    S_k f = Σ_{m<k} ∫₀ᵀ A_z^m e^{Λτ}𝔓 dτ f = [a_k I; b_k I] f after k samples, whatever the wind adds is at most
    ``bound`` = sup ‖z‖ without a fault (:func:`sampled_threshold`, wind, command error and rounding, whatever
    the state at the onset), so ‖z_k‖ ≥ √(a_k² + b_k²) ‖f‖ − bound, and the fault is seen at the first k with
    √(a_k² + b_k²) ‖f‖ > γ + bound. An onset between two samples acts for less than the first step: one sample
    period is added. As k → ∞ √(a_k² + b_k²) → G_d, hence the guaranteed level ‖f‖ > (γ + bound) / G_d ≈ 2.03 d̄
    (ERRATA 6). At the paper's Γ = 5, T = 0.02 s: 0.38 s for ‖f‖ = 2.5 d̄, 0.14 s for 5 d̄; it scales about as
    1/Γ (Γ ≥ 3.8 keeps 2.5 d̄ within 0.5 s at T = 0.02 s; Γ = 0.6 needs 4.6 s)."""
    if not magnitude_mps2 > step_detection_level(gamma_gain, d_bar, dt, rule=rule):
        return math.inf
    th = sampled_threshold(gamma_gain, d_bar, dt)
    need = (threshold(gamma_gain, d_bar, dt, rule) + th.bound) / magnitude_mps2
    a_z, _, _, e_tau, weights = _step_kernel(float(gamma_gain), float(dt))
    per_step = np.einsum("q,qij->ij", weights, e_tau)        # ∫₀ᵀ e^{Λτ}𝔓 dτ (exact: the integrand is affine)
    total, power = np.zeros((6, 3)), np.eye(6)
    for k in range(1, int(horizon_s / dt) + 1):
        total += power @ per_step
        power = power @ a_z
        if np.linalg.norm(total[:, 0]) > need:                   # [a_k; 0; 0; b_k; 0; 0]: the gain √(a_k² + b_k²)
            return (k + 1) * dt
    return math.inf


def step_detection_level(gamma_gain: float, d_bar: float, dt: float, *, rule: str = "sampled") -> float:
    """The size ‖f‖ (m/s²) above which a constant fault is detected for every wind ‖d(t)‖ ≤ d̄: (γ + bound) / G_d
    (:func:`step_detection_time`; ≈ 2.03 d̄, ERRATA 6). A smaller step may be seen, or not, depending on the wind."""
    th = sampled_threshold(gamma_gain, d_bar, dt)
    return float((threshold(gamma_gain, d_bar, dt, rule) + th.bound) / th.disturbance_gain)


def threshold(gamma_gain: float, d_bar: float, dt: float, rule: str = "sampled") -> float:
    """The threshold γ (m) in use: ``"sampled"`` → :func:`sampled_threshold`, ``"paper"`` → ERRATA 4."""
    if rule == "sampled":
        return sampled_threshold(gamma_gain, d_bar, dt).gamma
    if rule == "paper":
        return paper_threshold(gamma_gain, d_bar)
    raise ValueError(f"control.threshold: expected one of {THRESHOLD_RULES}, got {rule!r}")


def check_threshold(scn) -> None:
    """Scenario validation: a known rule, and a γ above the bound of the fault-free sampled residual."""
    rule = scn.control.threshold
    if rule not in THRESHOLD_RULES:
        raise ScenarioError(f"control.threshold: expected one of {THRESHOLD_RULES}, got {rule!r}")
    th = sampled_threshold(scn.gamma_gain, scn.disturbance.d_bar_mps2, scn.dt_s)
    gamma = th.gamma if rule == "sampled" else th.paper
    if not gamma > th.bound:
        raise ScenarioError(
            f"control.threshold = {rule!r}: γ = {gamma:.4g} m does not exceed the sampled residual's bound "
            f"{th.bound:.4g} m at detection.gamma_gain = {scn.gamma_gain:g}, scenario.dt_s = {scn.dt_s:g}, "
            f"disturbance.d_bar_mps2 = {scn.disturbance.d_bar_mps2:g} (a wind within d̄ raises false alarms); "
            f"use control.threshold = 'sampled'")


MAX_GAP_SAMPLES = 100      # a follower silent longer than this restarts its residual when it comes back


def gap_margins(gamma_gain: float, d_bar: float, dt: float, gaps: int = MAX_GAP_SAMPLES) -> np.ndarray:
    """m_g (g = 0 … ``gaps``, m): how far a residual can exceed γ at the first sample after g missing ones.

    While a sample is missing the detector carries z open loop (z_k = A_z z_{k−1}) and its estimate without the
    correction the sample would have made, so at the next sample z = (nominal residual) + Σ_{j=1..g}
    (Φ^j − A_z^j) w_{k−j}, where w is a step's disturbance response ∫₀ᵀ e^{Λτ}𝔓 d(t − τ) dτ. The nominal part is
    bounded by γ; the rest by (1 + margin)(d̄ + ε_u) Σ_j ∫₀ᵀ ‖(Φ^j − A_z^j) e^{Λτ}𝔓‖₂ dτ (the trapezoid over 4
    panels bounds the convex integrand's integral from above, as in :func:`residual_gains`). It then decays as
    the residual does (by ‖A_z‖₂ a step: :attr:`FaultDetector.margin`). With every sample present m = 0.
    """
    a_z, phi, _, e_tau, weights = _step_kernel(gamma_gain, dt)
    out = np.zeros(gaps + 1)
    phi_j, a_j = np.eye(6), np.eye(6)
    for g in range(1, gaps + 1):
        phi_j, a_j = phi_j @ phi, a_j @ a_z
        out[g] = out[g - 1] + np.linalg.norm((phi_j - a_j) @ e_tau, 2, axis=(1, 2)) @ weights
    return (1.0 + THRESHOLD_MARGIN) * (d_bar + INPUT_ERROR_MPS2) * out


class FaultDetector:
    """Residual generator and fault state of N followers; pure (sample times come in as arguments).

    Fault state per follower (a table)::

        healthy --‖z‖ > γ--> detected                          (FaultDetected; ``latched`` from then on)
        detected --‖z‖ < CLEAR_FRACTION γ for CLEAR_HOLD_S--> healthy   (FaultCleared)

    ``detect_time`` is the first detection; ``latched`` (what the law's compensation follows) stays set after a
    clearing, since the estimate f̂ then decays to zero by itself.
    """

    def __init__(self, n: int, *, gamma_gain: float, d_bar: float, dt: float, rule: str = "sampled"):
        self.n = n
        self.dt = dt
        self.gamma = threshold(gamma_gain, d_bar, dt, rule)
        self.phi, self.gam_u = zoh_double_integrator(dt)
        self.a_z = exp_lambda(dt, gamma_gain)
        self.x_hat: np.ndarray | None = None
        self.z = np.zeros((n, 6))
        self._residual = np.zeros(n)
        self.detected = np.zeros(n, dtype=bool)
        self.latched = np.zeros(n, dtype=bool)
        self.detect_time = np.full(n, np.nan)
        self.cleared: list[FaultCleared] = []          # the clearings of the last sample
        self._quiet_since = np.full(n, np.nan)        # since when a detected follower has been below the level
        #: per follower, how much of ‖z‖ an applied command that was not known, only chosen among the candidates
        #: consistent with the samples, can explain (mavform.supervisor.lagged); an alarm needs ‖z‖ > γ + margin.
        #: It decays with the residual dynamics (by ‖e^{(Λ−Γ)T}‖₂ a step); 0 whenever every input is known.
        self.margin = np.zeros(n)
        self._az_norm = float(np.linalg.norm(self.a_z, 2))
        self._gap_margin = gap_margins(gamma_gain, d_bar, dt)
        self._gap = np.zeros(n, dtype=np.int64)       # samples missing in a row, per follower

    @classmethod
    def for_scenario(cls, scn) -> "FaultDetector":
        """The detector of scenario ``scn``: its followers, Γ, d̄, T and ``control.threshold``."""
        return cls(scn.n_followers, gamma_gain=scn.gamma_gain, d_bar=scn.disturbance.d_bar_mps2, dt=scn.dt_s,
                   rule=scn.control.threshold)

    @property
    def residual(self) -> np.ndarray:
        """‖z_i‖ at the last sample, shape (N,)."""
        return self._residual

    def measure(self, t: float, xi: np.ndarray, fresh: np.ndarray | None = None) -> list[FaultDetected]:
        """Take the sample Ξ_k (N, 6) at time t; returns the new detections.

        Followers not ``fresh`` (their sample is missing) are propagated open loop: z_k = e^{(Λ−Γ)T} z_{k−1}.
        """
        if self.x_hat is None:
            self.x_hat = np.array(xi, dtype=float)
        z = xi - self.x_hat
        if fresh is not None and not (fresh := np.asarray(fresh, dtype=bool)).all():
            z = np.where(fresh[:, None], z, self.z @ self.a_z.T)
        else:
            fresh = True
        if fresh is not True or self._gap.any():
            self._count_gaps(xi, z, fresh)
        self.z = z
        res = np.sqrt(np.einsum("ij,ij->i", z, z))
        self._residual = res
        self.cleared = []
        if self.detected.any():
            self._clearings(t, res, fresh)
        new = (res > self.gamma + self.margin) & ~self.detected & fresh
        if not new.any():
            return []
        events = [FaultDetected(t, int(i) + 1, float(res[i]), self.gamma) for i in np.flatnonzero(new)]
        self.detected |= new
        self.latched |= new
        self.detect_time = np.where(new & np.isnan(self.detect_time), t, self.detect_time)
        return events

    def _count_gaps(self, xi: np.ndarray, z: np.ndarray, fresh) -> None:
        """Samples missing in a row per follower; at the first one back, its bound grows by the gap's margin
        (:func:`gap_margins`), and after more than :data:`MAX_GAP_SAMPLES` its residual restarts (``z`` in place)."""
        back = (self._gap > 0) & fresh
        if back.any():
            self.margin[back] += self._gap_margin[np.minimum(self._gap[back], MAX_GAP_SAMPLES)]
            long = back & (self._gap > MAX_GAP_SAMPLES)
            self.x_hat[long] = xi[long]
            z[long] = 0.0
            self.margin[long] = 0.0
        self._gap = np.where(fresh, 0, self._gap + 1)

    def _clearings(self, t: float, res: np.ndarray, fresh) -> None:
        quiet = self.detected & (res < CLEAR_FRACTION * self.gamma) & fresh
        self._quiet_since = np.where(quiet, np.where(np.isnan(self._quiet_since), t, self._quiet_since), np.nan)
        done = quiet & (t - self._quiet_since >= CLEAR_HOLD_S - 1e-9)
        if done.any():
            self.cleared = [FaultCleared(t, int(i) + 1, float(res[i])) for i in np.flatnonzero(done)]
            self.detected &= ~done
            self._quiet_since = np.where(done, np.nan, self._quiet_since)

    def predict(self, xi: np.ndarray, u: np.ndarray) -> None:
        """Propagate X̂ to the next sample with the command u (N, 3) held over the step."""
        xi_est = self.x_hat + self.z           # = Ξ_k for fresh followers, the open-loop estimate otherwise
        self.x_hat = xi_est @ self.phi.T + u @ self.gam_u.T - self.z @ self.a_z.T
        if self.margin.any():
            self.margin *= self._az_norm

    def correct_input(self, du: np.ndarray) -> None:
        """The command applied over the last step differed from the one predicted with by ``du`` (N, 3)."""
        if self.x_hat is not None:
            self.x_hat = self.x_hat + du @ self.gam_u.T

    def clear(self, uav: int) -> None:
        """Re-arm follower ``uav`` (1-based) after an operator reset."""
        self.detected[uav - 1] = False
        self.latched[uav - 1] = False
        self.detect_time[uav - 1] = np.nan
        self._quiet_since[uav - 1] = np.nan
