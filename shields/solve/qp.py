"""Assembly of the robust CBF-FxT-CLF QP (paper eq. ``QP gen ideal``, generalized): a pure function
of the rows' terms, separate from solving it.

Decision vector, on the normalized action ``a = tau / tau_max``::

    z = [a_0 (2), ..., a_{N-1} (2), delta_1 per agent (N, if clf), delta_k per barrier (K, if
    slack_gain)]

Cost ``1/2 w_a |a - a_prop|^2 + sum_i (1/2 w_1 delta_1i^2 + q delta_1i) + sum_k 1/2 w_k delta_k^2``;
rows ``G z <= h``:

- robust FxT-CLF, per agent (eq. C2)::

    L_f V + L_g V tau + gamma |dV/dp| <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1
                                          - alpha_2 max(0, V_hat)^gamma_2

  With ``clf_row="sampled"`` (``shields.rows.clf``) the row gains ``+ t_u + t_r`` and, per input
  channel, epigraph variables ``t_c >= q_c a_c^2 / 2`` as tangent cuts ``q_c p a_c - t_c <=
  q_c p^2 / 2`` (rows after the CBF rows, variables last; ``QPStructure.clf_cuts`` per channel).

- robust CBF on ``h_bar``, per barrier (eq. C3/C4 on the relative-degree-2 barrier)::

    L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp| + margin <= -delta_k h_bar_hat

  (with ``slack_gain=False``: ``delta_k`` is the fixed gain ``cbf_gain``).
- the input box ``-1 <= a <= 1`` and ``0 <= delta_k <= gain_max`` as variable bounds, and
  ``delta_k >= recovery_gain`` where ``h_bar_hat > 0`` (outside the set, ``delta_k = 0`` would
  only hold ``h_bar`` where it is, never bring it back). ``gain_max = 1/dt``: inside the set a
  larger gain loosens the row, and with the control held over ``dt`` the discrete decay
  ``h_bar_{k+1} <= (1 - delta dt) h_bar_k`` leaves the set once ``delta dt > 1`` (measured:
  gains of 14-22 at dt = 0.05 let a pair cross into ``h_bar > 0``). Inside the set a
  negative gain only tightens the row; outside (``h_bar_hat > 0``) it would relax it, so it is
  excluded. This departs from the paper, whose free slacks make the QP always feasible (Theorem
  1(i)) but let a row with ``h_bar_hat > 0`` allow ``h_bar`` to grow: measured on the paper's
  case with current and estimation error, free slacks lost the view constraint (h_phi = 8.8)
  where bounded ones kept it (worst 0.006, after T_bar).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
from numba import njit

from shields.rows.stage import Rows
from shields.solve.checks import check, dense_data, finite, residual
from shields.solve.structure import QPStructure

#: the cost weight of the sampled CLF row's epigraph variables ``t_c`` (``shields.rows.clf``): it
#: prices ``t_c`` (so a little of the thrust the row asks for) and keeps daqp's dual active set
#: well posed; measured on the N = 4 Monte-Carlo cell (gamma 0.5, eps 0.2, 2 160 steps): at
#: 1e-4 the applied action differs from 1e-6's by 8.6e-4 at the 99th percentile (1e-2: 0.13)
EPIGRAPH_WEIGHT = 1e-4
_NO_FLOOR = np.empty(0)  # Rows.surge_floor None: the box's own lower bounds
_NO_CUTS, _NO_POINTS = np.empty((0, 2)), np.empty((0, 2, 0))  # no sampled CLF row
_NO_DENSE = (np.zeros((0, 0)), np.empty(0), np.empty(0))  # no dense buffers to write

__all__ = ["QPStructure", "QPProblem", "Rows", "Weights", "assemble", "cost_and_bounds",
           "unpack"]


@dataclass(slots=True)
class QPProblem:
    """``min 1/2 z' diag(p) z + q' z  s.t.  G z <= h, lb <= z <= ub`` (not changed once built).
    ``finite``: whether every entry of the data is finite (None: not checked yet);
    ``loaded``: the solver session whose dense buffers already hold this QP (:func:`assemble`),
    or None."""

    p_diag: np.ndarray
    q: np.ndarray
    g_values: np.ndarray  # non-zeros of G in ``structure.pattern`` order
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    structure: QPStructure
    finite: bool | None = None
    loaded: object = None

    def g_dense(self) -> np.ndarray:
        rows, cols = self.structure.pattern
        out = np.zeros((self.structure.n_rows, self.structure.n_vars))
        out[rows, cols] = self.g_values
        return out

    def g_sparse(self) -> sp.csc_matrix:
        s = self.structure
        indices, indptr, perm = s.csc_order
        return sp.csc_matrix((self.g_values[perm], indices, indptr), shape=(s.n_rows, s.n_vars))

    def residual(self, z: np.ndarray) -> float:
        """Largest violation of a row or a bound by ``z`` (0 when feasible)."""
        rows, cols = self.structure.pattern
        return residual(rows, cols, self.g_values, self.h, self.lb, self.ub, z)

    @property
    def h_scale(self) -> float:
        """``1 + max |h|``: the scale the residual tolerance is relative to."""
        return 1.0 + float(np.abs(self.h).max(initial=0.0))

    def check(self, z: np.ndarray) -> tuple[bool, float, float]:
        """``(finite, residual, h_scale)`` of an answer ``z`` in one compiled pass (the residual
        inf where ``z`` is not finite)."""
        rows, cols = self.structure.pattern
        return check(rows, cols, self.g_values, self.h, self.lb, self.ub, z)


@dataclass(frozen=True)
class Weights:
    """Cost weights and gain options of the QP (from :class:`shields.config.ShieldConfig`)."""

    action: float
    clf_slack: float
    clf_slack_linear: float
    cbf_slack: float
    cbf_gain: float
    elastic: float = 1e3  # quadratic weight of an elastic variable
    elastic_linear: float = 1e4  # linear (exact-penalty) weight of an elastic variable
    elastic_priority: tuple = (1.0, 1.0, 1.0, 1.0)  # per barrier kind (marine_env.safety)
    elastic_clf_priority: float = 1.0  # of the CLF rows
    gain_max: float = np.inf  # delta_k <= gain_max (sampled data: 1/dt, shields.config)
    recovery_gain: float = 0.0  # delta_k >= recovery_gain where h_bar_hat > 0


def assemble(rows: Rows, proposal: np.ndarray, tau_max: np.ndarray, structure: QPStructure,
             weights: Weights, session=None) -> QPProblem:
    """The QP for one step; ``proposal`` is the proposed normalized joint action (N, 2).

    Every array of the result is new except ``p_diag`` and ``ub`` (read-only, shared by the steps
    of one structure and weights). The parts that change with the step (the proposal's linear
    cost, the recovery bounds, the rows) are written by one compiled kernel, which also checks
    them finite and, where ``session`` (a dense solver session, ``shields.solve.sessions``) has
    buffers set up for this structure and cost (``session.buffers_for(structure, p_diag)``),
    writes the QP's dense form into them (the result's ``loaded``)."""
    s = structure
    p_diag, q_base, lb_base, ub, fixed = cost_and_bounds(s, weights, template=True)
    cuts = fixed[3]
    if cuts and (rows.clf_points is None or rows.clf_points.shape[2] != s.clf_cuts):
        raise ValueError(f"QPStructure.clf_cuts={s.clf_cuts}: the rows carry no sampled CLF "
                         "row with as many tangent points (shields.rows.clf)")
    buffers = None if session is None else session.buffers_for(s, p_diag)
    q, lb = np.empty(s.n_vars), np.empty(s.n_vars)
    values, h = np.empty(s.n_values), np.empty(s.n_rows)
    floor = rows.surge_floor
    ok = _assemble(
        q_base, lb_base, np.ascontiguousarray(proposal, dtype=np.float64).reshape(-1),
        rows.clf_lg, rows.clf_rhs, rows.v_hat, rows.cbf_lg, rows.cbf_rhs, rows.h_bar_hat,
        tau_max, _NO_FLOOR if floor is None else floor, *fixed,
        rows.clf_curvature if cuts else _NO_CUTS, rows.clf_points if cuts else _NO_POINTS,
        p_diag, ub, q, lb, values, h, *(_NO_DENSE if buffers is None else buffers))
    return QPProblem(p_diag, q, values, h, lb, ub, s, ok,
                     None if buffers is None or not ok else session)


@njit(cache=True)
def _assemble(q_base, lb_base, proposal, clf_lg, clf_rhs, v_hat, cbf_lg, cbf_rhs, h_bar_hat,
              tau_max, surge_floor, action_weight, recovery_gain, cbf_start, cuts, has_b, clf,
              slack_gain, cbf_gain, elastic, rows, cols, curvature, points, p_diag, ub, q, lb,
              values, h, a, upper, lower):
    """:func:`_fill`, the sampled CLF row's cuts (:func:`_cut_values`) where ``cuts``, the
    finite check of the QP's data and, where ``a`` is not empty and the data are finite, its
    dense form (:func:`dense_data`); returns whether the data are finite."""
    _fill(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start, clf_lg, clf_rhs,
          v_hat, cbf_lg, cbf_rhs, h_bar_hat, tau_max, has_b, clf, slack_gain, cbf_gain, elastic,
          surge_floor, q, lb, values, h)
    if cuts:
        _cut_values(curvature, points, values, h)
    ok = finite(p_diag) and finite(q) and finite(values) and finite(h)
    if ok and a.shape[0] > 0:
        dense_data(rows, cols, values, h, lb, ub, a, upper, lower)
    return ok


def cost_and_bounds(s: QPStructure, w: Weights, template: bool = False):
    """``(p_diag, q, lb, ub)`` of :func:`_cost_and_bounds`, looked up on the structure by the
    identity of ``w`` (hashing the two dataclasses costs microseconds per step); with
    ``template`` also the step-independent scalars and arrays :func:`assemble` passes to its
    kernel."""
    entry = s.cost_cache.get(id(w))
    if entry is None or entry[0] is not w:
        if len(s.cost_cache) >= 8:  # a structure outlives few Weights: bound the cache
            s.cost_cache.clear()
        rows, cols = s.pattern
        fixed = (float(w.action), float(w.recovery_gain) if s.slack_gain else 0.0,
                 s.cbf_slice.start, s.n_cut_rows > 0, s.layout.has_b, s.clf, s.slack_gain,
                 float(w.cbf_gain), s.elastic, rows, cols)
        arrays = _cost_and_bounds(s, w)
        entry = s.cost_cache[id(w)] = (w, arrays, (*arrays, fixed))  # holds w: its id stays
    return entry[2] if template else entry[1]


@lru_cache(maxsize=32)
def _cost_and_bounds(s: QPStructure, w: Weights):
    """The parts of the QP that depend only on its structure and weights (read-only)."""
    p_diag, q = np.empty(s.n_vars), np.zeros(s.n_vars)
    p_diag[:s.n_actions] = w.action
    p_diag[s.clf_slice] = w.clf_slack
    q[s.clf_slice] = w.clf_slack_linear
    p_diag[s.cbf_slice] = w.cbf_slack
    if s.elastic:  # the CLF rows at their priority, each CBF row at its kind's
        priority = np.concatenate([np.full(s.n_clf_rows, w.elastic_clf_priority),
                                   np.asarray(w.elastic_priority)[s.layout.kind]])
        p_diag[s.elastic_slice] = w.elastic * priority
        q[s.elastic_slice] = w.elastic_linear * priority
    # epigraph variables: a small weight keeps the cost strictly convex and t_c on its cuts
    p_diag[s.clf_aux_slice] = EPIGRAPH_WEIGHT
    lb, ub = np.full(s.n_vars, -np.inf), np.full(s.n_vars, np.inf)
    lb[:s.n_actions], ub[:s.n_actions] = -1.0, 1.0
    lb[s.elastic_slice] = 0.0
    lb[s.cbf_slice] = 0.0  # a class-K gain: delta_k < 0 would relax the row outside the set
    ub[s.cbf_slice] = w.gain_max
    for array in (p_diag, q, lb, ub):
        array.setflags(write=False)
    return p_diag, q, lb, ub


@njit(cache=True)
def _fill(q_base, lb_base, proposal, action_weight, recovery_gain, cbf_start, clf_lg, clf_rhs,
          v_hat, cbf_lg, cbf_rhs, h_bar_hat, tau_max, has_b, clf, slack_gain, cbf_gain, elastic,
          surge_floor, q, lb, values, h):
    """The step's part of the QP, into ``q``, ``lb``, ``values`` (non-zeros of G in
    ``QPStructure.pattern`` order, the cut rows' after) and ``h``: the linear cost
    ``-w_a a_prop`` of the actions, ``delta_k >= recovery_gain`` where ``h_bar_hat > 0``, the
    CLF rows (eq. C2) and the CBF rows (eq. C3/C4) of the module docstring; ``surge_floor``
    (N,) raises the surge inputs' lower bounds (``shields.rows.speed_limit``; empty: none)."""
    q[:] = q_base
    lb[:] = lb_base
    for i in range(surge_floor.shape[0]):
        lb[2 * i] = max(lb[2 * i], surge_floor[i])
    for i in range(proposal.shape[0]):
        q[i] = -action_weight * proposal[i]
    n, k = clf_lg.shape[0], cbf_lg.shape[0]
    if recovery_gain > 0.0:  # only with slack gains (assemble)
        for m in range(k):
            if h_bar_hat[m] > 0.0:
                lb[cbf_start + m] = recovery_gain
    at = 0
    if clf:
        for col in range(2):
            values[at:at + n] = clf_lg[:, col] * tau_max[col]
            at += n
        values[at:at + n] = -v_hat
        at += n
        h[:n] = clf_rhs
    offset = n if clf else 0
    for col in range(2):
        values[at:at + k] = cbf_lg[:, col] * tau_max[col]
        at += k
    for col in range(2):
        for m in range(k):
            if has_b[m]:
                values[at] = cbf_lg[m, 2 + col] * tau_max[col]
                at += 1
    if slack_gain:
        values[at:at + k] = h_bar_hat
        at += k
        h[offset:offset + k] = cbf_rhs
    else:
        h[offset:offset + k] = cbf_rhs - cbf_gain * h_bar_hat
    if elastic:  # G z - e <= h
        values[at:at + offset + k] = -1.0


