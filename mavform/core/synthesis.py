"""Gain synthesis for the law (26) and the observer (21): the printed Theorem 3 and a sound replacement.

Coordinates are those of :mod:`mavform.core.gains` (K acts on the normalised PPC signal y ≈ S² h). The derivation,
every interpretation of the printed LMI and the assumptions are in ``docs/synthesis.md``. Summary:

* :func:`printed_theorem3` builds the LMI (47) of Theorem 3 on the Section 5 data and lets Clarabel decide (infeasible).
* Tracking loop, per eigenvalue λ of (H + C) (K1 = K2 = K, diagonalisable H + C, common s for all followers):
  ż = (Λ − λ𝔓(K + WFM')S²) z + 𝔓w. With r = √|λ|, c = λ/|λ|, p' = r p and τ = r t the mode becomes
  A'(c, r, s) = [[0, I], [−c K_p s_p², −c r K_v s_v²]], affine in (Re c, Im c, r, s_p², s_v²) separately
  (multi-affine): an LMI with a Lyapunov matrix P(r) = P0 + r P1 (multi-convexity in r) common to all vertices
  of that box proves robust H∞ for every λ in the box, every time-varying s in the s-box and every F(t), FᵀF ≤ I
  (S-procedure, Lemma 1). K = [k_p I, k_v I] is searched over a small grid (the S² factor between K and the state
  prevents the usual Y = KQ linearisation); the LMI in (P0, P1, τ, γ²) is linear for fixed K.
* Observer: block-diagonal Lyapunov matrix diag(P1, P2), Y = P1 L, decay rate α, ΔL = WFM (full block, S-procedure)
  and the trigger error Ξ̃* under rule (23) (S-procedure multiplier σ).
* Everything is verified independently (eigenvalues continuous/ZOH, H∞ by frequency sweep) before it is returned.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import cvxpy as cp
import numpy as np
import scipy.linalg

from mavform.core.gains import LAMBDA, PFRAK, GainSet, observer_error_matrix
from mavform.errors import MavformError, SynthesisInfeasible

SOLVER = "CLARABEL"
I3, Z3 = np.eye(3), np.zeros((3, 3))
_EPS = 1e-7


class GraphAssumptionError(MavformError, ValueError):
    """The graph is outside what the decomposed synthesis covers (defective H + C, or Re λ ≤ 0)."""


def _solve(problem: cp.Problem) -> str:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            problem.solve(solver=SOLVER)
        except cp.error.SolverError:
            return "solver_error"
    return problem.status


def _solve_time(problem: cp.Problem) -> float:
    """The solver's own solve time (s), as Clarabel reports it (the core reads no clock)."""
    stats = getattr(problem, "solver_stats", None)
    value = getattr(stats, "solve_time", None) if stats is not None else None
    return float(value) if value is not None else 0.0


# ----------------------------------------------------------------------------------------------------------
# graph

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
    H = np.diag(Ca.sum(axis=1)) - Ca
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


# ----------------------------------------------------------------------------------------------------------
# the printed Theorem 3

def printed_theorem3(scn, rho: float = 0.4) -> dict:
    """Build the LMI (47) of Theorem 3 on the Section 5 data as printed and solve it with Clarabel.

    The matrix (47) is block diagonal, so it is ≺ 0 iff every diagonal block Ñ11 … Ñ77 is: each block is
    imposed as its own (≼ −εI) constraint. Interpretations where the print has no consistent dimensions are listed
    in docs/synthesis.md §1 (ω⁻¹ replaced by an independent variable, which only enlarges the feasible set).
    Returns {"status", "reason", "solve_time_s", "blocks"}.
    """
    gs = graph_spectrum(scn.adjacency, scn.pinning)
    n = scn.n_followers
    H, C = gs.H, gs.C
    In = np.eye(n)
    Lb = np.kron(In, LAMBDA)                      # Λ̄ (Ā in Theorems 1-3)
    Pb = np.kron(In, PFRAK)                       # 𝔓̄ (6N × 3N)
    G = np.array(scn_g_printed())
    Gb = np.kron(In, G)                           # Ḡ (3N × 6N)
    W1, M1 = scn.W, scn.M
    Pi = scn.pi_gain * np.eye(6 * n)
    ell = scn.funnel.decay_per_s * np.eye(6 * n)  # l ≥ σ: the funnel rate

    R1 = cp.Variable((6, 6), symmetric=True)
    R2 = cp.Variable((3, 3), symmetric=True)
    O1 = cp.Variable((6, 6))
    O2 = cp.Variable((6, 6))
    O3 = cp.Variable((6 * n, 6 * n))
    w1, w1inv, w2, w2inv = (cp.Variable(nonneg=True) for _ in range(4))   # ω and ω⁻¹ decoupled (relaxation)
    R1b = cp.kron(In, R1)
    R2b = cp.kron(In, R2)
    WL = ML = np.eye(6 * n)

    def I(k):
        return np.eye(k)

    def blk(first_row, diag):
        """Symmetric block matrix [[X, r2, r3…], [*, d2, 0…], …] from its first row and diagonal."""
        m = len(diag)
        rows = []
        for i in range(m):
            row = []
            for j in range(m):
                if i == 0:
                    row.append(first_row[j])
                elif j == 0:
                    row.append(first_row[i].T)
                elif i == j:
                    row.append(diag[i])
                else:
                    row.append(np.zeros((diag[i].shape[0], diag[j].shape[1])))
            rows.append(row)
        return cp.bmat(rows)

    N6, N3 = 6 * n, 3 * n
    CH_O = cp.kron(C, O1) + cp.kron(H, O2)
    X11 = R1b @ Lb + Lb.T @ R1b + I(N6)
    N11 = blk([X11, CH_O, cp.kron(C, R1 @ PFRAK @ W1), cp.kron(H, R1 @ PFRAK @ W1), R1b @ Lb, R1b @ ell, R1b,
               R1b @ Pb],
              [None, -I(N6), -I(N3), -I(N3), -I(N6), -I(N6), -0.5 * I(N6), -I(N3)])
    X22 = cp.kron(C, O1 + O1.T) + cp.kron(H, O2 + O2.T) + I(N6)
    N22 = blk([X22, cp.kron(C, R1 @ PFRAK @ W1), cp.kron(H, R1 @ PFRAK @ W1), np.kron(C, M1.T), np.kron(H, M1.T),
               R1b, R1b @ Pb],
              [None, -I(N3), -I(N3), -0.5 * I(N3), -0.5 * I(N3), -0.5 * I(N6), -I(N3)])
    AG = Lb + Pb @ Gb
    X33 = R1b @ AG + AG.T @ R1b + O3 + O3.T
    N33 = blk([X33, R1b @ WL, ML, R1b, O3, R1b @ WL, Gb.T, AG],
              [None, -w1inv * I(N6), -w1 * I(N6), -0.5 * I(N6), -I(N6), -w2inv * I(N6), -0.5 * I(N3), -I(N6)])
    GP = Gb @ Pb
    X44 = R2b @ GP + GP.T @ R2b
    N44 = blk([X44, Pb.T, R2b, R2b @ Gb], [None, -(1 / 3) * I(N6), -I(N3), -0.5 * I(N6)])
    N55 = blk([I(N6) - Pi, I(N6), ML.T], [None, -I(N6), -w2 * I(N6)])
    N66 = blk([-rho**2 * I(N3), I(N3)], [None, -I(N3)])
    N77 = blk([-rho**2 * I(N3), Pb.T], [None, -0.25 * I(N6)])
    blocks = {"N11": N11, "N22": N22, "N33": N33, "N44": N44, "N55": N55, "N66": N66, "N77": N77}
    cons = [R1 >> _EPS * np.eye(6), R2 >> _EPS * np.eye(3)]
    for b in blocks.values():
        cons.append((b + b.T) / 2 << -_EPS * np.eye(b.shape[0]))
    prob = cp.Problem(cp.Minimize(0), cons)
    status = _solve(prob)
    dt = _solve_time(prob)

    # block-wise certificates that need no solver (ERRATA 17)
    const = {
        "N66 = [[-rho^2 I, I], [I, -I]]": np.linalg.eigvalsh(np.block([[-rho**2 * I(N3), I(N3)],
                                                                        [I(N3), -I(N3)]])).max(),
        "N77 = [[-rho^2 I, Pbar^T], [Pbar, -I/4]]": np.linalg.eigvalsh(np.block([[-rho**2 * I(N3), Pb.T],
                                                                                 [Pb, -0.25 * I(N6)]])).max(),
        "N55 (1,1)-(2,2) = [[I - Pi, I], [I, -I]]": np.linalg.eigvalsh(np.block([[I(N6) - Pi, I(N6)],
                                                                                [I(N6), -I(N6)]])).max(),
        "N11[11] position-position block = 0 + I": 1.0,
    }
    reason = ("the block-diagonal LMI (47) needs every diagonal block negative definite, but constant blocks are "
              "indefinite for any decision variables: " +
              "; ".join(f"{k}: max eig {v:+.3f}" for k, v in const.items()) +
              f" (rho = {rho}); Clarabel status: {status}")
    return {"status": "infeasible" if status in ("infeasible", "infeasible_inaccurate") else status,
            "solver_status": status, "reason": reason, "solve_time_s": dt,
            "blocks": {k: float(v) for k, v in const.items()}}


