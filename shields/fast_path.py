"""The filter's first solve on the path most steps take at small N under the defaults
(centralized, the paper's CLF row, ``solver="auto"`` picking daqp, its session warm): the same
compiled kernels in the same order as the staged pipeline (``shields.filter``: rows ->
assembly -> solve -> certificate), in fewer calls and with fewer Python objects per step.

- the rows stage's packed arrays (``RowsStage.packs``) are read directly, without the
  ``BarrierTerms``/``ClfTerms``/``Rows`` objects;
- one compiled call (:func:`_assemble_dense`) fills the QP (``shields.qp._fill``), checks it
  finite (``shields.solver``) and writes daqp's dense data into the session's buffers
  (``shields.sessions._dense_data``);
- the warm daqp solve (``DaqpSession.solve_loaded``);
- one compiled call (:func:`_finish`) checks the answer (``shields.qp._check``: finite, every
  row and bound within ``residual_tol``) and clips and certifies it
  (``shields.certificate.clip_and_certify``).

Where the path does not apply or the QP is not finite, :func:`first_solve` returns None before
anything changed (the staged pipeline runs the step); where daqp fails or its answer fails the
check, it returns the staged path's objects and the ``SolveResult`` ``shields.solver.solve``
gives (the same status and message), and the filter goes on from there (fallbacks, braking).
``tests/test_fast_path.py`` checks the reports against the staged pipeline.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from shields.certificate import clip_and_certify
from shields.fallback import RELAXED_TOL
from shields.qp import QPProblem, _check, _fill, cost_and_bounds
from shields.sessions import DaqpSession, _dense_data
from shields.solver import SolveResult, _checked, _finite4, daqp_answer, resolve_solver


def applies(core, structure) -> bool:
    """Whether the step of ``core`` (``shields.filter.SafetyFilter``) on ``structure`` can take
    this path: centralized, CLF rows and slack gains, no cut rows, daqp picked, its session
    set up for the structure."""
    static = core.fast_path_static  # (structure, answer) of the checks that hold per structure
    if static[0] is not structure:
        c = core.config
        static = core.fast_path_static = structure, (
            core.strategy.name == "centralized" and structure.clf and structure.slack_gain
            and c.slack_gain and not structure.elastic and not structure.n_cut_rows
            and resolve_solver(c.solver, structure.n_vars, False,
                               core.strategy.block_diagonal) == "daqp")
    if not static[1]:
        return False
    session = core.daqp_session
    return isinstance(session, DaqpSession) and session.ready(
        structure, cost_and_bounds(structure, core.weights)[0])


def first_solve(core, x_hat: np.ndarray, proposal: np.ndarray, layout, s, t0: float):
    """``None`` (the staged pipeline runs the step), ``("done", applied, delta_clf,
    delta_cbf, elastic, certified, h_hat, h_bar_hat, V, V_hat, assembly, solver_time, t1, t2,
    t3)`` (solved and certified), or ``("staged", (rows, terms, clf, extra), result,
    assembly, t1)`` after a failed first solve (module docstring)."""
    if not applies(core, s):
        return None
    clock = time.perf_counter
    m, c, w = core.model, core.config, core.weights
    stage = core.rows_stage(layout)
    packs = stage.packs(x_hat)
    per_barrier, _, lg, per_agent, _, per_agent_2 = packs
    t1 = clock()
    p_diag, q_base, lb_base, ub = cost_and_bounds(s, w)
    q, lb = np.empty(s.n_vars), np.empty(s.n_vars)
    values, h = np.empty(s.n_values), np.empty(s.n_rows)
    rows, cols = s.pattern
    session = core.daqp_session
    a, upper, lower = session.buffers
    if not _assemble_dense(  # per_agent_2[0]: L_g V; per_agent 5, 6: the CLF rhs and V_hat
            q_base, lb_base, np.ascontiguousarray(proposal, dtype=np.float64).reshape(-1),
            float(w.action), float(w.recovery_gain), s.cbf_slice.start, per_agent_2[0],
            per_agent[5], per_agent[6], lg, per_barrier[5], per_barrier[6], m.action_scale,
            layout.has_b, float(w.cbf_gain), q, lb, values, h, p_diag, ub, rows, cols, a,
            upper, lower):
        return None  # NaN or inf in the QP data: nothing touched, the staged path says so
    problem = QPProblem(p_diag=p_diag, q=q, g_values=values, h=h, lb=lb, ub=ub, structure=s)
    start = clock()
    assembly = start - t1
    answer = daqp_answer(problem, session, start, loaded=True)
    if not isinstance(answer, SolveResult):
        x, solver_time = answer
        t2 = clock()
        if x is not None:
            ok, applied, elastic, certified = _finish(
                x, rows, cols, values, h, lb, ub, c.residual_tol, s.n_agents,
                s.cbf_slice.start, s.n_clf_rows, RELAXED_TOL,
                per_barrier[2], lg, per_barrier[3], per_barrier[7], per_barrier[8],
                per_barrier[10], m.action_scale, per_agent[4], layout.agent_a, layout.agent_b,
                layout.has_b, m.dt)
            if ok:
                return ("done", applied, x[s.clf_slice], x[s.cbf_slice], elastic, certified,
                        per_barrier[10], per_barrier[6], per_agent[0], per_agent[6], assembly,
                        solver_time, t1, t2, clock())
        answer = _checked(problem, x, solver_time, start, c.residual_tol)
    result = core.second_opinion(answer, problem, "daqp", core.sessions_of(s))
    return "staged", core.rows_of(stage.split(packs)), result, assembly, t1


@njit(cache=True)
def _assemble_dense(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start, clf_lg,
                    clf_rhs, v_hat, cbf_lg, cbf_rhs, h_bar_hat, tau_max, has_b, cbf_gain, q, lb,
                    values, h, p_diag, ub, rows, cols, a, upper, lower):
    """``shields.qp.assemble``'s fill (CLF rows and slack gains, no elastic variables), the
    finite check of ``shields.solver.solve`` and daqp's dense data
    (``shields.sessions._dense_data``); False (and daqp's data untouched) where the QP is not
    finite."""
    _fill(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start, clf_lg, clf_rhs,
          v_hat, cbf_lg, cbf_rhs, h_bar_hat, tau_max, has_b, True, True, cbf_gain, False, q, lb,
          values, h)
    if not _finite4(p_diag, q, values, h):
        return False
    _dense_data(rows, cols, values, h, lb, ub, a, upper, lower)
    return True


@njit(cache=True)
def _finish(z, rows, cols, values, h, lb, ub, residual_tol, n, cbf_start, n_clf_rows,
            relaxed_tol, lf, lg, push, certified_margin, s, h_hat, tau_max, level, agent_a,
            agent_b, has_b, dt):
    """``shields.solver``'s check of the answer ``z`` (finite, within ``residual_tol`` of
    every row and bound, relative to ``1 + max |h|``), then ``shields.qp.unpack`` and
    ``shields.certificate.clip_and_certify`` of it: ``(ok, applied, elastic, certified)``
    (``ok`` False: the check failed, the rest empty)."""
    finite, residual, scale = _check(rows, cols, values, h, lb, ub, z)
    if not finite or residual > residual_tol * scale:
        return False, np.empty((0, 2)), np.empty(0), np.empty(0, dtype=np.bool_)
    k = lf.shape[0]
    actions = z[:2 * n].copy().reshape((n, 2))
    dk = z[cbf_start:cbf_start + k]
    return (True,) + clip_and_certify(actions, np.zeros(n_clf_rows + k), relaxed_tol, lf, lg,
                                      push, certified_margin, s, h_hat, dk, tau_max,
                                      level <= 1.0, agent_a, agent_b, has_b, dt)
