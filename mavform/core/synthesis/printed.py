"""The LMI (47) of Theorem 3 as printed, on the Section 5 data: a diagnostic re-proof of its infeasibility.

Nothing the gains depend on comes from here (docs/synthesis.md §1): the driver runs it only on request
(``synthesize_for_scenario(scn, printed=True)``) and records a failure of it as ``status = "error"`` instead of
raising. Clarabel decides (47) up to :data:`PRINTED_SOLVE_MAX_N` followers (3 s at N = 4; the LMI has a 6N × 6N
variable and O(N²) rows: 20 s at N = 8, 150 s at N = 12); beyond, the verdict rests on the constant blocks alone,
which prove infeasibility for any decision variables and any N without a solver (ERRATA 17).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from mavform.core.model import G_PRINTED, LAMBDA, PFRAK
from mavform.core.synthesis.solver import _EPS, GROWING_LMI_SETTINGS, _solve, _solve_time
from mavform.core.synthesis.spectrum import graph_spectrum

#: largest fleet on which :func:`printed_theorem3` has Clarabel solve (47) (the Section 5 size)
PRINTED_SOLVE_MAX_N = 4


@dataclass(frozen=True)
class PrintedTheorem3:
    """Outcome of the printed LMI (47): ``status`` ("infeasible", another solver status, "not_solved" or
    "error"), a one-paragraph ``reason``, and when it was solved the raw solver status, the solver's time (s)
    and the max eigenvalue of each constant block that certifies infeasibility without a solver (ERRATA 17)."""

    status: str
    reason: str
    solver_status: str | None = None
    solve_time_s: float | None = None
    blocks: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        """The ``printed_theorem3`` entry of gains.json (DESIGN §9)."""
        return {"status": self.status, "reason": self.reason}


def _constant_blocks(n: int, rho: float, pi_gain: float) -> dict[str, float]:
    """Max eigenvalue of each constant block of (47) (or constant principal submatrix): > 0 means (47) ≺ 0 is
    infeasible whatever the decision variables (ERRATA 17)."""
    I = np.eye
    Pb = np.kron(I(n), PFRAK)
    N3, N6 = 3 * n, 6 * n
    Pi = pi_gain * I(N6)
    return {
        "N66 = [[-rho^2 I, I], [I, -I]]": float(np.linalg.eigvalsh(np.block([[-rho**2 * I(N3), I(N3)],
                                                                              [I(N3), -I(N3)]])).max()),
        "N77 = [[-rho^2 I, Pbar^T], [Pbar, -I/4]]": float(np.linalg.eigvalsh(np.block([[-rho**2 * I(N3), Pb.T],
                                                                                       [Pb, -0.25 * I(N6)]])).max()),
        "N55 (1,1)-(2,2) = [[I - Pi, I], [I, -I]]": float(np.linalg.eigvalsh(np.block([[I(N6) - Pi, I(N6)],
                                                                                      [I(N6), -I(N6)]])).max()),
        "N11[11] position-position block = 0 + I": 1.0,
    }


def printed_theorem3(scn, rho: float = 0.4, *, solve_max_n: int = PRINTED_SOLVE_MAX_N) -> PrintedTheorem3:
    """Build the LMI (47) of Theorem 3 on the Section 5 data as printed and solve it with Clarabel.

    For more than ``solve_max_n`` followers no solver runs: the constant blocks decide (status "infeasible",
    ``solver_status`` None).

    The matrix (47) is block diagonal, so it is ≺ 0 iff every diagonal block Ñ11 … Ñ77 is: each block is
    imposed as its own (≼ −εI) constraint. Interpretations where the print has no consistent dimensions are listed
    in docs/synthesis.md §1 (ω⁻¹ replaced by an independent variable, which only enlarges the feasible set).
    """
    gs = graph_spectrum(scn.adjacency, scn.pinning)
    n = scn.n_followers
    const = _constant_blocks(n, rho, scn.pi_gain)
    certificate = "; ".join(f"{k}: max eig {v:+.3f}" for k, v in const.items())
    if n > solve_max_n:
        return PrintedTheorem3("infeasible", "the block-diagonal LMI (47) needs every diagonal block negative "
                               f"definite, but constant blocks are indefinite for any decision variables: {certificate}"
                               f" (rho = {rho}); not given to a solver (N = {n} > {solve_max_n}: (47) has a 6N × 6N "
                               "variable and O(N²) rows)", blocks=const)
    H, C = gs.H, gs.C
    In = np.eye(n)
    Lb = np.kron(In, LAMBDA)                      # Λ̄ (Ā in Theorems 1-3)
    Pb = np.kron(In, PFRAK)                       # 𝔓̄ (6N × 3N)
    G = np.array(G_PRINTED)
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
    status = _solve(prob, **GROWING_LMI_SETTINGS)
    dt = _solve_time(prob)
    reason = ("the block-diagonal LMI (47) needs every diagonal block negative definite, but constant blocks are "
              f"indefinite for any decision variables: {certificate} (rho = {rho}); Clarabel status: {status}")
    return PrintedTheorem3("infeasible" if status in ("infeasible", "infeasible_inaccurate") else status, reason,
                           solver_status=status, solve_time_s=dt, blocks=const)