def scn_g_printed() -> np.ndarray:
    from mavform.core.gains import G_PRINTED
    return G_PRINTED


# ----------------------------------------------------------------------------------------------------------
# tracking loop

@dataclass(frozen=True)
class TrackingProblem:
    """Data of the decomposed tracking LMI: spectrum box, perturbation in our coordinates, s-box."""

    r_lo: float
    r_hi: float
    cos_th: float
    sin_th: float
    W: np.ndarray        # 3 × q
    Mp: np.ndarray       # p × 6  (M' = M D∞⁻¹)
    s_lo: float = 1.0


def perturbation_in_y(scn) -> tuple[np.ndarray, np.ndarray]:
    """W and M' = M D∞⁻¹, D∞ = diag((M ρ∞,c)²): ΔK in the coordinates of y (gains.py)."""
    d_inf = (scn.funnel.M * scn.funnel.rho_inf) ** 2
    return np.asarray(scn.W, float), np.asarray(scn.M, float) / d_inf[None, :]


def _c_vertices(tp: TrackingProblem) -> list[complex]:
    """Vertices of a triangle containing the arc {e^{jφ}: |φ| ≤ θ_max} of c = λ/|λ|: (cos θ, ±sin θ) and the
    meeting point of the tangents at ±θ, 1/cos θ (one vertex for a real spectrum)."""
    if tp.sin_th == 0.0:
        return [1.0 + 0j]
    return [complex(tp.cos_th, -tp.sin_th), complex(tp.cos_th, tp.sin_th), complex(1.0 / tp.cos_th, 0.0)]


def _realify(X):
    """Complex n×n (numpy) → real 2n×2n [[Re, −Im], [Im, Re]]."""
    return np.block([[X.real, -X.imag], [X.imag, X.real]])


def _axis_blocks(W: np.ndarray, Mp: np.ndarray) -> list[tuple[float, float, float]] | None:
    """The tracking LMI split per axis when the perturbation acts per axis, else None.

    If W is 3 × 3 diagonal and row i of M' touches only p_i and v_i (Section 5: W = I₃, M' = [diag(m), 0]), every
    matrix of the LMI is per-axis diagonal; sign flips of one axis (of x, w, q and p together) leave the data and
    the uncertainty set {‖F‖ ≤ 1} invariant, so averaging any feasible P over them gives a feasible P that is
    block diagonal per axis: the 6-state LMI is then exactly the set of 2-state LMIs, one per axis, with common
    τ and γ (lossless). An axis whose (|w|, |m_p|, |m_v|) is dominated by another's (|w| smaller and (m_p, m_v) a
    shorter multiple) is implied by it and dropped. Returns the list of (w, m_p, m_v) per kept axis.
    """
    W, Mp = np.asarray(W, float), np.asarray(Mp, float)
    if W.shape != (3, 3) or Mp.shape != (3, 6) or not np.allclose(W, np.diag(np.diag(W))):
        return None
    mask = np.zeros((3, 6), bool)
    for i in range(3):
        mask[i, i] = mask[i, 3 + i] = True
    if not np.allclose(Mp[~mask], 0.0):
        return None
    axes = [(abs(float(W[i, i])), float(Mp[i, i]), float(Mp[i, 3 + i])) for i in range(3)]
    axes = [(w, mp * (1 if (mp, mv) >= (0, 0) else -1), mv * (1 if (mp, mv) >= (0, 0) else -1))
            for w, mp, mv in axes]

    def dominated(a, b):   # a implied by b
        wa, pa, va = a
        wb, pb, vb = b
        nb = math.hypot(pb, vb)
        if wa > wb + 1e-12:
            return False
        if nb == 0.0:
            return math.hypot(pa, va) == 0.0
        t = (pa * pb + va * vb) / nb**2
        return abs(t) <= 1 + 1e-12 and math.hypot(pa - t * pb, va - t * vb) <= 1e-12 * nb

    kept: list[tuple[float, float, float]] = []
    for i, a in enumerate(axes):
        if any(dominated(a, b) and (not dominated(b, a) or j < i) for j, b in enumerate(axes) if j != i):
            continue
        kept.append(a)
    return kept


