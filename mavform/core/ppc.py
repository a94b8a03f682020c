"""Prescribed performance: funnel ρ(t) (Definition 2), bounds (9), r, ε (11), S and σ (12)-(13), the guard.

Everything is vectorised over followers: errors have shape (N, 6) (3 position, 3 velocity components).

The guard (ERRATA 15-16, docs/control.md):

* the barrier is never evaluated at |r| ≥ M: r is clipped to ±r_cap·M before (11), so S and ε stay finite and
  the effective gain stays inside the range the (sampled-data) design certifies;
* if an error does leave its funnel (|h| ≥ Mρ) that component's funnel is re-initialised around the present
  error (ρ0 := |h| / (M·r_restart), decay restarting now) and the event is recorded: the guarantee was lost;
* while the command saturates, the follower's funnel decay is frozen;
* a linear gain floor keeps the normalised signal y = D∞ S ε at least ``floor``·h (never softer than the PD).

The start (``control.funnel_start``, docs/control.md): the paper's funnel is one ρ(t) for every follower. A
follower deep in the graph tracks neighbours that are themselves converging from their initial errors, and its
error grows on the way (a chain of second-order loops: the transient of follower i is driven by those of its
neighbours). ``"predicted"`` (default) opens each follower's funnel around the start-up transient predicted by
:func:`predict_transient` (the law's own linear part on the nominal model, from the measured errors of all
followers) with :func:`transient_rho0`; ``"measured"`` opens it around the first errors only (the paper's funnel
whenever those are inside it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavform.core.control import limit_norm
from mavform.errors import FunnelError

#: how far ahead the start-up transient is predicted, s (the funnel's excess is then down to e^{−l H})
TRANSIENT_HORIZON_S = 10.0


@dataclass(frozen=True)
class FunnelSpec:
    """ρ(t) = (ρ0 − ρ∞) e^{−l t} + ρ∞ per component (Definition 2) and the scalars M of (9); shapes (6,)."""

    rho0: np.ndarray
    rho_inf: np.ndarray
    decay: np.ndarray
    M: np.ndarray

    @classmethod
    def from_scenario(cls, funnel) -> "FunnelSpec":
        return cls(funnel.rho0, funnel.rho_inf, np.full(6, funnel.decay_per_s), np.full(6, funnel.M))

    def rho(self, t: float | np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)[..., None]
        return (self.rho0 - self.rho_inf) * np.exp(-self.decay * t) + self.rho_inf

    @property
    def normaliser(self) -> np.ndarray:
        """D∞ = (M ρ∞)², shape (6,): y = D∞ S ε ≈ h at the end of the funnel."""
        return (self.M * self.rho_inf) ** 2


def check_separation(offsets_m: np.ndarray, spec: FunnelSpec, safe_distance_m: float) -> float:
    """Pre-flight check of (10) in the usable form of ERRATA 14; returns the worst margin (m).

    For every pair: ‖ν_pi − ν_pj‖ − ‖M_i ρ_i(0) + M_j ρ_j(0)‖_position ≥ d_s; and for every follower and the
    leader (whose error is zero): ‖ν_pi‖ − ‖M_i ρ_i(0)‖_position ≥ d_s (a follower 8 m behind the leader, with
    d_s = 10 m, was accepted and flew 8.0 m from it). Raises :class:`FunnelError`.
    """
    offsets_m = np.asarray(offsets_m, dtype=float)
    reach = 2.0 * np.linalg.norm(spec.M[:3] * spec.rho0[:3])
    n = offsets_m.shape[0]
    # the leader has no funnel (its error is zero by definition): a follower's reaches half as far toward it
    to_leader = np.linalg.norm(offsets_m, axis=1)
    leader_margin = to_leader - 0.5 * reach - safe_distance_m
    worst = float(leader_margin.min()) if n else np.inf
    if worst < 0:
        i = int(np.argmax(leader_margin < 0))
        raise FunnelError(
            f"funnel/formation.offsets_m: UAV {i + 1} is {to_leader[i]:.1f} m from the leader, but its funnel "
            f"reaches {0.5 * reach:.1f} m and d_s = {safe_distance_m} m (condition (10) with the leader, ERRATA "
            "14): shrink funnel.position_rho0_m or move the offset away from the leader")
    for i in range(n):
        for j in range(i + 1, n):
            margin = np.linalg.norm(offsets_m[i] - offsets_m[j]) - reach - safe_distance_m
            if margin < 0:
                raise FunnelError(
                    f"funnel/formation.offsets_m: UAV {i + 1} and UAV {j + 1} are "
                    f"{np.linalg.norm(offsets_m[i] - offsets_m[j]):.1f} m apart, but their funnels reach "
                    f"{reach:.1f} m and d_s = {safe_distance_m} m (condition (10), ERRATA 14): "
                    "shrink funnel.position_rho0_m or spread the offsets")
            worst = min(worst, margin)
    return float(worst)


def predict_transient(h0: np.ndarray, feedback, *, dt: float, u_max: float, a0: np.ndarray, t0: float = 0.0,
                      horizon_s: float = TRANSIENT_HORIZON_S,
                      settled: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The fault-free, wind-free start-up transient of the formation from the errors h0 (N, 6): (τ (K,), |ĥ(τ)|
    (K, N, 6)), τ = 0 … horizon_s after t0.

    The nominal model of every follower is the double integrator ḧ_i = u_i − a0 (exact over a sample, u held);
    ``feedback(t, h)`` (N, 3) is the law's feedback, u = sat(a0 − feedback, u_max) with the norm cap of (26), and
    the leader's acceleration a0 (3,) is held at its present value. Pure. ``settled`` (6,): the prediction stops
    once every |ĥ| is at or below it (the transient is over: a stable loop started that close to zero stays
    there), which ends it after 1-3 s instead of the horizon's 10 (45 → 10 ms at 4 followers, on the supervisor's
    first tick).
    """
    h = np.array(h0, dtype=float)
    a0 = np.asarray(a0, dtype=float)
    steps = int(round(horizon_s / dt))
    out = np.empty((steps + 1,) + h.shape)
    out[0] = np.abs(h)
    for k in range(steps):
        u, _ = limit_norm(a0 - feedback(t0 + k * dt, h), u_max)
        e = u - a0
        p, v = h[:, :3], h[:, 3:]
        h = np.hstack([p + dt * v + (0.5 * dt * dt) * e, v + dt * e])
        out[k + 1] = np.abs(h)
        if settled is not None and (out[k + 1] <= settled).all():
            return np.arange(k + 2) * dt, out[:k + 2]
    return np.arange(steps + 1) * dt, out


