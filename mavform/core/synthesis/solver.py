"""The one way the synthesis calls a solver: Clarabel, explicit, status returned, failures typed (STYLE 8)."""

from __future__ import annotations

import warnings

import cvxpy as cp

from mavform.errors import SynthesisInfeasible

SOLVER = "CLARABEL"
#: Clarabel settings for LMIs whose size grows with N (the printed LMI (47)): Clarabel 0.11's default clique merge
#: of its chordal decomposition ("clique_graph") panics on (47) for N ≥ 8 (index out of bounds in clique_graph.rs);
#: the "parent_child" merge does not, with the same verdict. The tracking and observer LMIs have one size and
#: structure for every graph and keep Clarabel's defaults (their results are unchanged).
GROWING_LMI_SETTINGS = {"chordal_decomposition_merge_method": "parent_child"}
_EPS = 1e-7

#: never turned into a synthesis error: the user or the interpreter is stopping the process
_NOT_OURS = (KeyboardInterrupt, SystemExit, GeneratorExit)


def one_line(exc: BaseException) -> str:
    """``"<Type>: <message>"`` on one line (solver messages span several)."""
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _solve(problem: cp.Problem, **settings) -> str:
    """Solve ``problem`` with :data:`SOLVER` (Clarabel ``settings`` passed on) and return its cvxpy status.

    cvxpy's ``SolverError`` (the solver gave up) is the status ``"solver_error"``, which every caller treats as
    "no certificate" like any non-optimal status. Anything else the solver raises, including Clarabel's
    ``pyo3_runtime.PanicException`` (a ``BaseException``, not an ``Exception``), becomes
    :class:`~mavform.errors.SynthesisInfeasible` with status ``"solver_error"`` and the solver's message on one
    line; KeyboardInterrupt, SystemExit and GeneratorExit pass through.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            problem.solve(solver=SOLVER, **settings)
        except cp.error.SolverError:
            return "solver_error"
        except _NOT_OURS:
            raise
        except BaseException as exc:
            raise SynthesisInfeasible("solver_error", f"{SOLVER} failed: {one_line(exc)}") from exc
    return problem.status


def _solve_time(problem: cp.Problem) -> float:
    """The solver's own solve time (s), as Clarabel reports it (the core reads no clock)."""
    stats = getattr(problem, "solver_stats", None)
    value = getattr(stats, "solve_time", None) if stats is not None else None
    return float(value) if value is not None else 0.0
