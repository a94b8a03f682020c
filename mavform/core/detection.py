"""Fault detection observer (15), residual ‖z‖ (16), threshold γ (18), vectorised over followers.

Discretisation (ERRATA 7). A naive Euler/ZOH step of (15) holds Ξ over the sample and carries a position bias of
about vT/2 (≈ 0.2 m at 20 m/s), above γ, so every vehicle would alarm at t = 0. Here the observer is discretised
exactly for the nominal inter-sample motion: between samples Ξ follows the double integrator with the held command,
Ξ(t_k + τ) = e^{Λτ}Ξ_k + Γ_u(τ) u_k, so z = Ξ − X̂ obeys ż = (Λ − Γ)z exactly and

    X̂_{k+1} = e^{ΛT} Ξ_k + Γ_u(T) u_k − e^{(Λ−Γ)T} z_k,    z_k = Ξ_k − X̂_k.

Faults and disturbances then show up only through the one-step prediction error, as in (16). With no fault and no
disturbance the residual is zero to rounding. X̂(0) = Ξ(0) (ERRATA 5).

Threshold (ERRATA 4): γ = d̄ ‖𝔓‖ / λ_min(Γ − sym(Λ)) (= d̄ / 4.5 for Γ = 5I). A constant fault is guaranteed to be
seen only when ‖f‖ exceeds about 2 d̄ (ERRATA 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl

from mavform.core.model import LAMBDA, PFRAK, zoh


@dataclass(frozen=True)
class FaultDetected:
    """Event: follower ``uav`` (1-based) crossed the threshold at time ``t_s``."""

    t_s: float
    uav: int
    residual: float
    threshold: float


def threshold(gamma_gain: float, d_bar: float) -> float:
    """γ = d̄ ‖𝔓‖ / λ_min(Γ − sym(Λ)) with Γ = gamma_gain · I₆ (ERRATA 4)."""
    gamma = gamma_gain * np.eye(6)
    lam = np.linalg.eigvalsh(gamma - 0.5 * (LAMBDA + LAMBDA.T)).min()
    if lam <= 0:
        raise ValueError(f"detection.gamma_gain: Γ − sym(Λ) must be positive definite (λ_min = {lam:.3g})")
    return float(d_bar * np.linalg.norm(PFRAK, 2) / lam)


def discretise_double_integrator(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{ΛT}, ∫₀ᵀ e^{Λs} ds 𝔓): the exact ZOH discretisation of Ξ̇ = ΛΞ + 𝔓u (:func:`~mavform.core.model.zoh`)."""
    return zoh(LAMBDA, PFRAK, dt)


class FaultDetector:
    """Residual generator and latch for N followers; pure (sample times come in as arguments)."""

    def __init__(self, n: int, *, gamma_gain: float, d_bar: float, dt: float):
        self.n = n
        self.dt = dt
        self.gamma = threshold(gamma_gain, d_bar)
        self.phi, self.gam_u = discretise_double_integrator(dt)
        self.a_z = sl.expm((LAMBDA - gamma_gain * np.eye(6)) * dt)
        self.x_hat: np.ndarray | None = None
        self.z = np.zeros((n, 6))
        self._residual = np.zeros(n)
        self.detected = np.zeros(n, dtype=bool)
        self.detect_time = np.full(n, np.nan)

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
        if fresh is not None and not np.all(fresh):
            fresh = np.asarray(fresh, dtype=bool)
            z = np.where(fresh[:, None], z, self.z @ self.a_z.T)
        else:
            fresh = True
        self.z = z
        res = np.sqrt(np.einsum("ij,ij->i", z, z))
        self._residual = res
        new = (res > self.gamma) & ~self.detected & fresh
        if not new.any():
            return []
        events = [FaultDetected(t, int(i) + 1, float(res[i]), self.gamma) for i in np.flatnonzero(new)]
        self.detected |= new
        self.detect_time = np.where(new, t, self.detect_time)
        return events

    def predict(self, xi: np.ndarray, u: np.ndarray) -> None:
        """Propagate X̂ to the next sample with the command u (N, 3) held over the step."""
        xi_est = self.x_hat + self.z           # = Ξ_k for fresh followers, the open-loop estimate otherwise
        self.x_hat = xi_est @ self.phi.T + u @ self.gam_u.T - self.z @ self.a_z.T

    def correct_input(self, du: np.ndarray) -> None:
        """The command applied over the last step differed from the one predicted with by ``du`` (N, 3)."""
        if self.x_hat is not None:
            self.x_hat = self.x_hat + du @ self.gam_u.T

    def clear(self, uav: int) -> None:
        """Re-arm follower ``uav`` (1-based) after an operator reset."""
        self.detected[uav - 1] = False
        self.detect_time[uav - 1] = np.nan