def transient_rho0(spec: FunnelSpec, tau: np.ndarray, env: np.ndarray, r_start: float = 0.8) -> np.ndarray:
    """The smallest ρ0 (N, 6) whose funnel (ρ0 − ρ∞) e^{−l τ} + ρ∞ holds the predicted |ĥ(τ)| ``env``
    (K, N, 6) at ``r_start`` of its width at every τ (K,) since the funnel started:
    ρ0 = ρ∞ + max_τ (|ĥ|/(M r) − ρ∞)⁺ e^{l τ}.

    At τ = 0 alone this is the start rule of :meth:`Funnels.start` (|h|/(M r)); components whose prediction stays
    inside r·Mρ∞ get ρ∞ (the caller takes the maximum with the nominal ρ0)."""
    need = np.maximum(env / (spec.M * r_start) - spec.rho_inf, 0.0)
    weight = np.exp(np.outer(tau, spec.decay))[:, None, :]
    return spec.rho_inf + (need * weight).max(axis=0)


def barrier_factor(r_over_m: np.ndarray) -> np.ndarray:
    """g(r) = atanh(r) / (r (1 − r²)) ≥ 1: how much the barrier multiplies the gain at |r|/M = r (g(0) = 1)."""
    r = np.abs(np.asarray(r_over_m, dtype=float))
    safe = np.where(r < 1e-6, 1e-6, r)
    return np.where(r < 1e-6, 1.0, np.arctanh(safe) / (safe * (1.0 - safe * safe)))


def cap_for_factor(s_hi: float) -> float:
    """The largest |r|/M whose barrier factor g(r) does not exceed s_hi² (bisection)."""
    target = max(float(s_hi) ** 2, 1.0 + 1e-9)
    lo, hi = 0.0, 1.0 - 1e-9
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if barrier_factor(mid) <= target else (lo, mid)
    return lo


@dataclass
class PPCOutput:
    r: np.ndarray          # h / ρ, (N, 6) (unguarded)
    epsilon: np.ndarray    # (11), guarded
    S: np.ndarray          # (12), guarded
    y: np.ndarray          # normalised signal D∞ S ε with the floor, (N, 6)
    capped: np.ndarray     # (N, 6) bool, guard active
    bound: np.ndarray      # M ρ, (N, 6)
    rho: np.ndarray        # ρ, (N, 6)
    rho_dot: np.ndarray    # ρ̇, (N, 6)

    @property
    def sigma(self) -> np.ndarray:
        """σ = −ρ̇/ρ of (12) (the law does not need it; derived on demand)."""
        return -self.rho_dot / self.rho


