"""Solving the assembled QP, with the answer's residuals always checked: piqp and daqp through
their own APIs in sessions set up once per QP structure (``shields.solve.sessions``), the compiled
block solver (``shields.solve.batch_qp``), any other solver through qpsolvers; ``solver="auto"``
picks
by QP size (:func:`resolve_solver`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import qpsolvers

from shields.solve.batch_qp import ACCEPTED, STATUSES, blocks_of, solve_blocks
from shields.solve.checks import check, finite4
from shields.solve.qp import QPProblem
from shields.solve.sessions import PIQP_SETTINGS, DaqpSession, PiqpSession, daqp_direct

__all__ = ["SPARSE_ABOVE", "SOLVER_SETTINGS", "DAQP_MAX_VARS", "SolveResult", "PiqpSession",
           "DaqpSession", "daqp_direct", "resolve_solver", "solve", "solve_with", "batch_direct",
           "elastic_known"]

#: Above this many variables the QP is passed to the solver as sparse matrices.
SPARSE_ABOVE = 120
#: Solvers that take sparse matrices only.
SPARSE_ONLY = {"clarabel", "osqp", "scs", "highs"}
#: Tight tolerances for the solvers that take them (defaults are too loose for a safety filter).
SOLVER_SETTINGS = {
    "piqp": PIQP_SETTINGS,
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True},
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
}


@dataclass(slots=True)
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
    blocks: object = None  # solver="batch": its shields.solve.batch_qp.BatchResult

    @property
    def ok(self) -> bool:
        return self.status == "solved"


#: ``solver="auto"`` takes daqp (dense, dual active set, warm-started:
#: ``shields.solve.sessions.DaqpSession``) up to this many QP variables and piqp (sparse interior
#: point, ``PiqpSession``) above: measured by ``scripts.bench_solvers`` (filter medians, three
#: runs): with the paper's CLF row daqp is faster up to N = 8 (76 variables: 221 against 454 us),
#: even with piqp at N = 10 (105: piqp/daqp 0.82-1.09) and slower from N = 12 (138: 1031 against
#: 663 us); as the RL filter it is faster up to N = 10 (95: 379 against 456 us), even at N = 12
#: (126: 0.96-1.22).
DAQP_MAX_VARS = 100


def resolve_solver(name: str, n_vars: int, elastic_cuts: bool = False, blocks: bool = False
                   ) -> str:
    """The solver ``name`` stands for on a QP of ``n_vars`` variables (``auto``: ``batch``
    (``shields.solve.batch_qp``) on a QP of independent per-agent ``blocks``, the decentralized
    mode's; otherwise by size; piqp whenever an elastic re-solve carries the sampled CLF row's
    epigraph: measured, daqp reported the paper case's elastic QP infeasible on 69 of 800 steps
    where piqp solved all). The plain QP with the epigraph goes to daqp by size: with the
    epigraph's weight ``EPIGRAPH_WEIGHT`` daqp fails on 1.3% more of its steps than piqp
    (each then solved again by piqp, :func:`solve_with`), against 17% at the
    former 1e-6 (``shields.solve.qp``)."""
    if name != "auto":
        return name
    if blocks:
        return "batch"
    small = n_vars <= DAQP_MAX_VARS and not elastic_cuts
    return "daqp" if small and "daqp" in qpsolvers.available_solvers else "piqp"


def solve_with(problem: QPProblem, solver: str, choice: str, residual_tol: float,
               sessions, plain: SolveResult | None = None, session=None) -> SolveResult:
    """:func:`solve` with ``solver`` (what ``choice``, the configured name, resolved to,
    :func:`resolve_solver`) in its session of ``sessions`` (``shields.solve.sessions
    .SolverSessions``; ``session``: that session where the caller holds it); where the size
    heuristic's pick (daqp under ``choice="auto"``) failed on a finite QP, piqp's answer (a
    second opinion)."""
    result = solve(problem, solver, residual_tol,
                   sessions.get(solver) if session is None else session, plain)
    if result.status != "solved" and result.status != "nan_input" and solver == "daqp" \
            and choice == "auto":
        second = solve(problem, "piqp", residual_tol, sessions.piqp)
        result = replace(second, solver_time=second.solver_time + result.solver_time,
                         message=f"{solver}: {result.status}; piqp: {second.message}")
    return result


def batch_direct(problem: QPProblem, known=None):
    """``shields.solve.batch_qp`` on every block (``known``: as ``solve_blocks``): (z or None unless
    every block has an accepted answer, its run time, a summary for messages, the
    ``BatchResult``)."""
    result = solve_blocks(problem, known=known)
    return (result.z if result.ok else None), result.wall_time, result.summary(), result


def solve(problem: QPProblem, solver: str = "piqp", residual_tol: float = 1e-6,
          session: PiqpSession | DaqpSession | None = None, plain: SolveResult | None = None
          ) -> SolveResult:
    """Solve ``problem``; never raises for numerical trouble, reports it in ``status``.

    ``solver="piqp"`` with a :class:`PiqpSession` calls piqp's own API, ``"daqp"`` daqp's own
    (warm-started through a :class:`DaqpSession`, from scratch without one,
    ``shields.solve.sessions``),
    ``"batch"`` the compiled block solver (``shields.solve.batch_qp``: blocks that neither solve nor
    prove infeasible send the whole QP to piqp; an earlier batch answer ``plain`` lends the
    blocks it already answers, :func:`elastic_known`); every other name (or piqp without a
    session) goes through qpsolvers."""
    start = time.perf_counter()
    finite = problem.finite  # checked by shields.solve.qp.assemble, unless built elsewhere
    if finite is None:
        finite = finite4(problem.p_diag, problem.q, problem.g_values, problem.h)
    if not finite:
        return SolveResult("nan_input", None, np.inf, time.perf_counter() - start, np.nan,
                           "NaN or inf in the QP data")
    if solver == "batch":
        return _batch(problem, residual_tol, start, plain)
    if solver == "daqp":
        answer = daqp_answer(problem, session, start)
        return (answer if isinstance(answer, SolveResult)
                else _checked(problem, *answer, start, residual_tol))
    sparse = problem.structure.n_vars > SPARSE_ABOVE or solver in SPARSE_ONLY
    if solver == "piqp" and isinstance(session, PiqpSession):
        try:
            x, solver_time = session(problem)
        except Exception as err:  # noqa: BLE001
            session.reset()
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


def daqp_answer(problem: QPProblem, session: DaqpSession | None, start: float
                ) -> tuple[np.ndarray | None, float] | SolveResult:
    """daqp's unchecked answer ``(x or None, its own time)`` on ``problem``: warm through a
    :class:`DaqpSession`, from scratch without one; the ``solver_error`` result when it raised
    (the session is then reset)."""
    try:
        if problem.loaded is session and session is not None:  # its dense form is in place
            return session.solve_loaded(problem)
        if isinstance(session, DaqpSession):
            return session(problem)
        return daqp_direct(problem)
    except Exception as err:  # noqa: BLE001
        if isinstance(session, DaqpSession):
            session.reset()
        return SolveResult("solver_error", None, np.inf, time.perf_counter() - start, np.nan,
                           f"{type(err).__name__}: {err}")


def _batch(problem: QPProblem, residual_tol: float, start: float,
           plain: SolveResult | None = None) -> SolveResult:
    """The block solver; where a block neither solved nor proved infeasible (a Farkas
    certificate, ``shields.solve.batch_qp``), piqp solves the whole QP again. With ``plain``, its
    solved blocks keep their answer (:func:`elastic_known`)."""
    try:
        known = elastic_known(plain, problem.structure, problem)
        x, solver_time, summary, blocks = batch_direct(problem, known)
    except Exception as err:  # noqa: BLE001
        return SolveResult("solver_error", None, np.inf, time.perf_counter() - start, np.nan,
                           f"batch: {type(err).__name__}: {err}")
    failed = blocks.status > ACCEPTED
    if np.any(failed) and not np.any(blocks.status == STATUSES.index("infeasible")):
        second = solve(problem, "piqp", residual_tol)
        return replace(second, solver_time=second.solver_time + solver_time,
                       message=f"{summary}; piqp: {second.status} {second.message}".strip())
    result = replace(_checked(problem, x, solver_time, start, residual_tol), blocks=blocks)
    if result.ok and not np.any(blocks.status):  # every block solved: nothing to say
        return result
    return replace(result, message=f"{summary}; {result.message}".rstrip("; "))


def elastic_known(plain: SolveResult | None, structure, problem: QPProblem | None = None):
    """Blocks whose answer an earlier batch answer ``plain`` already gives, as
    ``solve_blocks``' ``known`` (None when there is nothing to lend):

    - ``plain`` solved the same rows without elastic variables and ``structure`` is their
      elastic twin: its solved blocks, every elastic variable 0 (the elastic QP's exact
      penalty keeps a row that can hold unrelaxed, ``shields.fallback``);
    - ``plain`` solved the same structure and ``problem`` differs from it only in some rows'
      right-hand sides (the decentralized retry moving shares): its solved blocks none of
      whose rows changed."""
    if plain is None or plain.blocks is None:
        return None
    blocks = plain.blocks
    before = blocks.problem
    if before is not None and problem is not None and before.structure is structure:
        same = all(np.array_equal(getattr(before, name), getattr(problem, name))
                   for name in ("p_diag", "q", "g_values", "lb", "ub"))
        if not same:
            return None
        changed = np.zeros(len(blocks.status), dtype=bool)
        changed[blocks_of(structure).row_block[before.h != problem.h]] = True
        return blocks.z, (blocks.status == 0) & ~changed
    if not structure.elastic:
        return None
    start, stop = structure.elastic_slice.start, structure.elastic_slice.stop
    z_plain = blocks.z
    if len(z_plain) != structure.n_vars - (stop - start) \
            or len(blocks.status) != structure.n_agents:
        return None
    z = np.concatenate([z_plain[:start], np.zeros(stop - start), z_plain[start:]])
    return z, blocks.status == 0


def _checked(problem: QPProblem, x, solver_time: float, start: float, residual_tol: float
             ) -> SolveResult:
    """Accept a solver's answer only if it is finite and meets every row and bound."""
    if x is None:
        finite, residual, scale = False, np.inf, 1.0
    else:
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, dtype=np.float64)
        rows, cols = problem.structure.pattern  # QPProblem.check, without its call
        finite, residual, scale = check(rows, cols, problem.g_values, problem.h, problem.lb,
                                        problem.ub, x)
    if not finite:
        return SolveResult("infeasible", None, np.inf, time.perf_counter() - start, solver_time,
                           "no solution found")
    if residual > residual_tol * scale:
        return SolveResult("residual", None, residual, time.perf_counter() - start, solver_time,
                           f"constraint residual {residual:.3g} above {residual_tol * scale:.3g}")
    return SolveResult("solved", x, residual, time.perf_counter() - start, solver_time)