class TrackingLMI:
    """The decomposed tracking LMI (docs/synthesis.md §2) compiled once, re-solved for each (kp, kv, s_hi, box).

    The vertex data enter as ``cp.Parameter``s (the realified A' and r·A' of each vertex, B_Δ, r·B_Δ, C_Δ, r and
    the output weight 1/r_lo²), so P(r)A' = P0 A' + P1 (rA') is parameter-affine and the problem is DPP: cvxpy
    canonicalises it once and each re-solve only refills the parameters. The structure (real or complex
    spectrum, the per-axis split of :func:`_axis_blocks`) is fixed at construction.
    """

    def __init__(self, cplx: bool, W: np.ndarray, Mp: np.ndarray, split: bool = True):
        self.cplx = cplx
        self.W, self.Mp = np.asarray(W, float), np.asarray(Mp, float)
        axes = _axis_blocks(self.W, self.Mp) if split else None
        if axes is None:     # one block: the full 6-state LMI
            self.blocks = [("full", 3, self.W, self.Mp)]
        else:                # one 2-state block per (non-dominated) axis
            self.blocks = [("axis", 1, np.array([[w]]), np.array([[mp, mv]])) for w, mp, mv in axes]
        self.n_c = 3 if cplx else 1
        f = 2 if cplx else 1
        self.tau = cp.Variable(nonneg=True)
        self.g2 = cp.Variable(nonneg=True)
        self.r_par = {k: cp.Parameter(nonneg=True, name=f"r{k}") for k in range(2)}
        self.cz = cp.Parameter(nonneg=True, name="inv_rlo2")
        self.params: list[tuple[tuple, dict]] = []      # (vertex key, {name: Parameter}) per block and vertex
        self.mc_params: list[tuple[tuple, cp.Parameter]] = []
        self.P = []
        cons = []
        for bi, (_, k, Wb, Mb) in enumerate(self.blocks):
            m = 2 * k * f
            P0 = cp.Variable((m, m), symmetric=True)
            P1 = cp.Variable((m, m), symmetric=True)
            self.P.append((P0, P1))
            nw, nq, npd = k * f, Wb.shape[1] * f, Mb.shape[0] * f
            Bw = self._R(np.vstack([np.zeros((k, k)), np.eye(k)]).astype(complex))
            for ci in range(self.n_c):
                for si in range(2):
                    A1 = cp.Parameter((m, m), name=f"A1_{bi}_{ci}_{si}")
                    self.mc_params.append(((bi, ci, si), A1))
                    X = P1 @ A1
                    cons.append((X + X.T) / 2 >> 0)                          # multi-convexity in r
            for ri in range(2):
                r = self.r_par[ri]
                cons.append(P0 + r * P1 >> _EPS * np.eye(m))
                for ci in range(self.n_c):
                    for spi in range(2):
                        for svi in range(2):
                            ps = {"A": cp.Parameter((m, m)), "rA": cp.Parameter((m, m)),
                                  "Bd": cp.Parameter((m, nq)), "rBd": cp.Parameter((m, nq)),
                                  "Cd": cp.Parameter((npd, m))}
                            self.params.append(((bi, ri, ci, spi, svi), ps))
                            PA = P0 @ ps["A"] + P1 @ ps["rA"]
                            PBw = P0 @ Bw + r * (P1 @ Bw)
                            PBd = P0 @ ps["Bd"] + P1 @ ps["rBd"]
                            Cz = self.cz * np.diag(([1.0] * k + [0.0] * k) * f) + np.diag(([0.0] * k + [1.0] * k) * f)
                            top = PA + PA.T + Cz
                            Mx = cp.bmat([
                                [top, PBw, PBd, self.tau * ps["Cd"].T],
                                [PBw.T, -self.g2 * np.eye(nw), np.zeros((nw, nq)), np.zeros((nw, npd))],
                                [PBd.T, np.zeros((nq, nw)), -self.tau * np.eye(nq), np.zeros((nq, npd))],
                                [self.tau * ps["Cd"], np.zeros((npd, nw)), np.zeros((npd, nq)),
                                 -self.tau * np.eye(npd)]])
                            cons.append((Mx + Mx.T) / 2 << -_EPS * np.eye(Mx.shape[0]))
        self.problem = cp.Problem(cp.Minimize(self.g2), cons)
        if not self.problem.is_dpp():      # a structural property of the construction, checked once
            raise AssertionError("tracking LMI is not DPP")

    def _R(self, X):
        X = np.asarray(X, dtype=complex)
        return _realify(X) if self.cplx else X.real

    def _block_mats(self, bi, c, r, kp, kv, sp, sv):
        _, k, Wb, Mb = self.blocks[bi]
        Ik, Zk = np.eye(k), np.zeros((k, k))
        A = np.block([[Zk, Ik], [-c * kp * sp**2 * Ik, -c * r * kv * sv**2 * Ik]])
        Bd = -c * np.vstack([np.zeros((k, Wb.shape[1])), Wb])
        Cd = np.hstack([Mb[:, :k] * sp**2, r * Mb[:, k:] * sv**2]).astype(complex)
        return self._R(A), self._R(Bd), self._R(Cd)

    def solve(self, kp: float, kv: float, s_hi: float, tp: "TrackingProblem") -> tuple[str, float | None, dict]:
        cvs = _c_vertices(tp)
        if (len(cvs) > 1) != self.cplx:
            raise ValueError("spectrum box does not match the compiled structure (real/complex)")
        rs = (tp.r_lo, tp.r_hi)
        svals = (tp.s_lo, s_hi)
        self.cz.value = 1.0 / tp.r_lo**2
        for ri in range(2):
            self.r_par[ri].value = rs[ri]
        for (bi, ci, si), A1 in self.mc_params:
            _, k, _, _ = self.blocks[bi]
            Ik, Zk = np.eye(k), np.zeros((k, k))
            A1.value = self._R(np.block([[Zk, Zk], [Zk, -cvs[ci] * kv * svals[si]**2 * Ik]]))
        for (bi, ri, ci, spi, svi), ps in self.params:
            r = rs[ri]
            A, Bd, Cd = self._block_mats(bi, cvs[ci], r, kp, kv, svals[spi], svals[svi])
            ps["A"].value, ps["rA"].value = A, r * A
            ps["Bd"].value, ps["rBd"].value = Bd, r * Bd
            ps["Cd"].value = Cd
        status = _solve(self.problem)
        dt = _solve_time(self.problem)
        if status not in ("optimal", "optimal_inaccurate") or self.g2.value is None:
            return status, None, {"solve_time_s": dt}
        gamma = float(np.sqrt(max(self.g2.value, 0.0))) / tp.r_lo
        return status, gamma, {"P0": [P0.value for P0, _ in self.P], "P1": [P1.value for _, P1 in self.P],
                               "tau": float(self.tau.value), "solve_time_s": dt,
                               "blocks": [b[0] for b in self.blocks]}