class Funnels:
    """Per-follower, per-component funnel state with the guard; pure (time is an argument)."""

    def __init__(self, spec: FunnelSpec, n: int, *, r_cap: np.ndarray, floor: float, r_restart: float = 0.5):
        self.spec = spec
        self.rho0 = np.tile(spec.rho0, (n, 1))
        self.t0 = np.zeros((n, 6))
        self.r_cap_m = np.asarray(r_cap, dtype=float) * spec.M          # the guard's |r| limit, (6,)
        self._unit_M = bool(np.all(spec.M == 1.0))
        self._normaliser = spec.normaliser
        self.floor = float(floor)
        self.r_restart = r_restart
        self.violations: list[tuple[float, int, int, float]] = []   # (t, follower, component, |r|)
        self.guard_events: list[tuple[float, int, int]] = []        # guard engaged (rising edges)
        self._capped = np.zeros((n, 6), dtype=bool)
        self.started = False

    def start(self, h: np.ndarray, r_start: float = 0.8, rho0_min: np.ndarray | None = None) -> None:
        """Open the funnels around the first errors h (N, 6): ρ0 := max(ρ0, |h| / (M r_start), ρ0_min).

        A funnel must contain the initial error (Definition 2 / (9)); for the paper's scenario the initial errors
        are inside ρ0 and nothing changes, but a supervisor that takes over a fleet in flight (a restart) needs it.
        ``rho0_min`` (N, 6): a start width the caller requires besides (:func:`transient_rho0`).
        """
        self.rho0 = np.maximum(self.rho0, np.abs(h) / (self.spec.M * r_start))
        if rho0_min is not None:
            self.rho0 = np.maximum(self.rho0, rho0_min)
        self.started = True

    def rho(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(ρ, ρ̇), each (N, 6)."""
        spec = self.spec
        excess = (self.rho0 - spec.rho_inf) * np.exp(-spec.decay * (t - self.t0))
        return excess + spec.rho_inf, -spec.decay * excess

    def transform(self, t: float, h: np.ndarray, active: np.ndarray | None = None) -> PPCOutput:
        """r, ε (11), S (12), σ and the normalised, floored signal y for errors h (N, 6) at time t."""
        spec = self.spec
        M = spec.M
        if not self.started:
            self.start(h)
        rho, rho_dot = self.rho(t)
        r = h / rho
        abs_r = np.abs(r)
        outside = abs_r >= M
        if active is not None and not active.all():
            outside &= np.asarray(active, dtype=bool)[:, None]
        if outside.any():
            for i, c in zip(*np.nonzero(outside)):
                self.violations.append((t, int(i), int(c), float(abs_r[i, c]) / M[c]))
            # re-initialise the component's funnel around the present error (the guarantee was lost)
            self.rho0 = np.where(outside, np.abs(h) / (M * self.r_restart), self.rho0)
            self.t0 = np.where(outside, t, self.t0)
            rho, rho_dot = self.rho(t)
            r = h / rho
            abs_r = np.abs(r)
        lim = self.r_cap_m
        capped = abs_r > lim
        if capped.any():
            rising = capped & ~self._capped
            self.guard_events.extend((t, int(i), int(c)) for i, c in zip(*np.nonzero(rising)))
            rg = np.clip(r, -lim, lim)
        else:
            rg = r
        self._capped = capped
        if self._unit_M:                                  # M = 1 (the usual case): the same, three ops fewer
            epsilon = np.arctanh(rg)
            S = 1.0 / ((1.0 - rg * rg) * rho)
        else:
            epsilon = np.arctanh(rg / M)                  # ½ ln((M + r)/(M − r)), (11)
            S = M / ((M * M - rg * rg) * rho)             # (12)
        y = self._normaliser * S * epsilon
        if self.floor > 0:
            lin = self.floor * h
            y = np.where(np.abs(y) < np.abs(lin), lin, y)
        return PPCOutput(r, epsilon, S, y, capped, M * rho, rho, rho_dot)

    def freeze(self, dt: float, mask: np.ndarray) -> None:
        """Hold the decay of the followers in ``mask`` for ``dt`` (their command saturated)."""
        self.t0 = self.t0 + dt * np.asarray(mask, dtype=float)[:, None]
