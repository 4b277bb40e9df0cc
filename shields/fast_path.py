"""The filter's first solve on the path most steps take at small N under the defaults
(centralized, either CLF row or no CLF rows (``clf=False``, the RL shield
``agents.rl.training.RL_SHIELD``), ``solver="auto"`` picking daqp, its session warm): the same
compiled kernels in the same order as the staged pipeline (``shields.filter``: rows ->
assembly -> solve -> certificate), in fewer calls and with fewer Python objects per step.

- the rows stage's packed arrays (``RowsStage.packs``) are read directly, without the
  ``BarrierTerms``/``ClfTerms``/``Rows`` objects;
- one compiled call (:func:`_assemble_dense`) fills the QP (``shields.solve.qp._fill``) into a
  ``QPProblem`` held per structure (the QP of a step is used within the step only), checks it finite
  (``shields.solve.solver``) and writes daqp's dense data into the session's buffers
  (``shields.solve.sessions._dense_data``);
- the warm daqp solve (``DaqpSession.solve_loaded``);
- one compiled call (:func:`_finish`) checks the answer (``shields.solve.qp._check``: finite, every
  row and bound within ``residual_tol``), clips and certifies it
  (``shields.certificate.clip_and_certify``) and flags reversals (``shields.report``).

Where the path does not apply or the QP is not finite, :func:`first_solve` returns None before
anything changed (the staged pipeline runs the step); where daqp fails or its answer fails the
check, it returns the staged path's objects and the ``SolveResult`` ``shields.solve.solver.solve``
gives (the same status and message), and the filter goes on from there (fallbacks, braking).
``tests/test_fast_path.py`` checks the reports against the staged pipeline.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from shields.certificate import clip_and_certify
from shields.fallback import RELAXED_TOL
from shields.report import REVERSAL_JUMP, _reversal
from shields.rows.clf import _sampled, sampled_constants
from shields.solve.qp import QPProblem, _check, _cut_values, _fill, centre_gains, cost_and_bounds
from shields.solve.sessions import DaqpSession, _dense_data
from shields.solve.solver import SolveResult, _checked, _finite4, daqp_answer, resolve_solver

_NO_ACTION = np.empty((0, 2))  # the previous action's place when there is none
_NO_CUTS, _NO_POINTS = np.empty((0, 2)), np.empty((0, 2, 0))  # no sampled CLF row


def _constants(core, s):
    """What the path needs of ``s`` and the weights (held per structure by the filter) and the
    daqp session; None
    where the step of ``core`` (``shields.filter.SafetyFilter``) on ``s`` cannot take it:
    unless centralized, with slack gains (CLF rows of either kind or none), daqp picked and its
    session set up for the structure. With the sampled CLF row (cut rows) the constants carry
    its horizon, input scales and tangent grid (``shields.rows.clf.fixed_time_clf_rows``)."""
    static = core.fast_path_static  # (structure, constants or None)
    if static[0] is not s:
        c, w = core.config, core.weights
        ok = (core.strategy.name == "centralized" and s.slack_gain and c.slack_gain
              and not s.elastic
              and resolve_solver(c.solver, s.n_vars, False,
                                 core.strategy.block_diagonal) == "daqp")
        p_diag, q_base, lb_base, ub = cost_and_bounds(s, w)
        problem = QPProblem(  # its q, lb, G's values and h refilled every step
            p_diag=p_diag, q=np.empty(s.n_vars), g_values=np.empty(s.n_values),
            h=np.empty(s.n_rows), lb=np.empty(s.n_vars), ub=ub, structure=s)
        sampled = sampled_constants(*core._clf_args[6:])  # (horizon, tau_max, gain, grid)
        static = core.fast_path_static = s, ((
            p_diag, q_base, lb_base, ub, *s.pattern, float(w.action), float(w.recovery_gain),
            float(w.cbf_gain), s.cbf_slice.start, s.clf, s.clf_slice, s.cbf_slice, problem,
            s.n_cut_rows > 0, sampled) if ok else None)
    constants, session = static[1], core.daqp_session
    if constants is None or not isinstance(session, DaqpSession) \
            or not session.ready(s, constants[0]):
        return None
    return constants, session


def first_solve(core, x_hat: np.ndarray, proposal: np.ndarray, layout, s,
                previous: np.ndarray | None):
    """``None`` (the staged pipeline runs the step), ``("done", applied, delta_clf,
    delta_cbf, elastic, certified, reversal, h_hat, h_bar_hat, V, V_hat, assembly,
    solver_time, t1, t2, t3)`` (solved and certified; ``reversal`` against the ``previous``
    step's applied action, None without one), or ``("staged", (rows, terms, clf, extra),
    result, assembly, t1)`` after a failed first solve (module docstring)."""
    ready = _constants(core, s)
    if ready is None:
        return None
    ((p_diag, q_base, lb_base, ub, rows, cols, action_weight, recovery_gain, cbf_gain,
      cbf_start, clf, clf_slice, cbf_slice, problem, cuts, sampled), session) = ready
    q, lb, values, h = problem.q, problem.lb, problem.g_values, problem.h
    clock = time.perf_counter
    m, c = core.model, core.config
    stage = core.rows_stage(layout)
    packs = stage.packs(x_hat)
    per_barrier, _, lg, per_agent, _, per_agent_2 = packs
    t1 = clock()
    if cuts:  # the sampled CLF row (shields.rows.clf): its coefficients and tangent cuts
        clf_lg, clf_rhs, curvature, points = _sampled(
            per_agent_2[0], per_agent_2[1], per_agent_2[2], per_agent_2[3], per_agent[5],
            *sampled)
    else:
        clf_lg, clf_rhs, curvature, points = per_agent_2[0], per_agent[5], _NO_CUTS, _NO_POINTS
    if not _assemble_dense(
            q_base, lb_base, np.ascontiguousarray(proposal, dtype=np.float64).reshape(-1),
            action_weight, recovery_gain, cbf_start, clf_lg, clf_rhs, per_agent, lg, per_barrier,
            m.action_scale, layout.has_b, clf, cbf_gain, cuts, curvature, points, q, lb, values,
            h, p_diag, ub, rows, cols, *session.buffers):
        return None  # NaN or inf in the QP data: nothing touched, the staged path says so
    if core.weights.gain_centre > 0.0:
        centre_gains(q, cbf_start, lg, per_barrier[5], per_barrier[6], m.action_scale,
                     layout.has_b, float(core.weights.cbf_slack), float(core.weights.gain_centre))
    start = clock()
    assembly = start - t1
    answer = daqp_answer(problem, session, start, loaded=True)
    if not isinstance(answer, SolveResult):
        x, solver_time = answer
        t2 = clock()
        if x is not None:
            ok, applied, elastic, certified, flips = _finish(
                x, rows, cols, values, h, lb, ub, c.residual_tol, cbf_start, s.n_clf_rows,
                RELAXED_TOL, per_barrier, lg, per_agent, m.action_scale, layout.agent_a,
                layout.agent_b, layout.has_b, m.dt,
                _NO_ACTION if previous is None else previous, previous is not None,
                REVERSAL_JUMP)
            if ok:  # per_barrier 10, 6: h_hat, h_bar_hat; per_agent 0, 6: V, V_hat
                d1 = x[clf_slice] if clf else np.full(len(applied), np.nan)  # as unpack
                return ("done", applied, d1, x[cbf_slice], elastic, certified,
                        None if previous is None else flips, per_barrier[10], per_barrier[6],
                        per_agent[0], per_agent[6], assembly, solver_time, t1, t2, clock())
        answer = _checked(problem, x, solver_time, start, c.residual_tol)
    result = core.second_opinion(answer, problem, "daqp", core.sessions_of(s))
    return "staged", core.rows_of(stage.split(packs)), result, assembly, t1


@njit(cache=True)
def _assemble_dense(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start,
                    clf_lg, clf_rhs, per_agent, cbf_lg, per_barrier, tau_max, has_b, clf,
                    cbf_gain, cuts, curvature, points, q, lb, values, h, p_diag, ub, rows, cols,
                    a, upper, lower):
    """``shields.solve.qp.assemble``'s fill (slack gains, CLF rows where ``clf``, no elastic
    variables) from the rows stage's packs (``shields.rows.stage._rows_kernel``:
    ``per_agent[6]`` V_hat, ``per_barrier[5], [6]`` the CBF rhs and h_bar_hat) and the CLF
    rows' coefficients and right-hand sides, the surge floor ``per_agent[7]``
    (``shields.rows.speed_limit``) (the paper's row: ``L_g V`` and ``per_agent[5]``;
    the sampled row: ``shields.rows.clf._sampled``'s, with its tangent cuts where ``cuts``,
    ``shields.solve.qp._cut_values``), the finite check of ``shields.solve.solver.solve`` and
    daqp's dense
    data (``shields.solve.sessions._dense_data``); False (and daqp's data untouched) where the QP is
    not finite."""
    _fill(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start, clf_lg,
          clf_rhs, per_agent[6], cbf_lg, per_barrier[5], per_barrier[6], tau_max, has_b,
          clf, True, cbf_gain, False, per_agent[7], q, lb, values, h)
    if cuts:
        _cut_values(curvature, points, values, h)
    if not _finite4(p_diag, q, values, h):
        return False
    _dense_data(rows, cols, values, h, lb, ub, a, upper, lower)
    return True


@njit(cache=True)
def _finish(z, rows, cols, values, h, lb, ub, residual_tol, cbf_start, n_clf_rows,
            relaxed_tol, per_barrier, lg, per_agent, tau_max, agent_a, agent_b, has_b, dt,
            previous, has_previous, jump):
    """``shields.solve.solver``'s check of the answer ``z`` (finite, within ``residual_tol`` of
    every row and bound, relative to ``1 + max |h|``), then ``shields.solve.qp.unpack`` and
    ``shields.certificate.clip_and_certify`` of it on the rows stage's packs (``per_barrier``
    2, 3, 7, 8, 10: L_f h_bar, push, certified margin, s, h_hat; ``per_agent[4]`` the reach
    level) and the reversal flags against ``previous`` (``shields.report.reversal``, empty
    unless ``has_previous``): ``(ok, applied, elastic, certified, reversal)`` (``ok`` False:
    the check failed, the rest empty)."""
    finite, residual, scale = _check(rows, cols, values, h, lb, ub, z)
    none = np.empty(0, dtype=np.bool_)
    if not finite or residual > residual_tol * scale:
        return False, np.empty((0, 2)), np.empty(0), none, none
    n, k = per_agent.shape[1], lg.shape[0]
    actions = z[:2 * n].copy().reshape((n, 2))
    dk = z[cbf_start:cbf_start + k]
    applied, elastic, certified = clip_and_certify(
        actions, np.zeros(n_clf_rows + k), relaxed_tol, per_barrier[2], lg, per_barrier[3],
        per_barrier[7], per_barrier[8], per_barrier[10], dk, tau_max, per_agent[4] <= 1.0,
        agent_a, agent_b, has_b, dt)
    flips = _reversal(previous, applied, jump) if has_previous else none
    return True, applied, elastic, certified, flips