def tracking_lmi(kp: float, kv: float, s_hi: float, tp: TrackingProblem,
                 compiled: TrackingLMI | None = None) -> tuple[str, float | None, dict]:
    """Robust H∞ LMI of the decomposed tracking loop (docs/synthesis.md §2) for K = [kp I, kv I].

    Returns (status, gamma, certificate); gamma bounds ‖w → h‖∞ of every mode with λ in the spectrum box, for
    every time-varying s ∈ [s_lo, s_hi]² (s_p, s_v) and every F(t) with FᵀF ≤ I. Pass ``compiled`` (a
    :class:`TrackingLMI` of the same structure) to re-solve without recompiling.
    """
    if compiled is None:
        compiled = TrackingLMI(len(_c_vertices(tp)) > 1, tp.W, tp.Mp)
    return compiled.solve(kp, kv, s_hi, tp)


def tracking_lmi_full(kp: float, kv: float, s_hi: float, tp: TrackingProblem) -> tuple[str, float | None, dict]:
    """The same LMI with one full 6-state block (no per-axis split): the reference the split is tested against."""
    return TrackingLMI(len(_c_vertices(tp)) > 1, tp.W, tp.Mp, split=False).solve(kp, kv, s_hi, tp)


def _ad_bd(T: float):
    """ZOH of the double integrator per axis: x⁺ = Φx + Γu."""
    return np.array([[1.0, T], [0.0, 1.0]]), np.array([T * T / 2, T])


def mode_matrix(lam: complex, K: np.ndarray, sp: float, sv: float, dK: np.ndarray | None = None) -> np.ndarray:
    """Λ − λ𝔓(K + ΔK)S², 6×6 (complex if λ is)."""
    S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
    Kb = K if dK is None else K + dK
    return LAMBDA - lam * PFRAK @ Kb @ S2


def zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation via scipy.linalg.expm of the augmented matrix."""
    n, m = B.shape
    Mx = np.zeros((n + m, n + m), dtype=complex if np.iscomplexobj(A) or np.iscomplexobj(B) else float)
    Mx[:n, :n], Mx[:n, n:] = A, B
    E = scipy.linalg.expm(Mx * T)
    return E[:n, :n], E[:n, n:]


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
    Phi, Gam = zoh(LAMBDA, PFRAK, T)
    S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
    Ad = Phi - Gam @ (lam * Kb @ S2)
    return float(np.max(np.abs(np.linalg.eigvals(Ad))))


# ----------------------------------------------------------------------------------------------------------
# observer

def observer_lmi(g: float, alpha: float, eta: float, pi_gain: float, amp: float, L_fixed: np.ndarray | None = None):
    """Observer (21)-(22) with G = [0 | g I3]: L robust to ΔL = amp·F (FᵀF ≤ I), trigger error Ξ̃* with (23).

    V = Ξ̃ᵀP1Ξ̃ + ξ̃ᵀP2ξ̃, Y = P1 L; V̇ + 2αV + σ(ηΞ̃ᵀΠΞ̃ − Ξ̃*ᵀΠΞ̃*) + τ(|p|² − |q|²) < 0 with
    p = Ξ̃ + Ξ̃*, q = F p (docs/synthesis.md §3). Returns (status, L, G, solve_time_s).

    With ``L_fixed`` the same inequality is a *certificate* for a given L (Y = P1 L is then linear in P1).
    """
    G = np.hstack([np.zeros((3, 3)), g * I3])
    AG = LAMBDA + PFRAK @ G
    P1 = cp.Variable((6, 6), symmetric=True)
    P2 = cp.Variable((3, 3), symmetric=True)
    Y = cp.Variable((6, 6)) if L_fixed is None else P1 @ L_fixed
    sig = cp.Variable(nonneg=True)
    tau = cp.Variable(nonneg=True)
    t = cp.Variable()
    Pi = pi_gain * np.eye(6)
    A11 = P1 @ AG - Y
    A12 = P1 @ PFRAK - AG.T @ G.T @ P2
    A22 = -P2 @ G @ PFRAK
    He11 = A11 + A11.T + 2 * alpha * P1 + sig * eta * Pi + tau * np.eye(6)
    He22 = A22 + A22.T + 2 * alpha * P2
    Z = np.zeros
    Mx = cp.bmat([[He11, A12, -Y + tau * np.eye(6), -amp * P1],
                  [A12.T, He22, Z((3, 6)), Z((3, 6))],
                  [-Y.T + tau * np.eye(6), Z((6, 3)), tau * np.eye(6) - sig * Pi, Z((6, 6))],
                  [-amp * P1, Z((6, 3)), Z((6, 6)), -tau * np.eye(6)]])
    cons = [P1 >> np.eye(6), P2 >> 1e-6 * np.eye(3), (Mx + Mx.T) / 2 << -1e-6 * np.eye(21)]
    if L_fixed is None:
        cons.append(cp.norm(Y, 2) <= t)
        prob = cp.Problem(cp.Minimize(t), cons)
    else:
        prob = cp.Problem(cp.Minimize(0), cons)
    status = _solve(prob)
    if status not in ("optimal", "optimal_inaccurate") or P1.value is None:
        return status, None, G, _solve_time(prob)
    L = L_fixed if L_fixed is not None else np.linalg.solve(P1.value, Y.value)
    return status, L, G, _solve_time(prob)


def certify_observer(L: np.ndarray, G: np.ndarray, alpha: float, eta: float, pi_gain: float, amp: float
                     ) -> tuple[str, float]:
    """Certificate for a *given* observer gain: a full 9 × 9 Lyapunov matrix for the error system (22).

    x = [Ξ̃; ξ̃], e = Ξ̃* the trigger error, p = Cx + e (C = [I₆ 0]) and q = F p with ‖F‖ ≤ 1 the gain perturbation
    ΔL = amp·F: ẋ = A_L x − E L e − amp E q (E = [I₆; 0], A_L of :func:`~mavform.core.gains.observer_error_matrix`).
    Find P ≻ I, σ, τ ≥ 0 with V̇ + 2αV + σ(η xᵀCᵀΠCx − eᵀΠe) + τ(‖p‖² − ‖q‖²) < 0 for all (x, e, q):
    the decay rate α holds for every admissible perturbation and every trigger error allowed by (23).
    Linear in (P, σ, τ) for fixed L and α. Returns (status, solve_time_s).
    """
    A = observer_error_matrix(L, G)
    E = np.vstack([np.eye(6), np.zeros((3, 6))])
    C = np.hstack([np.eye(6), np.zeros((6, 3))])
    Pi = pi_gain * np.eye(6)
    P = cp.Variable((9, 9), symmetric=True)
    sig = cp.Variable(nonneg=True)
    tau = cp.Variable(nonneg=True)
    m11 = P @ A + A.T @ P + 2 * alpha * P + sig * eta * (C.T @ Pi @ C) + tau * (C.T @ C)
    m12 = -P @ E @ L + tau * C.T
    m13 = -amp * (P @ E)
    Mx = cp.bmat([[m11, m12, m13],
                  [m12.T, tau * np.eye(6) - sig * Pi, np.zeros((6, 6))],
                  [m13.T, np.zeros((6, 6)), -tau * np.eye(6)]])
    prob = cp.Problem(cp.Minimize(0), [P >> np.eye(9), (Mx + Mx.T) / 2 << -1e-7 * np.eye(21)])
    return _solve(prob), _solve_time(prob)


class ObserverPolytopeCertificate:
    """Less conservative certificate for a *given* observer gain: ΔL = δ(t)·amp·I₆, |δ| ≤ 1 (repeated scalar).

    The Section 5 perturbation is ΔL = sin(t)·I₆: a repeated real scalar, not a full block F. The error system
    ẋ = A(δ)x − E(L + δ amp I)e is affine in δ, so a common P ≻ I at the two vertices δ = ±1 proves the decay
    rate α for every δ(t) ∈ [−1, 1] varying arbitrarily fast (polytopic quadratic stability; it needs no
    multiplier at all, and is never more conservative than a D-scaling with D ≻ 0 commuting with δI). The trigger
    error e = Ξ̃* of (23) enters through σ(η‖Π^½Ξ̃‖² − ‖Π^½e‖²) ≥ 0 with one scalar σ: (23) bounds the norm of
    the whole 6-vector, so e may put all its energy in one axis and a per-axis multiplier would not be valid.
    η is a ``cp.Parameter`` (DPP), so :meth:`max_eta` bisects without recompiling.
    """

    def __init__(self, L: np.ndarray, G: np.ndarray, alpha: float, pi_gain: float, amp: float):
        E = np.vstack([np.eye(6), np.zeros((3, 6))])
        C = np.hstack([np.eye(6), np.zeros((6, 3))])
        Pi = pi_gain * np.eye(6)
        self.eta = cp.Parameter(nonneg=True)
        P = cp.Variable((9, 9), symmetric=True)
        sig = cp.Variable(nonneg=True)
        cons = [P >> np.eye(9)]
        for d in (-1.0, 1.0):
            Ld = L + d * amp * np.eye(6)
            A = observer_error_matrix(Ld, G)
            m11 = P @ A + A.T @ P + 2 * alpha * P + (sig * self.eta) * (C.T @ Pi @ C)
            m12 = -P @ E @ Ld
            Mx = cp.bmat([[m11, m12], [m12.T, -sig * Pi]])
            cons.append((Mx + Mx.T) / 2 << -1e-7 * np.eye(15))
        self.problem = cp.Problem(cp.Minimize(0), cons)
        self.solve_time_s = 0.0

    def status(self, eta: float) -> str:
        self.eta.value = eta
        st = _solve(self.problem)
        self.solve_time_s += _solve_time(self.problem)
        return st

    def max_eta(self, eta_hi: float, steps: int = 5) -> float:
        """Largest η in [0, eta_hi) (bisection, ``steps`` solves) with a certificate, given one at η = 0 and none
        at eta_hi (the caller has checked both)."""
        lo, hi = 0.0, eta_hi
        for _ in range(steps):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if self.status(mid) == "optimal" else (lo, mid)
        return lo


def trigger_loop_gain(L: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    """‖e → Ξ̃‖∞ of the error system (22), e the trigger error (frequency sweep), and the peak frequency.

    Necessary condition for *any* certificate that uses only the sector bound of (23), ‖e‖² ≤ η‖Ξ̃‖² (Π = πI):
    η‖e → Ξ̃‖∞² < 1 (small-gain theorem; the bound admits an LTI e = ΔΞ̃ with ‖Δ‖ ≤ √η, and one of norm
    1/‖e → Ξ̃‖∞ destabilises).
    """
    A = observer_error_matrix(L, G)
    E = np.vstack([np.eye(6), np.zeros((3, 6))])
    C = np.hstack([np.eye(6), np.zeros((6, 3))])
    B = -E @ L
    w = np.concatenate([[0.0], np.logspace(-3, 3, 600)])
    X = np.linalg.solve(1j * w[:, None, None] * np.eye(9)[None] - A[None], np.broadcast_to(B, (len(w),) + B.shape))
    s = np.linalg.svd(C[None] @ X, compute_uv=False)[:, 0]
    i = int(np.argmax(s))
    return float(s[i]), float(w[i])


def observer_slowest_tau(L, G, amp, n_random=20, seed=0) -> float:
    """Slowest time constant −1/max Re eig of (22) over ΔL ∈ {±amp I, random ‖F‖ ≤ 1} (Ξ̃* = 0)."""
    rng = np.random.default_rng(seed)
    Fs = [np.eye(6), -np.eye(6), np.zeros((6, 6))]
    for _ in range(n_random):
        F = rng.standard_normal((6, 6))
        Fs.append(F / np.linalg.norm(F, 2) * rng.uniform(0, 1))
    worst = -np.inf
    for F in Fs:
        worst = max(worst, float(np.max(np.linalg.eigvals(observer_error_matrix(L + amp * F, G)).real)))
    return math.inf if worst >= 0 else -1.0 / worst


# ----------------------------------------------------------------------------------------------------------
# independent verification (no LMI involved)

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


def hinf_axis_network(Lg: np.ndarray, a: float, b: float, schur: np.ndarray | None = None) -> float:
    """‖w → (p, v)‖∞ of one axis of the whole network p̈ = −Lg(a p + b ṗ) + w, by a frequency sweep.

    σ_max(G(jω)) = √(1 + ω²) / σ_min(M(ω)), M(ω) = Lg(a + jωb) − ω²I. The eigenvector matrix of Lg (which the
    LMI's modal argument uses) is not used: with the complex Schur form Lg = U T Uᴴ (unitary, so singular values
    are unchanged; pass it as ``schur`` = T to reuse it) M(ω) = (a + jωb) U (T − μI) Uᴴ, μ = ω²/(a + jωb).
    On the grid (161 log-spaced points + ω = 0) the result is the exact maximum a plain sweep gives, but an SVD
    is taken only where a rigorous upper bound could still beat the best value so far: ‖(T − μI)⁻¹‖_F ≥
    ‖(T − μI)⁻¹‖₂ and, at high frequency, σ_min(M) ≥ ω² − ‖Lg‖₂|a + jωb|. The peak is then refined by a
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

    def sweep(w, best):
        w = np.asarray(w, float)
        vals = np.full(w.shape, -np.inf)
        ap = a + 1j * w * b
        gap = w**2 - lg_norm * np.abs(ap)
        with np.errstate(divide="ignore", invalid="ignore"):
            ub = np.where(gap > 0, np.sqrt(1 + w**2) / gap, np.inf)
        live = np.flatnonzero(ub > best)
        if live.size:
            fro = np.sqrt(1 + w[live]**2) / np.abs(ap[live]) * _resolvent_fro(T, w[live]**2 / ap[live])
            ub[live] = np.minimum(ub[live], fro)
        for i in np.argsort(-ub):
            if not ub[i] > best:
                break
            vals[i] = exact(w[i:i + 1])[0]
            best = max(best, vals[i])
        return vals, best

    w = _freqs()
    best = float(exact(np.array([0.0]))[0])
    vals, best = sweep(w, best)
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


