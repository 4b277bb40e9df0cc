"""Solving the assembled QP through qpsolvers, with the answer's residuals always checked."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import qpsolvers

from shields.qp import QPProblem

#: Above this many variables the QP is passed to the solver as sparse matrices.
SPARSE_ABOVE = 120
#: Solvers that take sparse matrices only.
SPARSE_ONLY = {"clarabel", "osqp", "scs", "highs"}
#: Tight tolerances for the solvers that take them (defaults are too loose for a safety filter).
SOLVER_SETTINGS = {
    "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "eps_duality_gap_abs": 1e-9,
             "eps_duality_gap_rel": 1e-9, "compute_timings": True},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True},
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
}


@dataclass(frozen=True)
class SolveResult:
    """Outcome of one solve. ``status``: ``solved``, ``nan_input``, ``infeasible`` (the solver
    found no solution), ``solver_error`` (it raised), ``residual`` (its answer violates a row or
    bound by more than the tolerance). ``z`` is None unless ``status == "solved"``."""

    status: str
    z: np.ndarray | None
    residual: float
    wall_time: float
    solver_time: float  # the solver's own reported run time (NaN if it reports none)
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "solved"


def _piqp_direct(problem: QPProblem, sparse: bool):
    """piqp through its own API (about half qpsolvers' overhead on small problems): (x, time)."""
    import piqp

    solver = piqp.SparseSolver() if sparse else piqp.DenseSolver()
    for key, value in SOLVER_SETTINGS["piqp"].items():
        setattr(solver.settings, key, value)
    if sparse:
        import scipy.sparse as sp

        p_mat, g_mat = sp.diags(problem.p_diag, format="csc"), problem.g_sparse()
    else:
        p_mat = np.asfortranarray(np.diag(problem.p_diag))
        g_mat = np.asfortranarray(problem.g_dense())
    solver.setup(p_mat, problem.q, G=g_mat, h_u=problem.h, x_l=problem.lb, x_u=problem.ub)
    status = solver.solve()
    found = status == piqp.PIQP_SOLVED
    return (solver.result.x.copy() if found else None), float(solver.result.info.run_time)


def solve(problem: QPProblem, solver: str = "piqp", residual_tol: float = 1e-6,
          direct: bool = True) -> SolveResult:
    """Solve ``problem``; never raises for numerical trouble, reports it in ``status``.

    ``solver="piqp"`` with ``direct`` calls piqp's own API; every other name (or
    ``direct=False``) goes through qpsolvers."""
    start = time.perf_counter()
    arrays = (problem.p_diag, problem.q, problem.g_values, problem.h)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return SolveResult("nan_input", None, np.inf, time.perf_counter() - start, np.nan,
                           "NaN or inf in the QP data")
    sparse = problem.structure.n_vars > SPARSE_ABOVE or solver in SPARSE_ONLY
    if solver == "piqp" and direct:
        try:
            x, solver_time = _piqp_direct(problem, sparse)
        except Exception as err:  # noqa: BLE001
            return SolveResult("solver_error", None, np.inf, time.perf_counter() - start,
                               np.nan, f"{type(err).__name__}: {err}")
        return _checked(problem, x, solver_time, start, residual_tol)
    if sparse:
        import scipy.sparse as sp

        p_mat, g_mat = sp.diags(problem.p_diag, format="csc"), problem.g_sparse()
    else:
        p_mat, g_mat = np.diag(problem.p_diag), problem.g_dense()
    qp = qpsolvers.Problem(p_mat, problem.q, g_mat, problem.h, lb=problem.lb, ub=problem.ub)
    try:
        solution = qpsolvers.solve_problem(qp, solver=solver, **SOLVER_SETTINGS.get(solver, {}))
    except Exception as err:  # noqa: BLE001 - any solver failure is reported, never raised
        return SolveResult("solver_error", None, np.inf, time.perf_counter() - start, np.nan,
                           f"{type(err).__name__}: {err}")
    info = solution.extras.get("info") if isinstance(solution.extras, dict) else None
    solver_time = float(getattr(info, "run_time", np.nan)) if info is not None else np.nan
    return _checked(problem, solution.x if solution.found else None, solver_time, start,
                    residual_tol)


def _checked(problem: QPProblem, x, solver_time: float, start: float, residual_tol: float
             ) -> SolveResult:
    """Accept a solver's answer only if it is finite and meets every row and bound."""
    if x is None or not np.all(np.isfinite(x)):
        return SolveResult("infeasible", None, np.inf, time.perf_counter() - start, solver_time,
                           "no solution found")
    residual = problem.residual(x)
    scale = 1.0 + float(np.max(np.abs(problem.h), initial=0.0))
    if residual > residual_tol * scale:
        return SolveResult("residual", None, residual, time.perf_counter() - start, solver_time,
                           f"constraint residual {residual:.3g} above {residual_tol * scale:.3g}")
    return SolveResult("solved", np.asarray(x, dtype=float), residual,
                       time.perf_counter() - start, solver_time)
