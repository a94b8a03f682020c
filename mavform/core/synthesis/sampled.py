"""Sampled-data checks of the tracking loop: the modes of (H + C) ⊗ 𝔓K discretised by ZOH at T (cheap, no LMI).

Every discretisation is :func:`mavform.core.model.zoh_double_integrator`; the per-axis checks use its
per-axis entries (Φ = [[1, T], [0, 1]], Γ = [T²/2, T]).
"""

from __future__ import annotations

import math

import numpy as np

from mavform.core.model import LAMBDA, PFRAK, zoh_double_integrator

I3 = np.eye(3)


def _ad_bd(T: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of the double integrator per axis: x⁺ = Φx + Γu, Φ (2 × 2), Γ (2,) (one axis of :func:`zoh_double_integrator`)."""
    Phi, Gam = zoh_double_integrator(T)
    return Phi[::3, ::3], Gam[::3, 0]


def mode_matrix(lam: complex, K: np.ndarray, sp: float, sv: float, dK: np.ndarray | None = None) -> np.ndarray:
    """Λ − λ𝔓(K + ΔK)S², 6×6 (complex if λ is)."""
    S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
    Kb = K if dK is None else K + dK
    return LAMBDA - lam * PFRAK @ Kb @ S2


def discrete_radius(lams, kp, kv, sp, sv, dKp_diag, T) -> float:
    """Spectral radius of the sampled loop per axis (diagonal K and ΔK): Φ − Γ λ [a, b]."""
    Phi, Gam = _ad_bd(T)
    worst = 0.0
    for lam in lams:
        for m in dKp_diag:
            row = lam * np.array([(kp + m) * sp**2, kv * sv**2])
            Ad = Phi - np.outer(Gam, row)
            worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(Ad)))))
    return worst


def _diag_perturbations(W, Mp):
    """Diagonal ΔK_p entries at F = ±I (and 0) when W F M' is diagonal per axis; else None."""
    dK = W @ Mp
    if np.allclose(dK[:, 3:], 0) and np.allclose(dK[:, :3], np.diag(np.diag(dK[:, :3]))):
        d = np.diag(dK[:, :3])
        return np.concatenate([-d, [0.0], d])
    return None


def sampled_ok(lams, kp, kv, s_lo, s_hi, W, Mp, T, gain_margin, n=6) -> tuple[bool, float]:
    """ZOH check on an s-grid up to √gain_margin·s_hi, F ∈ {−I, 0, +I} (+ random F if ΔK is not diagonal)."""
    grid = np.linspace(s_lo, s_hi * math.sqrt(gain_margin), n)
    diag = _diag_perturbations(W, Mp)
    worst = 0.0
    if diag is not None:
        for sp in grid:
            for sv in grid:
                worst = max(worst, discrete_radius(lams, kp, kv, sp, sv, diag, T))
    else:  # general ΔK: 6×6 modes with F = ±I
        K = np.hstack([kp * I3, kv * I3])
        for sp in grid:
            for sv in grid:
                for f in (-1, 0, 1):
                    for lam in lams:
                        A = mode_matrix(lam, K, sp, sv, f * W @ Mp)
                        worst = max(worst, _sampled_radius(A, lam, K + f * W @ Mp, sp, sv, T))
    return worst < 1.0, worst


def _sampled_radius(A_unused, lam, Kb, sp, sv, T) -> float:
    Phi, Gam = zoh_double_integrator(T)
    S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
    Ad = Phi - Gam @ (lam * Kb @ S2)
    return float(np.max(np.abs(np.linalg.eigvals(Ad))))


def _sampled_radius_batch(lams, kp, kv, s_lo, s_hi, Mp_diag_pert, T, gain_margin, n=6) -> float:
    """:func:`discrete_radius` over the s-grid of :func:`sampled_ok`, every case in one batch (closed-form 2 × 2)."""
    return float(_sampled_radius_pairs(lams, [(kp, kv)], s_lo, s_hi, Mp_diag_pert, T, gain_margin, n)[0])


def _sampled_radius_pairs(lams, pairs, s_lo, s_hi, Mp_diag_pert, T, gain_margin, n=6) -> np.ndarray:
    """:func:`_sampled_radius_batch` for every (kp, kv) of ``pairs`` at once: one radius per pair (the same
    numbers, one numpy pass instead of one per candidate gain of the K search)."""
    kp = np.array([p[0] for p in pairs], float)[:, None]
    kv = np.array([p[1] for p in pairs], float)[:, None]
    grid = np.linspace(s_lo, s_hi * math.sqrt(gain_margin), n)
    sp, sv, lam, m = np.meshgrid(grid, grid, np.unique(np.asarray(lams)), Mp_diag_pert, indexing="ij")
    sp, sv, lam, m = (x.ravel()[None, :] for x in (sp, sv, lam, m))
    a = lam * (kp + m) * sp**2                                  # (pairs, cases)
    b = lam * kv * sv**2
    Phi, Gam = _ad_bd(T)
    a00, a01 = Phi[0, 0] - Gam[0] * a, Phi[0, 1] - Gam[0] * b   # Φ − Γ [a, b]
    a10, a11 = Phi[1, 0] - Gam[1] * a, Phi[1, 1] - Gam[1] * b
    tr = a00 + a11
    det = a00 * a11 - a01 * a10
    disc = np.sqrt(tr * tr / 4 - det + 0j)
    return np.maximum(np.max(np.abs(tr / 2 + disc), axis=1), np.max(np.abs(tr / 2 - disc), axis=1))


def _max_abs_eig2(A: np.ndarray) -> float:
    """max |eig| over a batch of 2 × 2 matrices, in closed form (λ = tr/2 ± √(tr²/4 − det))."""
    tr = A[:, 0, 0] + A[:, 1, 1]
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    disc = np.sqrt(tr * tr / 4 - det + 0j)
    return float(max(np.max(np.abs(tr / 2 + disc)), np.max(np.abs(tr / 2 - disc))))