def verify_tracking(gs: GraphSpectrum, K: np.ndarray, s_range, W, Mp, T: float, n_grid: int = 5,
                    n_random: int = 6, seed: int = 0) -> dict:
    """Eigenvalues (continuous and ZOH at T) over an s-grid × F ∈ {±I, 0, random}, and the network H∞ norm.

    Small fleets (N ≤ 12) are checked on the full 6N-state network; larger ones per eigenvalue of H + C (exact:
    the network matrix is block-triangular in a Schur basis of H + C, so its spectrum is the union of the modes').
    """
    rng = np.random.default_rng(seed)
    lo, hi = s_range
    grid = np.linspace(lo, hi, n_grid)
    Fs = [np.eye(W.shape[1], Mp.shape[0]), -np.eye(W.shape[1], Mp.shape[0]), np.zeros((W.shape[1], Mp.shape[0]))]
    Fs += _random_F(rng, W.shape[1], Mp.shape[0], n_random)
    n = gs.H.shape[0]
    Lg = gs.H + gs.C
    dense = n <= 12
    Phi, Gam = zoh(LAMBDA, PFRAK, T)
    # every (F, s_p, s_v) case in one batch of eigenvalue problems
    KS = np.array([(K + W @ F @ Mp) @ np.diag([sp**2] * 3 + [sv**2] * 3) for F in Fs for sp in grid for sv in grid])
    if dense:
        In = np.eye(n)
        Ac = np.kron(In, LAMBDA)[None] - np.array([np.kron(Lg, PFRAK @ X) for X in KS])
        Ad = np.kron(In, Phi)[None] - np.array([np.kron(Lg, Gam @ X) for X in KS])
    else:
        lam = gs.eigenvalues[None, :, None, None]
        Ac = (LAMBDA[None, None] - lam * np.einsum("ij,cjk->cik", PFRAK, KS)[:, None]).reshape(-1, 6, 6)
        Ad = (Phi[None, None] - lam * np.einsum("ij,cjk->cik", Gam, KS)[:, None]).reshape(-1, 6, 6)
    max_re = float(np.max(np.linalg.eigvals(Ac).real))
    max_rad = float(np.max(np.abs(np.linalg.eigvals(Ad))))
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
        schur = scipy.linalg.schur(Lg.astype(complex), output="complex")[0]
        for sp, sv, m in cases:
            hinf = max(hinf, hinf_axis_network(Lg, (kp + m) * sp**2, kv * sv**2, schur=schur))
    hinf_random = 0.0
    for F in Fs[3:]:
        Kb = K + W @ F @ Mp
        for sp in (lo, hi):
            for sv in (lo, hi):
                S2 = np.diag([sp**2] * 3 + [sv**2] * 3)
                if dense:
                    A = np.kron(np.eye(n), LAMBDA) - np.kron(Lg, PFRAK @ Kb @ S2)
                    hinf_random = max(hinf_random, hinf_dense(A, np.kron(np.eye(n), PFRAK), np.eye(6 * n)))
                else:
                    for lam in _extreme_modes(gs.eigenvalues):
                        A = mode_matrix(lam, K, sp, sv, W @ F @ Mp)
                        hinf_random = max(hinf_random, hinf_dense(A, PFRAK.astype(complex), np.eye(6)))
    return {"max_re_continuous": max_re, "max_radius_discrete": max_rad, "hinf_network": hinf,
            "hinf_random_F": hinf_random, "n_grid": n_grid, "n_random_F": n_random,
            "full_network": dense}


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


# ----------------------------------------------------------------------------------------------------------
# the synthesis

S_HI_CANDIDATES = (3.0, 2.5, 2.25, 2.0, 1.875, 1.75, 1.625, 1.5, 1.375, 1.25, 1.125, 1.0)
GAIN_MARGIN = 1.25      # the sampled loop must stay stable for s² up to GAIN_MARGIN · s_hi²


def _sampled_radius_batch(lams, kp, kv, s_lo, s_hi, Mp_diag_pert, T, gain_margin, n=6) -> float:
    grid = np.linspace(s_lo, s_hi * math.sqrt(gain_margin), n)
    sp, sv, lam, m = np.meshgrid(grid, grid, np.asarray(lams), Mp_diag_pert, indexing="ij")
    sp, sv, lam, m = (x.ravel() for x in (sp, sv, lam, m))
    a = lam * (kp + m) * sp**2
    b = lam * kv * sv**2
    Ad = np.empty(sp.shape + (2, 2), dtype=complex)
    Ad[:, 0, 0] = 1 - T * T / 2 * a
    Ad[:, 0, 1] = T - T * T / 2 * b
    Ad[:, 1, 0] = -T * a
    Ad[:, 1, 1] = 1 - T * b
    return _max_abs_eig2(Ad)


def _max_abs_eig2(A: np.ndarray) -> float:
    """max |eig| over a batch of 2 × 2 matrices, in closed form (λ = tr/2 ± √(tr²/4 − det))."""
    tr = A[:, 0, 0] + A[:, 1, 1]
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    disc = np.sqrt(tr * tr / 4 - det + 0j)
    return float(max(np.max(np.abs(tr / 2 + disc)), np.max(np.abs(tr / 2 - disc))))


