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

Integration: RK4 over each sample period with u held, vectorised over followers (see the class).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from mavform.core.gains import LAMBDA, PFRAK


@dataclass(frozen=True)
class TriggerFired:
    t_s: float
    uav: int


class EventTriggeredObserver:
    """N fault observers (21) with a shared trigger configuration; pure.

    The per-follower state is packed as x = [Ξ̂ (6), ξ̂ (3), Ξ* (6)] (N, 15): between samples (21) and the hold
    are the linear system ẋ = A(t) x + B u, A(t) = A₀ + p(t) A₁ with p(t) = a sin(ωt) the gain perturbation.
    One step is RK4 with A frozen at mid-step, i.e. the 4th-order Taylor polynomial of the exact transition,
    computed once per tick for all followers (three 15 × 15 products).
    """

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
        self.A0, self.A1, self.B = self._system()
        self._eye = np.eye(15)
        self.substeps = self._substeps_needed()
        self.x: np.ndarray | None = None
        self.last_event = np.full(n, -np.inf)
        self.eta_d = np.zeros(n)
        self.event_count = np.zeros(n, dtype=int)
        self.sample_count = np.zeros(n, dtype=int)
        self.min_gap = np.full(n, np.inf)

    def _system(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A₀, A₁ (15 × 15) and B (15 × 3) of the packed observer (21) + hold."""
        G, L, P, Lam = self.G, self.L, PFRAK, LAMBDA
        A0 = np.zeros((15, 15))
        # Ξ̂' = ΛΞ̂ + 𝔓u + 𝔓(ξ̂ + GΞ̂) + L̄(Ξ* − Ξ̂)
        A0[:6, :6] = Lam + P @ G - L
        A0[:6, 6:9] = P
        A0[:6, 9:] = L
        # ξ̂' = −G(ΛΞ̂ + 𝔓u) − G𝔓(ξ̂ + GΞ̂)
        A0[6:9, :6] = -G @ Lam - G @ P @ G
        A0[6:9, 6:9] = -G @ P
        B = np.zeros((15, 3))
        B[:6] = P
        B[6:9] = -G @ P
        if self.hold == "model":
            # Ξ*' = ΛΞ* + 𝔓(u + ξ̂ + GΞ̂)
            A0[9:, 9:] = Lam
            A0[9:, 6:9] = P
            A0[9:, :6] = P @ G
            B[9:] = P
        A1 = np.zeros((15, 15))
        A1[:6, :6] = -np.eye(6)
        A1[:6, 9:] = np.eye(6)
        return A0, A1, B

    @property
    def xi_hat(self) -> np.ndarray | None:
        return None if self.x is None else self.x[:, :6]

    @property
    def xi_star(self) -> np.ndarray | None:
        return None if self.x is None else self.x[:, 9:]

    @property
    def f_hat(self) -> np.ndarray:
        """f̂ = ξ̂ + GΞ̂ (ERRATA 9), shape (N, 3)."""
        if self.x is None:
            return np.zeros((self.n, 3))
        return self.x[:, 6:9] + self.x[:, :6] @ self.G.T

    def reset(self, xi: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Initialise (or re-admit) followers at the sample Ξ: Ξ̂ = Ξ* = Ξ, f̂ = 0."""
        xi = np.asarray(xi, dtype=float)
        fresh = np.hstack([xi, -xi @ self.G.T, xi])
        if self.x is None:
            self.x = fresh
            return
        rows = np.ones(self.n, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self.x[rows] = fresh[rows]
        self.eta_d[rows] = 0.0

    def sample(self, t: float, xi: np.ndarray, fresh: np.ndarray | None = None) -> list[TriggerFired]:
        """Evaluate the trigger at the sample Ξ (N, 6) taken at time t; returns the events (Ξ* ← Ξ)."""
        if self.x is None:
            self.reset(xi)
        fresh = np.ones(self.n, dtype=bool) if fresh is None else np.asarray(fresh, dtype=bool)
        e_star = self.x[:, 9:] - xi
        e_obs = xi - self.x[:, :6]
        q_star = self.pi * np.einsum("ij,ij->i", e_star, e_star)
        q_obs = self.eta * self.pi * np.einsum("ij,ij->i", e_obs, e_obs)
        if self.rule == "periodic":
            fire = fresh
        else:
            allowed = fresh & (t - self.last_event >= self.l0 - 1e-9)
            if self.rule == "static":
                fire = allowed & (q_star > q_obs)
            else:
                slack = q_obs - q_star
                fire = allowed & (self.eta_d + self.dyn_theta * slack < 0)
                self.eta_d = np.maximum(self.eta_d + self.dt * (slack - self.dyn_lambda * self.eta_d), 0.0)
        self.sample_count += fresh
        if not fire.any():
            return []
        gap = t - self.last_event
        self.min_gap = np.where(fire & np.isfinite(gap), np.minimum(self.min_gap, gap), self.min_gap)
        self.x[fire, 9:] = xi[fire]
        self.last_event = np.where(fire, t, self.last_event)
        self.event_count += fire
        return [TriggerFired(t, int(i) + 1) for i in np.flatnonzero(fire)]

    def _taylor(self, M: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Γ) of one RK4 step of length h with A frozen: M = h A, Φ = I + M ψ, Γ = h ψ B."""
        eye = self._eye
        psi = eye + M / 2 @ (eye + M / 3 @ (eye + M / 4))
        return eye + M @ psi, h * psi @ self.B

    def _substeps_needed(self) -> int:
        """RK4 sub-steps per sample so that one sub-step is stable for every gain perturbation p ∈ [−a, a].

        One Taylor-4 step is Φ = R(hA), R(z) = 1 + z + z²/2 + z³/6 + z⁴/24, whose eigenvalues are R(hλ) for the
        eigenvalues λ of A (spectral mapping). The observer's fastest modes (|λ| ≈ 39 s⁻¹ with the designed L)
        leave RK4's stability region (|hλ| up to ≈ 2.8 on the negative axis) for sample periods above ≈ 0.07 s:
        one step then grows (spectral radius 1.05 at 0.07 s, 1.88 at 0.08 s, while the exact transition's is 1)
        and f̂ diverges. m sub-steps of T/m keep every |R(Tλ/m)| ≤ 1; at the paper's T = 0.02 s m = 1 (the step
        is the same, bit for bit). The double integrators (Λ in the hold and the estimate) give λ = 0, R = 1
        exactly; computed, those defective eigenvalues scatter by up to ≈ 1e-4 s⁻¹, so only modes faster than
        0.01 s⁻¹ are tested."""
        amps = np.linspace(-self.pert_amp, self.pert_amp, 9) if self.pert_amp else np.zeros(1)
        lam = np.concatenate([np.linalg.eigvals(self.A0 + p * self.A1) for p in amps])
        lam = lam[np.abs(lam) > 1e-2]
        for m in range(1, 65):
            z = (self.dt / m) * lam
            if not z.size or np.abs(1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4)))).max() <= 1.0 + 1e-12:
                return m
        raise ValueError(f"observer: no RK4 sub-step of T = {self.dt} s is stable for these gains (L, G)")

    def transition(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Γ) of one step from t: x⁺ = Φx + Γu, RK4 (Taylor-4) with A at mid-step; in :attr:`substeps`
        sub-steps when one step of T would be unstable (:meth:`_substeps_needed`)."""
        h = self.dt
        p = self.pert_amp * np.sin(self.pert_omega * (t + h / 2))
        m = self.substeps
        if m == 1:
            return self._taylor(h * (self.A0 + p * self.A1), h)
        step, gam_step = self._taylor((h / m) * (self.A0 + p * self.A1), h / m)
        phi, gam = step, gam_step
        for _ in range(m - 1):            # x_m = P^m x_0 + (P^(m−1) + … + I) Γ_sub u
            phi, gam = step @ phi, step @ gam + gam_step
        return phi, gam

    def propagate(self, t: float, u: np.ndarray) -> None:
        """Integrate (21) from t to t + dt with the command u (N, 3) held."""
        phi, gam = self.transition(t)
        self.x = self.x @ phi.T + u @ gam.T
        self.last_gam = gam

    def clone(self) -> "EventTriggeredObserver":
        """An independent copy of the state (the lagged supervisor runs one forward to the present)."""
        other = copy.copy(self)
        for name in ("x", "last_event", "eta_d", "event_count", "sample_count", "min_gap"):
            value = getattr(self, name)
            setattr(other, name, None if value is None else value.copy())
        return other

    def correct_input(self, du: np.ndarray) -> None:
        """The command actually applied over the last step differed from the one propagated by ``du`` (N, 3)."""
        self.x = self.x + du @ self.last_gam.T

    @property
    def trigger_fraction(self) -> np.ndarray:
        """Events / samples per follower."""
        return self.event_count / np.maximum(self.sample_count, 1)


#: below this spectral radius of the error over one minimum interval (:func:`event_interval_radius`) the
#: observer keeps a margin; Section 5's ℓ0 = 0.025 s: 0.76. Measured on Section 5 (docs/control.md): ℓ0 = 0.2 / 0.3 s
#: (radius 0.88 / 0.89) 0 funnel violations, 0.25 s (0.93) 82, 0.35 s (1.25) 271 and f̂ at 845 % of f + d
EVENT_INTERVAL_MARGIN = 0.9


def event_interval_radius(L: np.ndarray, G: np.ndarray, interval_s: float, amplitude: float = 0.0) -> float:
    """Spectral radius of the observer's error over one event period ``interval_s``, the worst of the gain
    perturbation frozen at −a, 0, +a (``hold="model"``).

    With the fault constant and no wind, the errors e = [Ξ̂ − Ξ, f̂ − f, Ξ* − Ξ] of (21) with the model hold obey
    ė_Ξ = (Λ − L̄) e_Ξ + 𝔓 e_f + L̄ e*, ė_f = G L̄ (e* − e_Ξ), ė* = Λ e* + 𝔓 e_f, and an event resets e* = 0. When
    the rule wants an event at every allowed instant (the error large) the events are ℓ0 apart, and the error
    over one period is R e^{A ℓ0} (R zeroes e*): a radius ≥ 1 grows it at every event, whatever the rule (the
    fault estimates of a ℓ0 = 0.5 s run reached 1e31 m/s²). The paper gives no bound on ℓ0 (it only keeps
    Zeno behaviour out)."""
    radius = 0.0
    reset = np.eye(15)
    reset[9:, 9:] = 0.0
    for p in {-amplitude, 0.0, amplitude}:
        Lp = L + p * np.eye(6)
        A = np.zeros((15, 15))
        A[:6, :6] = LAMBDA - Lp
        A[:6, 6:9] = PFRAK
        A[:6, 9:] = Lp
        A[6:9, :6] = -G @ Lp
        A[6:9, 9:] = G @ Lp
        A[9:, 6:9] = PFRAK
        A[9:, 9:] = LAMBDA
        radius = max(radius, float(np.abs(np.linalg.eigvals(reset @ _expm(A * interval_s))).max()))
    return radius


def _expm(M: np.ndarray) -> np.ndarray:
    """e^M by scaling and squaring a degree-16 Taylor polynomial (numpy only: ``supervise``'s start path loads
    no scipy, issue 12); to ≈ 1e-14 relative for the small matrices here (scipy's ``expm`` in a test)."""
    s = max(0, int(np.ceil(np.log2(max(np.abs(M).sum(axis=1).max(), 1e-300) / 0.25))))
    A = M / 2.0 ** s
    out = term = np.eye(M.shape[0])
    for k in range(1, 17):
        term = term @ A / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out
