"""Event-triggered fault observer (21) with the trigger rule (23), vectorised over followers.

Observer (21) with the errata applied (ERRATA 9-10)::

    dΞ̂/dt = ΛΞ̂ + 𝔓u + 𝔓f̂ + L̄ (Ξ* − Ξ̂)
    dξ̂/dt = −G (ΛΞ̂ + 𝔓u) − G𝔓 f̂,        f̂ = ξ̂ + GΞ̂,        L̄ = L + ΔL(t),  ΔL = a sin(ωt) I₆

Ξ* is the sample the observer last received (an *event*). Between events it is held:

* ``hold="zoh"`` — the paper: Ξ* constant. On a vehicle moving at 20 m/s the held sample runs away from the true
  state by vT per sample, so the rule (23) fires at every allowed instant;
* ``hold="model"`` (default) — the held sample is propagated with the known model, dΞ*/dt = ΛΞ* + 𝔓(u + f̂), so it
  drifts from the truth only through what the model does not know (f + d − f̂). docs/control.md.

Trigger rules, evaluated at the samples (time regularised by ℓ0, so events are never closer than ℓ0):

* ``static`` — (23): fire when Ξ̃*ᵀΠΞ̃* > η Ξ̃ᵀΠΞ̃, with Ξ̃* = Ξ* − Ξ (ERRATA 10);
* ``dynamic`` — ERRATA 11, the dynamic ETM of the literature: an internal variable η_d with
  dη_d/dt = −λ η_d + (η Ξ̃ᵀΠΞ̃ − Ξ̃*ᵀΠΞ̃*), fire when η_d + θ (η Ξ̃ᵀΠΞ̃ − Ξ̃*ᵀΠΞ̃*) < 0; η_d ≥ 0 banks the slack
  of quiet periods, so it fires less often than the static rule for the same bound on average;
* ``periodic`` — every sample (the reference for the comparison).

Integration: RK4 over each sample period with u held, vectorised over followers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.core.gains import LAMBDA, PFRAK


@dataclass(frozen=True)
class TriggerFired:
    t_s: float
    uav: int


class EventTriggeredObserver:
    """N fault observers (21) with a shared trigger configuration; pure."""

    def __init__(self, n: int, *, L: np.ndarray, G: np.ndarray, dt: float, eta: float, pi_gain: float,
                 min_interval_s: float, rule: str = "dynamic", hold: str = "model",
                 perturbation_amplitude: float = 0.0, perturbation_omega: float = 1.0,
                 dyn_lambda: float = 2.0, dyn_theta: float = 1.0):
        if rule not in ("static", "dynamic", "periodic"):
            raise ValueError(f"trigger rule: expected static, dynamic or periodic, got {rule!r}")
        if hold not in ("zoh", "model"):
            raise ValueError(f"trigger hold: expected zoh or model, got {hold!r}")
        self.n, self.L, self.G, self.dt = n, np.asarray(L, float), np.asarray(G, float), dt
        self.eta, self.pi, self.l0 = eta, pi_gain, min_interval_s
        self.rule, self.hold = rule, hold
        self.pert_amp, self.pert_omega = perturbation_amplitude, perturbation_omega
        self.dyn_lambda, self.dyn_theta = dyn_lambda, dyn_theta
        self.xi_hat: np.ndarray | None = None      # Ξ̂ (N, 6)
        self.zeta_hat = np.zeros((n, 3))            # ξ̂ (N, 3)
        self.xi_star = np.zeros((n, 6))             # Ξ* (N, 6)
        self.last_event = np.full(n, -np.inf)
        self.eta_d = np.zeros(n)
        self.events = 0
        self.samples = 0
        self.event_count = np.zeros(n, dtype=int)
        self.sample_count = np.zeros(n, dtype=int)
        self.min_gap = np.full(n, np.inf)

    @property
    def f_hat(self) -> np.ndarray:
        """f̂ = ξ̂ + GΞ̂ (ERRATA 9), shape (N, 3)."""
        if self.xi_hat is None:
            return np.zeros((self.n, 3))
        return self.zeta_hat + self.xi_hat @ self.G.T

    def reset(self, xi: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Initialise (or re-admit) followers at the sample Ξ: Ξ̂ = Ξ* = Ξ, f̂ = 0."""
        xi = np.asarray(xi, dtype=float)
        if self.xi_hat is None:
            self.xi_hat = xi.copy()
            self.xi_star = xi.copy()
            self.zeta_hat = -xi @ self.G.T
            return
        rows = np.ones(self.n, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self.xi_hat[rows] = xi[rows]
        self.xi_star[rows] = xi[rows]
        self.zeta_hat[rows] = -(xi[rows] @ self.G.T)
        self.eta_d[rows] = 0.0

    def sample(self, t: float, xi: np.ndarray, fresh: np.ndarray | None = None) -> list[TriggerFired]:
        """Evaluate the trigger at the sample Ξ (N, 6) taken at time t; returns the events (Ξ* ← Ξ)."""
        if self.xi_hat is None:
            self.reset(xi)
        fresh = np.ones(self.n, dtype=bool) if fresh is None else np.asarray(fresh, dtype=bool)
        e_star = self.xi_star - xi
        e_obs = xi - self.xi_hat
        q_star = self.pi * np.einsum("ij,ij->i", e_star, e_star)
        q_obs = self.eta * self.pi * np.einsum("ij,ij->i", e_obs, e_obs)
        allowed = fresh & (t - self.last_event >= self.l0 - 1e-9)
        if self.rule == "periodic":
            fire = fresh.copy()
        elif self.rule == "static":
            fire = allowed & (q_star > q_obs)
        else:
            fire = allowed & (self.eta_d + self.dyn_theta * (q_obs - q_star) < 0)
            self.eta_d = np.maximum(self.eta_d + self.dt * (-self.dyn_lambda * self.eta_d + q_obs - q_star), 0.0)
        gap = t - self.last_event
        self.min_gap = np.where(fire & np.isfinite(gap), np.minimum(self.min_gap, gap), self.min_gap)
        self.xi_star = np.where(fire[:, None], xi, self.xi_star)
        self.last_event = np.where(fire, t, self.last_event)
        self.eta_d = np.where(fire, 0.0, self.eta_d)
        self.event_count += fire
        self.sample_count += fresh
        return [TriggerFired(t, int(i) + 1) for i in np.flatnonzero(fire)]

    def _rhs(self, t, xh, zh, xs, u):
        L = self.L + (self.pert_amp * np.sin(self.pert_omega * t)) * np.eye(6)
        f_hat = zh + xh @ self.G.T
        drift = xh @ LAMBDA.T + (u + f_hat) @ PFRAK.T
        dxh = drift + (xs - xh) @ L.T
        dzh = -(xh @ LAMBDA.T + u @ PFRAK.T) @ self.G.T - f_hat @ (self.G @ PFRAK).T
        dxs = xs @ LAMBDA.T + (u + f_hat) @ PFRAK.T if self.hold == "model" else np.zeros_like(xs)
        return dxh, dzh, dxs

    def propagate(self, t: float, u: np.ndarray) -> None:
        """Integrate (21) from t to t + dt with the command u (N, 3) held (RK4)."""
        h = self.dt
        x0, z0, s0 = self.xi_hat, self.zeta_hat, self.xi_star
        k1 = self._rhs(t, x0, z0, s0, u)
        k2 = self._rhs(t + h / 2, x0 + h / 2 * k1[0], z0 + h / 2 * k1[1], s0 + h / 2 * k1[2], u)
        k3 = self._rhs(t + h / 2, x0 + h / 2 * k2[0], z0 + h / 2 * k2[1], s0 + h / 2 * k2[2], u)
        k4 = self._rhs(t + h, x0 + h * k3[0], z0 + h * k3[1], s0 + h * k3[2], u)
        self.xi_hat = x0 + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.zeta_hat = z0 + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.xi_star = s0 + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])

    @property
    def trigger_fraction(self) -> np.ndarray:
        """Events / samples per follower."""
        return self.event_count / np.maximum(self.sample_count, 1)