def design_tracking(gs: GraphSpectrum, W, Mp, T: float, rho_target: float = 0.4, s_lo: float = 1.0) -> dict:
    """Search K = [kp I, kv I] and the widest s_hi: sampled-data check first (cheap), then the robust LMI."""
    r_lo, r_hi, cth, sth = gs.box()
    tp = TrackingProblem(r_lo, r_hi, cth, sth, W, Mp, s_lo)
    lam_abs_max, lam_abs_min = float(np.abs(gs.eigenvalues).max()), float(np.abs(gs.eigenvalues).min())
    diag = _diag_perturbations(W, Mp)
    kv_list = [beta / (lam_abs_max * T) for beta in (0.36, 0.45, 0.54, 0.72)]
    pairs = [(round(kv * f, 3), round(kv, 3)) for kv in kv_list for f in (1.0, 1.5, 2.0, 3.0)]
    perf = [pr for pr in pairs if lam_abs_min * pr[0] >= 3.0]
    pairs = perf or pairs
    t_solve, n_solves, tried = 0.0, 0, []
    lmi = TrackingLMI(len(_c_vertices(tp)) > 1, W, Mp)       # compiled once, re-solved per candidate (DPP)
    for s_hi in S_HI_CANDIDATES:
        if s_hi < s_lo:
            continue
        ok = []
        for kp, kv in pairs:
            if diag is not None:
                rad = _sampled_radius_batch(gs.eigenvalues, kp, kv, s_lo, s_hi, diag, T, GAIN_MARGIN)
                passed = rad < 1.0
            else:
                passed, rad = sampled_ok(gs.eigenvalues, kp, kv, s_lo, s_hi, W, Mp, T, GAIN_MARGIN)
            if passed:
                ok.append((kp, kv, rad))
        if not ok:
            continue
        ok.sort(key=lambda x: (-x[1], -x[0]))              # strongest damping first
        kp, kv, rad = ok[0]
        status, gamma, cert = lmi.solve(kp, kv, s_hi, tp)
        t_solve += cert["solve_time_s"]
        n_solves += 1
        tried.append((s_hi, kp, kv, status, gamma))
        if gamma is None:
            continue
        results = [(kp, kv, rad, gamma)]
        gentle = [x for x in ok[1:] if x[1] == kv][:2]      # same damping, softer position gain
        for kp2, kv2, rad2 in gentle:
            st2, g2, cert2 = lmi.solve(kp2, kv2, s_hi, tp)
            t_solve += cert2["solve_time_s"]
            n_solves += 1
            tried.append((s_hi, kp2, kv2, st2, g2))
            if g2 is not None:
                results.append((kp2, kv2, rad2, g2))
        g_min = min(r[3] for r in results)
        good = [r for r in results if r[3] <= max(rho_target, 1.2 * g_min)]
        kp, kv, rad, gamma = min(good, key=lambda r: (r[1], r[0]))
        return {"kp": kp, "kv": kv, "s_hi": s_hi, "gamma_mode": gamma, "sampled_radius_margin": rad,
                "lmi_solve_time_s": t_solve, "lmi_solves": n_solves, "tried": tried,
                "box": {"r_lo": r_lo, "r_hi": r_hi, "cos_theta": cth, "sin_theta": sth}}
    raise SynthesisInfeasible("infeasible", f"no K = [kp I, kv I] on the grid passes both the sampled-data check "
                              f"at T = {T} s and the robust LMI for any s_hi >= {s_lo}; tried {tried[-4:]}")


#: per-axis error poles of the structured observer (rad/s): fast enough to follow Section 5's faults to 10 %
OBSERVER_POLE = 15.0
#: decay rate the observer certificates prove (s⁻¹): τ ≤ 1 s, the acceptance bound
CERT_ALPHA = 1.0


def design_observer(scn, alpha: float = 1.5) -> dict:
    """The observer gains: a structured pole placement (used), an LMI design (certified, kept for comparison).

    Two requirements pull apart (docs/synthesis.md §3):

    * the estimate has to follow faults varying at 0.5-0.8 rad/s to 10 %: the error of a triple pole at −p to a
      signal at ω is ≈ 3ω/p, so p ≈ 15 rad/s;
    * the relative trigger (23) fires whenever ‖Ξ* − Ξ‖² > η‖Ξ − Ξ̂‖²: the tighter the observer holds Ξ̂ to Ξ,
      the more often it fires (with the model-propagated hold, about once per T·l_vv/√η samples).

    The LMI (block-diagonal Lyapunov matrix, Y = P1 L, decay α, robust to ΔL, the trigger error as S-procedure
    input) certifies only designs that either converge slowly (α = 1.5: τ = 0.18 s, the estimate error on the
    time-varying fault of Section 5 is 16 %) or, when fast, have a large direct velocity gain and fire at every
    allowed instant (50 % of the samples). The structured gain of :func:`~mavform.core.gains.hand_observer`
    (poles at −15, G = [0 | 15 I₃]) meets both acceptance figures (estimate ≤ 7 %, ≈ 20 % of samples) and is
    verified independently (Hurwitz at ΔL = ±I and for random ‖F‖ ≤ 1, slowest τ); it is used. The full 9 × 9
    Lyapunov certificate with the trigger error (:func:`certify_observer`) is attempted and its status reported:
    at η = 0.5 it fails for this gain — the honest limit of the S-procedure bound on (23).
    """
    from mavform.core.gains import hand_observer

    t_solve = 0.0
    L, G = hand_observer(OBSERVER_POLE, OBSERVER_POLE)
    tau_s = observer_slowest_tau(L, G, scn.observer_perturbation)
    if not tau_s < 1.0:
        raise SynthesisInfeasible("verification_failed", f"structured observer: slowest τ = {tau_s:.3g} s")
    cert_status, dt = certify_observer(L, G, 1.0, scn.eta, scn.pi_gain, scn.observer_perturbation)
    t_solve += dt
    # the less conservative certificate: ΔL = δ(t)·I₆ as a polytope, the trigger error with its sector bound
    gain, w_peak = trigger_loop_gain(L, G)
    eta_sg = 1.0 / gain**2                     # no sector-based certificate can exist beyond this η
    poly = ObserverPolytopeCertificate(L, G, CERT_ALPHA, scn.pi_gain, scn.observer_perturbation)
    poly_no_trigger = poly.status(0.0)
    poly_eta = poly.status(scn.eta)
    if poly_eta == "optimal":
        eta_cert = scn.eta
    elif poly_no_trigger == "optimal":
        eta_cert = poly.max_eta(min(eta_sg, scn.eta))     # certified on [0, eta_cert]
    else:
        eta_cert = 0.0
    t_solve += poly.solve_time_s
    lmi = design_observer_lmi(scn, alpha)
    t_solve += lmi["lmi_solve_time_s"]
    certificate = {
        "full_block_with_trigger": cert_status,
        "repeated_scalar": {"alpha": CERT_ALPHA, "without_trigger": poly_no_trigger, "at_eta": poly_eta,
                            "eta": scn.eta, "eta_certified": eta_cert},
        "trigger_loop_gain": gain, "trigger_loop_gain_at_radps": w_peak, "eta_small_gain_limit": eta_sg,
    }
    return {"L": L, "G": G, "alpha": None, "g": OBSERVER_POLE, "slowest_tau_s": tau_s, "design": "pole placement",
            "pole": OBSERVER_POLE, "lmi_certificate_with_trigger": cert_status, "certificate": certificate,
            "lmi_solve_time_s": t_solve,
            "lmi_design": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in lmi.items()}}


def design_observer_lmi(scn, alpha: float = 1.5) -> dict:
    """L and G = [0 | g I3] from the observer LMI with decay rate alpha (τ < 1/alpha), robust to ΔL and the
    trigger error (selectable as ``control.observer_G = "lmi"``)."""
    tried = []
    t_solve = 0.0
    for a in (alpha, 1.25, 1.0):
        for g in (4.0, 2.0, 6.0, 3.0):
            status, L, G, dt = observer_lmi(g, a, scn.eta, scn.pi_gain, scn.observer_perturbation)
            t_solve += dt
            tried.append((a, g, status))
            if L is None:
                continue
            tau_s = observer_slowest_tau(L, G, scn.observer_perturbation)
            if tau_s < 1.0:
                return {"L": L, "G": G, "alpha": a, "g": g, "slowest_tau_s": tau_s, "lmi_solve_time_s": t_solve,
                        "tried": tried}
    raise SynthesisInfeasible("infeasible", f"observer LMI: no (alpha, g) gave a verified slowest τ < 1 s: {tried}")


