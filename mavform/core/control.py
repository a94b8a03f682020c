"""The resilient formation law (26), the traditional H∞ law (50), the leader's acceleration (ERRATA 2).

Vectorised over followers. Errors h_i = Ξ_i − Ξ_0 − [ν_pi; 0] (the paper's h̄_i), shape (N, 6).

Law (26) in the neighbour convention of (29) (ERRATA 13: neighbours exchange S_jε_j; the alternative
``S_i eps_j`` of (25) is selectable), on the normalised PPC signal y (docs/control.md)::

    u_i = a_0 − f̂_i − K̄₁ c_i0 y_i − K̄₂ Σ_j c_ij (y_i − y_j),      K̄ = K + sin(ωt) W M'

with M' = M D∞⁻¹ the paper's perturbation of the gain on S ε expressed on y. The traditional law (50) applies
the same structure to the raw errors h with no fault estimate and no funnel::

    u_i = −K̄₁ c_i0 h_i − K̄₂ Σ_j c_ij (h_i − h_j)

Every command is limited to ‖u_i‖ ≤ u_max by scaling (the direction is kept).
"""

from __future__ import annotations

import numpy as np


def network_feedback(K1: np.ndarray, K2: np.ndarray, pinning: np.ndarray, adjacency: np.ndarray,
                     y_self: np.ndarray, y_neigh: np.ndarray | None = None, *,
                     degree: np.ndarray | None = None) -> np.ndarray:
    """K₁ c_i0 y_i + K₂ Σ_j c_ij (y_i − y_j) for all i, shape (N, 3).

    ``y_neigh`` is what neighbour j contributes (y_j, or S_iε_j for the (25) convention, shape (N, N, 6));
    by default y_j. ``degree``: the row sums of ``adjacency``, if the caller has them (:attr:`Topology.degree`).
    """
    deg = adjacency.sum(axis=1) if degree is None else degree
    if y_neigh is None:
        coupled = deg[:, None] * y_self - adjacency @ y_self
    else:
        coupled = deg[:, None] * y_self - np.einsum("ij,ijc->ic", adjacency, y_neigh)
    return (pinning[:, None] * y_self) @ K1.T + coupled @ K2.T


def limit_norm(u: np.ndarray, u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale each row to ‖u_i‖ ≤ u_max; returns (u, saturated mask)."""
    norm2 = np.einsum("ij,ij->i", u, u)
    sat = norm2 > u_max * u_max
    if not sat.any():
        return u, sat
    scale = np.where(sat, u_max / np.sqrt(np.maximum(norm2, 1e-24)), 1.0)
    return u * scale[:, None], sat


class LeaderAccel:
    """The leader's acceleration a_0 for the feed-forward (ERRATA 2), from telemetry only.

    * ``published``: the leader's own target acceleration, echoed in POSITION_TARGET_LOCAL_NED for the same
      sample (exact for a leader that flies a planned trajectory); falls back to ``derivative`` when absent;
    * ``derivative``: a first-order filtered finite difference of the leader's velocity samples
      (τ = ``tau_s``); lags by about τ + T/2, which a test quantifies;
    * ``none``: no feed-forward (the paper as printed).
    """

    def __init__(self, mode: str = "published", tau_s: float = 0.1):
        if mode not in ("published", "derivative", "none"):
            raise ValueError(f"leader_accel: expected published, derivative or none, got {mode!r}")
        self.mode, self.tau = mode, tau_s
        self._last: tuple[float, np.ndarray] | None = None
        self._filtered = np.zeros(3)

    def update(self, t: float, velocity: np.ndarray, published: np.ndarray | None = None) -> np.ndarray:
        if self.mode == "none":
            return np.zeros(3)
        velocity = np.asarray(velocity, dtype=float)
        if self._last is not None and t > self._last[0]:
            dt = t - self._last[0]
            raw = (velocity - self._last[1]) / dt
            a = dt / (self.tau + dt)
            self._filtered = self._filtered + a * (raw - self._filtered)
        self._last = (t, velocity)
        if self.mode == "published" and published is not None and np.isfinite(published).all():
            return np.asarray(published, dtype=float)
        return self._filtered.copy()