@njit(cache=True)
def _cut_values(curvature, points, values, h):
    """Non-zeros and right-hand sides of the sampled CLF row's epigraph (``shields.rows.clf``), the
    last ones of ``values`` and ``h``: ``+1`` on ``t_c`` in the CLF row, and per tangent point
    ``p`` the cut ``q p a_c - t_c <= q p^2 / 2`` of ``t_c >= q a_c^2 / 2``."""
    n, cuts = curvature.shape[0], points.shape[2]
    base, top = values.shape[0] - (2 * n + 4 * n * cuts), h.shape[0] - 2 * n * cuts
    values[base:base + 2 * n] = 1.0
    for i in range(n):
        for c in range(2):
            for j in range(cuts):
                at = (2 * i + c) * cuts + j
                p = points[i, c, j]
                values[base + 2 * n + at] = curvature[i, c] * p
                h[top + at] = 0.5 * curvature[i, c] * p * p
    values[base + 2 * n + 2 * n * cuts:] = -1.0


def unpack(z: np.ndarray, structure: QPStructure
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split a solution into (actions (N, 2), delta_1 (N,), delta_k (K,), elastic (rows,));
    absent slacks NaN, absent elastic variables zero."""
    n, clf, cbf, elastic, (no_d1, no_dk, no_elastic) = structure.unpack_plan
    return (z[:2 * n].reshape(n, 2), no_d1 if clf is None else z[clf],
            no_dk if cbf is None else z[cbf], no_elastic if elastic is None else z[elastic])