def synthesize_for_scenario(scn, *, rho_target: float = 0.4, printed: bool | None = None) -> GainSet:
    """Sound synthesis of K1 = K2, L, G for ``scn``, verified before it is returned (docs/synthesis.md).

    Raises :class:`GraphAssumptionError` for graphs outside the assumptions and :class:`SynthesisInfeasible`
    (with the solver status) when no certified design exists or a verification fails.
    """
    gs = graph_spectrum(scn.adjacency, scn.pinning)
    W, Mp = perturbation_in_y(scn)
    T = scn.dt_s
    s_lo = 1.0
    trk = design_tracking(gs, W, Mp, T, rho_target, s_lo)
    K = np.hstack([trk["kp"] * I3, trk["kv"] * I3])
    s_range = (s_lo, trk["s_hi"])
    obs = design_observer(scn)
    ver = verify_tracking(gs, K, s_range, W, Mp, T)
    if not ver["max_re_continuous"] < 0:
        raise SynthesisInfeasible("verification_failed", f"continuous tracking loop not Hurwitz: {ver}")
    if not ver["max_radius_discrete"] < 1:
        raise SynthesisInfeasible("verification_failed", f"sampled tracking loop unstable at T = {T}: {ver}")
    gamma = trk["gamma_mode"]
    verified = max(ver["hinf_network"], ver["hinf_random_F"])
    # network-level guarantee of the modal LMI: κ(V)·γ (V not unitary for a non-normal H + C)
    rho = gamma if verified <= gamma * (1 + 1e-6) else gamma * gs.kappa
    if verified > rho * (1 + 1e-6):
        raise SynthesisInfeasible("verification_failed",
                                  f"frequency-sweep H∞ {verified:.4g} exceeds the LMI level {rho:.4g}")
    rho_comp = composite_index(gs, K, obs["L"], obs["G"], s_range)
    if printed is None:
        printed = scn.n_followers <= 8
    if printed:
        pt = printed_theorem3(scn)
    else:
        pt = {"status": "not_solved", "reason": f"N = {scn.n_followers}: the printed LMI (47) grows with N; its "
              "constant blocks N66, N77 are indefinite for every N (see docs/synthesis.md §1)"}
    solve_time = trk["lmi_solve_time_s"] + obs["lmi_solve_time_s"]
    extra = {
        "H": gs.H.tolist(), "C": np.diag(gs.C).tolist(), "W": np.asarray(scn.W).tolist(),
        "M": np.asarray(scn.M).tolist(), "M_prime": Mp.tolist(),
        "printed_theorem3": {"status": pt["status"], "reason": pt["reason"]},
        "spectrum": [[float(z.real), float(z.imag)] for z in gs.eigenvalues], "kappa_V": gs.kappa,
        "rho_mode": gamma, "rho_network_bound": gamma * gs.kappa,
        "tracking": {"kp": trk["kp"], "kv": trk["kv"], "lmi_solves": trk["lmi_solves"],
                     "gain_margin_checked": GAIN_MARGIN, "sampled_radius_with_margin": trk["sampled_radius_margin"],
                     "spectrum_box": trk["box"]},
        "observer": {"alpha": obs["alpha"], "g": obs["g"], "slowest_tau_s": obs["slowest_tau_s"],
                     "design": obs["design"], "pole": obs["pole"],
                     "lmi_certificate_with_trigger": obs["lmi_certificate_with_trigger"],
                     "certificate": obs["certificate"],
                     "lmi_design": obs["lmi_design"],
                     "eta": scn.eta, "amplitude": scn.observer_perturbation},
        "verification": ver, "sample_period_s": T,
    }
    return GainSet(K, K.copy(), obs["L"], obs["G"], s_range, "synthesized", rho=rho, verified_hinf=verified,
                   rho_composite=rho_comp, solver=SOLVER, status="optimal", solve_time_s=solve_time, extra=extra)


def write_gains_json(gains: GainSet, path) -> None:
    """gains.json (DESIGN §9)."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, (np.floating, np.integer, np.bool_)):
            return x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x
    Path(path).write_text(json.dumps(clean(gains.to_json()), indent=2) + "\n")


def format_report(gains: GainSet) -> str:
    """Human-readable summary for the CLI."""
    e = gains.extra
    with np.printoptions(precision=3, suppress=True):         # local: no global print state is changed
        matrices = [f"K1 = K2 =\n{gains.K1}", f"L =\n{gains.L}", f"G =\n{gains.G}"]
    lines = [f"synthesis ({gains.solver}, {gains.status}) in {gains.solve_time_s:.3f} s of LMI solves",
             *matrices,
             f"s_range = [{gains.s_range[0]:.3g}, {gains.s_range[1]:.3g}] (PPC factor; barrier cap g(r_cap) = "
             f"{gains.s_range[1]**2:.3g})",
             f"rho (tracking, LMI) = {gains.rho:.4g}   verified H-inf = {gains.verified_hinf:.4g}   "
             f"rho_composite (index (32)) = {gains.rho_composite:.4g} (>= 1, ERRATA 18)"]
    if e:
        v = e.get("verification", {})
        lines.append(f"verification: max Re eig = {v.get('max_re_continuous', float('nan')):.4g}, "
                     f"ZOH spectral radius = {v.get('max_radius_discrete', float('nan')):.5f} at T = "
                     f"{e.get('sample_period_s')} s; observer slowest tau = "
                     f"{e.get('observer', {}).get('slowest_tau_s', float('nan')):.3f} s")
        obs = e.get("observer", {})
        lmi = obs.get("lmi_design", {})
        lines.append(f"observer: {obs.get('design')} (poles at -{obs.get('pole')}); LMI certificate with the "
                     f"trigger error: {obs.get('lmi_certificate_with_trigger')}; LMI design for comparison: "
                     f"alpha = {lmi.get('alpha')}, g = {lmi.get('g')}, slowest tau = "
                     f"{lmi.get('slowest_tau_s', float('nan')):.3f} s (control.observer_G = \"lmi\")")
        cert = obs.get("certificate", {})
        rs = cert.get("repeated_scalar", {})
        if rs:
            lines.append(f"observer certificate (dL = delta(t) I6, decay {rs.get('alpha')}/s): without trigger "
                         f"{rs.get('without_trigger')}; with rule (23) at eta = {rs.get('eta')}: {rs.get('at_eta')} "
                         f"(certified for eta <= {rs.get('eta_certified', 0.0):.4f}; small-gain limit "
                         f"{cert.get('eta_small_gain_limit', float('nan')):.4f}, ||e -> Xi~||inf = "
                         f"{cert.get('trigger_loop_gain', float('nan')):.3g})")
        lines.append(f"printed Theorem 3: {e.get('printed_theorem3', {}).get('status')}")
    return "\n".join(lines)
