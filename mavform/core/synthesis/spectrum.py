"""The graph as the decomposed synthesis sees it: spec(H + C), its eigenvectors and the assumptions they need."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavform.core.graph import laplacian
from mavform.errors import MavformError


class GraphAssumptionError(MavformError, ValueError):
    """The graph is outside what the decomposed synthesis covers (defective H + C, or Re λ ≤ 0)."""


@dataclass(frozen=True)
class GraphSpectrum:
    """spec(H + C) with H = D − C_a, C = diag(c_i0); the eigenvector matrix V (unit columns) and κ(V)."""

    H: np.ndarray
    C: np.ndarray
    eigenvalues: np.ndarray
    V: np.ndarray
    kappa: float

    @property
    def real(self) -> bool:
        return bool(np.all(np.abs(self.eigenvalues.imag) < 1e-9))

    def box(self) -> tuple[float, float, float, float]:
        """(r_lo, r_hi, cos θ_max, sin θ_max) with r = √|λ|, θ = arg λ."""
        if not np.all(np.abs(np.angle(self.eigenvalues)) < np.pi / 2 - 1e-6):
            raise GraphAssumptionError("spec(H + C) has an eigenvalue with |arg λ| ≥ 90°")
        mod = np.abs(self.eigenvalues)
        theta = np.abs(np.angle(self.eigenvalues))
        th = float(theta.max()) if not self.real else 0.0
        return float(np.sqrt(mod.min())), float(np.sqrt(mod.max())), math.cos(th), math.sin(th)


def graph_spectrum(adjacency: np.ndarray, pinning: np.ndarray) -> GraphSpectrum:
    """H = D − C_a (ERRATA 1) and the spectrum of H + C, with the assumptions of the decomposition checked.

    Raises :class:`GraphAssumptionError` if some Re λ ≤ 0 (Assumption 1 fails: a follower is not reached from the
    leader) or if H + C is defective / numerically non-diagonalisable (κ(V) > 1e8).
    """
    Ca = np.asarray(adjacency, dtype=float)
    c = np.asarray(pinning, dtype=float)
    n = c.shape[0]
    if Ca.shape != (n, n):
        raise GraphAssumptionError(f"adjacency: expected shape {(n, n)}, got {Ca.shape}")
    H = laplacian(Ca)
    C = np.diag(c)
    lam, V = np.linalg.eig(H + C)
    if np.min(lam.real) <= 1e-9:
        raise GraphAssumptionError(
            f"spec(H + C) has an eigenvalue with Re ≤ 0 (min Re λ = {np.min(lam.real):.3g}): Assumption 1 fails "
            "(some follower is not reached from the leader through a pinned spanning tree)")
    V = V / np.linalg.norm(V, axis=0)
    kappa = float(np.linalg.cond(V))
    if not np.isfinite(kappa) or kappa > 1e8:
        raise GraphAssumptionError(
            f"H + C is defective (eigenvector condition number {kappa:.3g}): the modal decomposition the synthesis "
            "relies on does not exist; use a graph with a diagonalisable H + C")
    return GraphSpectrum(H, C, lam, V, kappa)
