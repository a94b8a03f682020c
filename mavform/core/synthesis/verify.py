"""Independent verification of the synthesized gains (no LMI involved): eigenvalues, H∞ by frequency sweep, index (32).

Every design the synthesis returns passes these checks first (STYLE 8): the continuous loop is Hurwitz and the
sampled loop (ZOH at T) stable over an s-grid × F ∈ {±I, 0, random}, and the swept H∞ norm of the network stays
below the level the LMI claims.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from mavform.core.model import LAMBDA, PFRAK, zoh_double_integrator
from mavform.core.synthesis.sampled import _diag_perturbations, _max_abs_eig2, mode_matrix
from mavform.core.synthesis.spectrum import GraphSpectrum

I3 = np.eye(3)
#: exact SVDs taken first in :func:`hinf_axis_network`, where the cheap bound peaks (seeds the pruning)
SWEEP_SEEDS = 4


@dataclass(frozen=True)
class TrackingVerification:
    """Outcome of :func:`verify_tracking`: max Re eig of the continuous loop, max |eig| of the ZOH loop, the swept
    H∞ norms w → h (per-axis network at the perturbation vertices, and for random F), the grid sizes and whether
    the full 6N-state network (N ≤ 12) or its modes were checked."""

    max_re_continuous: float
    max_radius_discrete: float
    hinf_network: float
    hinf_random_F: float
    n_grid: int
    n_random_F: int
    full_network: bool

    def to_json(self) -> dict:
        """The ``verification`` entry of gains.json (DESIGN §9)."""
        return {"max_re_continuous": self.max_re_continuous, "max_radius_discrete": self.max_radius_discrete,
                "hinf_network": self.hinf_network, "hinf_random_F": self.hinf_random_F, "n_grid": self.n_grid,
                "n_random_F": self.n_random_F, "full_network": self.full_network}


def _freqs() -> np.ndarray:
    return np.concatenate([[0.0], np.logspace(-3, 3, 160)])


def _refine(fun, w: np.ndarray, vals: np.ndarray) -> float:
    """Dense sweep + a fine local grid around the peak."""
    i = int(np.argmax(vals))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
    fine = np.linspace(lo, hi, 60)
    return float(max(vals.max(), np.max(fun(fine))))


def _resolvent_fro(T: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """‖(T − μI)⁻¹‖_F for upper-triangular T and a batch of shifts μ, by back substitution vectorised over μ.

    Only elementwise numpy (einsum) is used, no LAPACK: the cost does not depend on BLAS threading, which on a
    loaded machine makes a batch of 100 × 100 factorisations 10-50 times slower.
    """
    n = T.shape[0]
    X = np.zeros((mu.size, n, n), dtype=complex)
    piv = np.diagonal(T)[None, :] - mu[:, None]                  # (w, n)
    for i in range(n - 1, -1, -1):
        X[:, i, i] = 1.0 / piv[:, i]
        if i + 1 < n:
            acc = np.einsum("k,wkj->wj", T[i, i + 1:], X[:, i + 1:, i + 1:])
            X[:, i, i + 1:] = -acc / piv[:, i:i + 1]
    return np.sqrt(np.einsum("wij,wij->w", X.real, X.real) + np.einsum("wij,wij->w", X.imag, X.imag))


def _comparison_bound(T: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """An upper bound of ‖(T − μI)⁻¹‖₂ for upper-triangular T and a batch of shifts μ, in O(n²) per shift.

    The comparison matrix ⟨A⟩ of the triangular A = T − μI (|a_ii| on the diagonal, −|a_ij| above it) is a
    nonsingular M-matrix and |A⁻¹| ≤ ⟨A⟩⁻¹ entrywise (back substitution, by induction), so
    ‖A⁻¹‖_∞ ≤ max ⟨A⟩⁻¹1 and ‖A⁻¹‖_1 ≤ max ⟨A⟩⁻ᵀ1: two triangular solves with a vector of ones instead of
    the whole inverse of :func:`_resolvent_fro`, and ‖A⁻¹‖₂ ≤ √(‖A⁻¹‖₁‖A⁻¹‖_∞). Exact for a diagonal T (a normal
    H + C, or a tree); inf where a pivot is 0 or the solve overflows.
    """
    n = T.shape[0]
    N = np.abs(np.triu(T, 1))
    d = np.abs(np.diagonal(T)[None, :] - mu[:, None])            # (w, n)
    row = np.zeros_like(d)                                         # ⟨A⟩⁻¹1, by back substitution
    col = np.zeros_like(d)                                         # ⟨A⟩⁻ᵀ1, by forward substitution
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        for i in range(n - 1, -1, -1):
            row[:, i] = (1.0 + row[:, i + 1:] @ N[i, i + 1:]) / d[:, i]
        for j in range(n):
            col[:, j] = (1.0 + col[:, :j] @ N[:j, j]) / d[:, j]
        out = np.sqrt(row.max(axis=1) * col.max(axis=1))
    return np.where(np.isfinite(out), out, np.inf)


def hinf_axis_network(Lg: np.ndarray, a: float, b: float, schur: np.ndarray | None = None) -> float:
    """‖w → (p, v)‖∞ of one axis of the whole network p̈ = −Lg(a p + b ṗ) + w, by a frequency sweep.

    σ_max(G(jω)) = √(1 + ω²) / σ_min(M(ω)), M(ω) = Lg(a + jωb) − ω²I. The eigenvector matrix of Lg (which the
    LMI's modal argument uses) is not used: with the complex Schur form Lg = U T Uᴴ (unitary, so singular values
    are unchanged; pass it as ``schur`` = T to reuse it) M(ω) = (a + jωb) U (T − μI) Uᴴ, μ = ω²/(a + jωb).
    On the grid (161 log-spaced points + ω = 0) the result is the exact maximum a plain sweep gives, but an SVD
    is taken only where a rigorous upper bound could still beat the best value so far: at high frequency
    σ_min(M) ≥ ω² − ‖Lg‖₂|a + jωb| (no factorisation), then the comparison-matrix bound of
    :func:`_comparison_bound` (O(n²) per ω: two triangular solves), then ‖(T − μI)⁻¹‖_F ≥ ‖(T − μI)⁻¹‖₂ (O(n³),
    only where the first two are loose; for N = 100 it costs as much as the SVD it saves, so it is the last
    filter, not the first). The peak is then refined by a
    golden-section search (12 SVDs: the bracket shrinks to 0.8 %) between the grid neighbours of the best point.
    """
    n = Lg.shape[0]
    T = scipy.linalg.schur(Lg.astype(complex), output="complex")[0] if schur is None else schur
    lg_norm = float(np.linalg.norm(Lg, 2)) if n <= 12 else float(np.sqrt(np.abs(Lg).sum(0).max()
                                                                         * np.abs(Lg).sum(1).max()))

    def exact(w):
        Mx = Lg[None, :, :] * (a + 1j * w * b)[:, None, None] - (w**2)[:, None, None] * np.eye(n)[None]
        smin = np.linalg.svd(Mx, compute_uv=False)[:, -1]
        return np.sqrt(1 + w**2) / smin

    def sweep(w):
        w = np.asarray(w, float)
        vals = np.full(w.shape, -np.inf)
        ap = a + 1j * w * b
        mu = w**2 / ap
        scale = np.sqrt(1 + w**2) / np.abs(ap)          # value = scale / σ_min(T − μI)
        gap = w**2 - lg_norm * np.abs(ap)
        with np.errstate(divide="ignore", invalid="ignore"):
            ub = np.where(gap > 0, np.sqrt(1 + w**2) / gap, np.inf)
        ub = np.minimum(ub, scale * _comparison_bound(T, mu))          # O(n²) per frequency

        def take(idx):                                # exact SVDs at idx; each one bounds its neighbours
            vals[idx] = exact(w[idx])
            for k in np.atleast_1d(idx):              # Weyl: σ_min(T − μI) ≥ σ_min(T − μ_k I) − |μ − μ_k|
                lower = scale[k] / vals[k] - np.abs(mu - mu[k])
                with np.errstate(divide="ignore"):
                    ub[:] = np.minimum(ub, np.where(lower > 0, scale / lower * (1 + 1e-10), np.inf))

        take(np.unique(np.concatenate([np.flatnonzero(w == 0.0), np.argsort(-ub)[:SWEEP_SEEDS]])))
        best = float(vals.max())
        live = np.flatnonzero((ub > best) & (vals == -np.inf))
        if live.size > SWEEP_SEEDS:                   # O(n³) per frequency, only where the cheap bounds are loose
            ub[live] = np.minimum(ub[live], scale[live] * _resolvent_fro(T, mu[live]))
        while True:
            open_ub = np.where(vals == -np.inf, ub, -np.inf)
            i = int(np.argmax(open_ub))
            if not open_ub[i] > best:
                break
            take(np.array([i]))
            best = max(best, float(vals[i]))
        return vals, best

    w = _freqs()
    vals, best = sweep(w)
    i = int(np.argmax(vals))
    return max(best, _golden_max(lambda x: float(exact(np.array([x]))[0]), w[max(i - 1, 0)],
                                 w[min(i + 1, len(w) - 1)]))


def _golden_max(fun, lo: float, hi: float, n_eval: int = 12) -> float:
    """Largest value of ``fun`` found by a golden-section search on [lo, hi] (the local refinement of a sweep)."""
    g = (math.sqrt(5) - 1) / 2
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = fun(x1), fun(x2)
    best = max(f1, f2)
    for _ in range(n_eval - 2):
        if f1 >= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = fun(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = fun(x2)
        best = max(best, f1, f2)
    return best


def hinf_dense(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """‖C(sI − A)⁻¹B‖∞ by a dense frequency sweep with local refinement (A must be Hurwitz)."""
    n = A.shape[0]

    def fun(w):
        Mx = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
        X = np.linalg.solve(Mx, np.broadcast_to(B, (len(w),) + B.shape))
        return np.linalg.svd(C[None] @ X, compute_uv=False)[:, 0]

    w = _freqs()
    return _refine(fun, w, fun(w))


def hinf_network_3axis(Lg: np.ndarray, Kp: np.ndarray, Kv: np.ndarray) -> float:
    """‖w → h‖∞ of the whole network ḧ-form p̈ = −(Lg ⊗ Kp)p − (Lg ⊗ Kv)ṗ + w (all followers, three coupled axes),
    h = (p, ṗ), by a frequency sweep with local refinement; Kp, Kv are 3 × 3 (the gain with ΔK and S² applied).

    The same number as :func:`hinf_dense` on I ⊗ Λ − Lg ⊗ 𝔓[Kp, Kv] with B = I ⊗ 𝔓, C = I, but from the 3N × 3N
    matrix M(ω) = Lg ⊗ (Kp + jωKv) − ω²I: v = jωp, so σ_max(G(jω)) = √(1 + ω²)/σ_min(M(ω)) (one SVD of half the
    size instead of a 6N solve and a 6N × 3N SVD).
    """
    n3 = 3 * Lg.shape[0]
    LKp, LKv = np.kron(Lg, Kp), np.kron(Lg, Kv)

    def fun(w):
        Mx = LKp[None] + 1j * w[:, None, None] * LKv[None] - (w**2)[:, None, None] * np.eye(n3)[None]
        return np.sqrt(1 + w**2) / np.linalg.svd(Mx, compute_uv=False)[:, -1]

    w = _freqs()
    return _refine(fun, w, fun(w))


def _extreme_modes(lams: np.ndarray) -> list[complex]:
    """The modes with the smallest/largest |λ| and the largest |arg λ| (sampled H∞ checks for large N)."""
    idx = {int(np.argmin(np.abs(lams))), int(np.argmax(np.abs(lams))), int(np.argmax(np.abs(np.angle(lams))))}
    return [complex(lams[i]) for i in sorted(idx)]


def _random_F(rng, q, p, n):
    out = []
    for _ in range(n):
        F = rng.standard_normal((q, p))
        out.append(F / np.linalg.norm(F, 2) * rng.uniform(0.2, 1.0))
    return out


def _network_blocks(gs: GraphSpectrum, dense_max: int = 12) -> tuple[list[np.ndarray], np.ndarray]:
    """The diagonal blocks of H + C the network checks use: the strongly connected components of at most
    ``dense_max`` followers as dense (m × m) blocks of H + C, and the eigenvalues of the larger ones.

    Exact for every H + C: ordered by :attr:`GraphSpectrum.components` the network matrix I ⊗ Λ − (H + C) ⊗ 𝔓X is
    block upper triangular (a permutation), so its spectrum is the union of its diagonal blocks' — one per
    component, and a component's block is itself block triangular in that component's Schur basis.
    """
    Lg = gs.H + gs.C
    dense, modal = [], []
    pos = 0
    for m in gs.components:
        k = len(m)
        if k == 1 or k > dense_max:
            modal.append(np.diagonal(gs.T)[pos:pos + k])
        else:
            dense.append(Lg[np.ix_(m, m)])
        pos += k
    return dense, (np.concatenate(modal) if modal else np.zeros(0, complex))


def _modal_extremes(lam: np.ndarray, KS: np.ndarray, T: float) -> tuple[float, float]:
    """max Re eig of Λ − λ𝔓X and max |eig| of Φ − λΓX (ZOH at T) over the modes ``lam`` and the 3 × 6 gains
    X = (K + ΔK)S² of ``KS`` (c, 3, 6): the verification's eigenvalues of the modes of the network.

    When every velocity block X_v is a multiple x_v·I₃ (K = [k_p I, k_v I] and ΔK acting on positions only, as
    in Section 5), all 3 × 3 blocks of both matrices are polynomials in X_p and commute, so
    det(sI − A_c) = Π_μ (s² + λx_v s + λμ) over the eigenvalues μ of X_p, and likewise per μ for the ZOH loop:
    the 6 × 6 eigenvalue problems are 2 × 2 ones in closed form (the 3 × 3 eig of each X_p is shared by every
    mode and every s). Otherwise the 6 × 6 matrices are built and solved as a batch.
    """
    Phi, Gam = zoh_double_integrator(T)
    Xp, Xv = KS[:, :, :3], KS[:, :, 3:]
    xv = Xv[:, 0, 0]
    if not np.array_equal(Xv, xv[:, None, None] * I3[None]):
        lam4 = lam[None, :, None, None]
        Ac = (LAMBDA[None, None] - lam4 * np.einsum("ij,cjk->cik", PFRAK, KS)[:, None]).reshape(-1, 6, 6)
        Ad = (Phi[None, None] - lam4 * np.einsum("ij,cjk->cik", Gam, KS)[:, None]).reshape(-1, 6, 6)
        return float(np.max(np.linalg.eigvals(Ac).real)), float(np.max(np.abs(np.linalg.eigvals(Ad))))
    mu = np.linalg.eigvals(Xp)                                          # (c, 3)
    lm = lam[None, :, None] * mu[:, None, :]                            # λμ     (c, modes, 3)
    lx = lam[None, :, None] * xv[:, None, None] * np.ones_like(lm)      # λx_v
    disc = np.sqrt(lx * lx - 4 * lm + 0j)
    max_re = float(np.max(np.maximum((-lx + disc).real, (-lx - disc).real)) / 2)
    Phi2, Gam2 = Phi[::3, ::3], Gam[::3, 0]
    Ad = np.empty(lm.shape + (2, 2), dtype=complex)                     # Φ − Γ λ[μ, x_v] per axis mode
    Ad[..., 0, 0] = Phi2[0, 0] - Gam2[0] * lm
    Ad[..., 0, 1] = Phi2[0, 1] - Gam2[0] * lx
    Ad[..., 1, 0] = Phi2[1, 0] - Gam2[1] * lm
    Ad[..., 1, 1] = Phi2[1, 1] - Gam2[1] * lx
    return max_re, _max_abs_eig2(Ad.reshape(-1, 2, 2))


def verify_tracking(gs: GraphSpectrum, K: np.ndarray, s_range, W, Mp, T: float, n_grid: int = 5,
                    n_random: int = 6, seed: int = 0) -> TrackingVerification:
    """Eigenvalues (continuous and ZOH at T) over an s-grid × F ∈ {±I, 0, random}, and the network H∞ norm.

    The eigenvalues are those of the network's diagonal blocks (:func:`_network_blocks`, exact by block
    triangularity): a strongly connected component of ≤ 12 followers as its dense 6m-state block, a single
    follower or a larger component per eigenvalue of H + C — never through eigenvectors, so a defective H + C is
    checked as exactly as a diagonalisable one. The H∞ norms are swept on the whole network (N ≤ 12 for random F).
    """
    rng = np.random.default_rng(seed)
    lo, hi = s_range
    grid = np.linspace(lo, hi, n_grid)
    Fs = [np.eye(W.shape[1], Mp.shape[0]), -np.eye(W.shape[1], Mp.shape[0]), np.zeros((W.shape[1], Mp.shape[0]))]
    Fs += _random_F(rng, W.shape[1], Mp.shape[0], n_random)
    n = gs.H.shape[0]
    Lg = gs.H + gs.C
    dense = n <= 12
    Phi, Gam = zoh_double_integrator(T)
    # every (F, s_p, s_v) case in one batch of eigenvalue problems per block size
    KS = np.array([(K + W @ F @ Mp) @ np.diag([sp**2] * 3 + [sv**2] * 3) for F in Fs for sp in grid for sv in grid])
    blocks, lam_modes = _network_blocks(gs)
    max_re, max_rad = -np.inf, 0.0
    for B in blocks:
        Im = np.eye(B.shape[0])
        Ac = np.kron(Im, LAMBDA)[None] - np.array([np.kron(B, PFRAK @ X) for X in KS])
        Ad = np.kron(Im, Phi)[None] - np.array([np.kron(B, Gam @ X) for X in KS])
        max_re = max(max_re, float(np.max(np.linalg.eigvals(Ac).real)))
        max_rad = max(max_rad, float(np.max(np.abs(np.linalg.eigvals(Ad)))))
    if lam_modes.size:
        lam = np.unique(np.round(lam_modes, 14))
        re, rad = _modal_extremes(lam, KS, T)
        max_re, max_rad = max(max_re, re), max(max_rad, rad)
    # H∞ of the network w → h: per axis (exact network) where K and ΔK are diagonal, else dense / per mode
    hinf = 0.0
    diag = _diag_perturbations(W, Mp)
    kp, kv = K[0, 0], K[0, 3]
    is_diag_K = np.allclose(K, np.hstack([kp * I3, kv * I3]))
    cases = []
    for sp in (lo, hi):
        for sv in (lo, hi):
            cases.append((sp, sv, 0.0))
    if diag is not None:
        ms = np.unique(np.round(diag, 12)) if dense else [float(np.min(diag))]   # large N: the worst-DC vertex
        for m in ms:
            cases += [(lo, lo, m), (lo, hi, m)]
    if is_diag_K:
        for sp, sv, m in cases:
            hinf = max(hinf, hinf_axis_network(Lg, (kp + m) * sp**2, kv * sv**2, schur=gs.T))
    hinf_random = 0.0
    for F in Fs[3:]:
        Kb = K + W @ F @ Mp
        for sp in (lo, hi):
            for sv in (lo, hi):
                S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
                if dense:
                    KS2 = Kb @ S2
                    hinf_random = max(hinf_random, hinf_network_3axis(Lg, KS2[:, :3], KS2[:, 3:]))
                else:
                    for lam in _extreme_modes(gs.eigenvalues):
                        A = mode_matrix(lam, K, sp, sv, W @ F @ Mp)
                        hinf_random = max(hinf_random, hinf_dense(A, PFRAK.astype(complex), np.eye(6)))
    return TrackingVerification(max_re, max_rad, hinf, hinf_random, n_grid, n_random,
                                all(len(m) <= 12 for m in gs.components))


def _per_axis(X: np.ndarray) -> np.ndarray | None:
    """The per-axis matrix x if every 3 × 3 block of X is x_ij·I₃ (X = x ⊗ I₃ in block layout), else None."""
    X = np.asarray(X)
    x = X[::3, ::3]
    return x if np.allclose(X, np.kron(x, I3), atol=1e-9 * max(1.0, float(np.abs(X).max()))) else None


def composite_index(gs: GraphSpectrum, K, L, G, s_range) -> float:
    """Verified level of the paper's index (32) with U = [h, y, Ξ̃, ξ̃] (Ξ̃* = 0) and ζ = [ḟ, d], F = 0.

    Full network for N ≤ 12, else the worst mode (the observer is identical per follower, so it commutes with the
    modal transformation). It cannot be below 1: at ω → 0 the observer gives ξ̃ = −d (ERRATA 18). When K, L and G
    act identically on the three axes (every 3 × 3 block a multiple of I₃, as for the synthesized gains) the closed
    loop is three identical decoupled copies of one axis, and the norm is that of one axis (a third of the
    states); otherwise the 3-axis system is used.
    """
    n = gs.H.shape[0]
    Lg = gs.H + gs.C
    k, l, g = _per_axis(K), _per_axis(L), _per_axis(G)
    if k is not None and l is not None and g is not None:
        d, Lam, Pf, K, L, G = 1, LAMBDA[::3, ::3], PFRAK[::3, ::3], k, l, g
    else:
        d, Lam, Pf = 3, LAMBDA, PFRAK
    Id = np.eye(d)
    Ag = Lam + Pf @ G
    Aobs = np.block([[Ag - L, Pf], [-G @ Ag, -G @ Pf]])                 # (22), per axis or for the 3 axes
    Bobs = np.block([[np.zeros((2 * d, d)), Pf], [Id, -G @ Pf]])       # inputs [ḟ, d]
    Cf = np.hstack([G, Id])                                            # f̃ = ξ̃ + GΞ̃
    worst = 0.0
    lams = [None] if n <= 12 else _extreme_modes(gs.eigenvalues)
    for sp in s_range:
        for sv in s_range:
            S2 = np.diag([sp**2] * d + [sv**2] * d)
            for lam in lams:
                if lam is None:
                    In = np.eye(n)
                    At = np.kron(In, Lam) - np.kron(Lg, Pf @ K @ S2)
                    Ao, Bo, Co = np.kron(In, Aobs), np.kron(In, Bobs), np.kron(In, Cf)
                    Pb, S2b = np.kron(In, Pf), np.kron(In, S2)
                else:
                    At = Lam - lam * Pf @ K @ S2
                    Ao, Bo, Co, Pb, S2b = Aobs, Bobs, Cf, Pf, S2
                nt, no = At.shape[0], Ao.shape[0]
                A = np.block([[At, Pb @ Co], [np.zeros((no, nt)), Ao]])
                Bd_in = np.vstack([np.hstack([np.zeros((nt, Bo.shape[1] // 2)), Pb]), Bo])
                Cout = np.block([[np.eye(nt), np.zeros((nt, no))], [S2b, np.zeros((nt, no))],
                                 [np.zeros((no, nt)), np.eye(no)]])
                worst = max(worst, hinf_dense(A.astype(complex), Bd_in.astype(complex), Cout.astype(complex)))
    return worst
