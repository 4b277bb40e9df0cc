"""A compiled solver for block-diagonal QPs with a diagonal cost (the decentralized mode's).

The QP of ``shields.solve.qp`` (``min 1/2 z' diag(p) z + q' z  s.t.  G z <= h, lb <= z <= ub``)
splits
into independent blocks wherever no row couples two groups of variables: in decentralized mode
(``shields.strategies.decentralized``) one block per agent, its two inputs, CLF slack, gains and
elastic
variables and its own rows (``shields.solve.batch_blocks.blocks_of``, once per structure).
:func:`solve_blocks` solves every block in one compiled call, each with a dense primal-dual
interior point method (Mehrotra predictor-corrector, infeasible start, the bounds as their own
slack pairs; the kernel is :mod:`shields.solve.batch_ipm`). Its Newton system
``D dz + G' dlam = r``, ``G dz - (S / Lambda) dlam = ...``
(``D = p + Ml/Sl + Mu/Su``) is reduced to the variables in several rows (the two inputs): every
variable private to one row (a gain, the CLF slack, an elastic variable) is eliminated row by
row (``shields.solve.batch_ipm._direction``), so a block factorizes a 2x2 matrix per iteration.

Per block the answer is one of :data:`STATUSES`: ``solved`` (residuals and gap within ``tol``),
``inaccurate`` (stalled or out of iterations within ``ACCEPT`` of them: accepted, counted by
the caller), ``infeasible`` (a Farkas certificate ``y >= 0, A' y ~ 0, b' y < 0`` of the rows
and bounds), ``max_iter``, ``numerical`` (a non-positive pivot or a non-finite iterate). The
caller (``shields.solve.solver``) checks the assembled residual of every answer, as for any solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from shields.solve.batch_blocks import Blocks, blocks_of  # noqa: F401 - re-exported
from shields.solve.batch_ipm import LB, N_ROW_BUFFERS, N_VAR_BUFFERS, UB, C, H, P, Z, _ipm

#: Per-block outcomes, by code.
STATUSES = ("solved", "inaccurate", "infeasible", "max_iter", "numerical")
ACCEPTED = 1  # codes up to this one are answers (solved, inaccurate)
#: Relative tolerance on the primal and dual residuals and on the duality gap.
TOL = 1e-9
#: A block that stalls or runs out of iterations is accepted within this (then ``inaccurate``).
ACCEPT = 1e-7
MAX_ITER = 60


@dataclass(frozen=True)
class BatchResult:
    """``z`` (every block's answer; meaningful where the block's status is accepted), the
    status code and iteration count of each block (:data:`STATUSES`), and the compiled call's
    wall time."""

    z: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    wall_time: float
    problem: object = None  # the QPProblem solved

    @property
    def ok(self) -> bool:
        return bool((self.status <= ACCEPTED).all())

    def summary(self) -> str:
        """Counts of the blocks not ``solved`` and the first of them, for messages."""
        parts = []
        for code in range(1, len(STATUSES)):
            which = np.flatnonzero(self.status == code)
            if len(which):
                more = " ..." if len(which) > 5 else ""
                parts.append(f"{len(which)} {STATUSES[code]} (blocks {which[:5].tolist()}{more})")
        return (f"batch IPM: {len(self.status)} blocks, at most "
                f"{self.iterations.max(initial=0)} iterations"
                + (f"; {', '.join(parts)}" if parts else ""))


def solve_blocks(problem, tol: float = TOL, max_iter: int | None = None,
                 known: tuple[np.ndarray, np.ndarray] | None = None) -> BatchResult:
    """Solve a ``shields.solve.qp.QPProblem`` block by block (module docstring); ``max_iter``
    defaults to :data:`MAX_ITER`. ``known = (z, mask)``: the blocks where ``mask`` is True
    already have their answer in ``z`` (copied, status ``solved``, 0 iterations)."""
    b = blocks_of(problem.structure)
    max_iter = MAX_ITER if max_iter is None else max_iter
    if known is None:
        known = (np.zeros(problem.structure.n_vars), np.zeros(b.n_blocks, dtype=bool))
    start = time.perf_counter()
    z, status, iterations = _solve_all(
        problem.p_diag, problem.q, problem.lb, problem.ub, problem.h, problem.g_values,
        b.var_ptr, b.var_index, b.row_ptr, b.row_index, b.nz_ptr, b.nz_index, b.nz_col,
        b.shared, b.private_row, tol, ACCEPT, max_iter, known[0], known[1])
    return BatchResult(z, status, iterations, time.perf_counter() - start, problem)


@njit(cache=True)
def _solve_all(p, q, lb, ub, h, values, var_ptr, var_index, row_ptr, row_index, nz_ptr,
               nz_index, nz_col, shared, private_row, tol, accept, max_iter, z_known,
               is_known):
    n_blocks = var_ptr.shape[0] - 1
    n_max, m_max, nz_max, s_max = 1, 1, 1, 1
    for b in range(n_blocks):
        n_max = max(n_max, var_ptr[b + 1] - var_ptr[b])
        m_max = max(m_max, row_ptr[b + 1] - row_ptr[b])
        nz_max = max(nz_max, nz_ptr[row_ptr[b + 1]] - nz_ptr[row_ptr[b]])
        count = 0
        for at in range(var_ptr[b], var_ptr[b + 1]):
            count += shared[at] >= 0
        s_max = max(s_max, count)
    z = np.zeros(p.shape[0])
    status = np.zeros(n_blocks, dtype=np.int64)
    iterations = np.zeros(n_blocks, dtype=np.int64)
    v = np.zeros((N_VAR_BUFFERS, n_max))
    w = np.zeros((N_ROW_BUFFERS, m_max))
    kkt = np.zeros((s_max, s_max))
    rhs = np.zeros(s_max)
    shared_vars = np.zeros(s_max, dtype=np.int64)
    has_l = np.zeros(n_max, dtype=np.bool_)
    has_u = np.zeros(n_max, dtype=np.bool_)
    g_val = np.zeros(nz_max)
    g_col = np.zeros(nz_max, dtype=np.int64)
    g_ptr = np.zeros(m_max + 1, dtype=np.int64)
    for b in range(n_blocks):
        v0, n = var_ptr[b], var_ptr[b + 1] - var_ptr[b]
        if is_known[b]:
            for j in range(n):
                z[var_index[v0 + j]] = z_known[var_index[v0 + j]]
            continue
        r0, m = row_ptr[b], row_ptr[b + 1] - row_ptr[b]
        base = nz_ptr[r0]
        ns = 0
        for j in range(n):
            k = var_index[v0 + j]
            v[P, j], v[C, j], v[LB, j], v[UB, j] = p[k], q[k], lb[k], ub[k]
            if shared[v0 + j] >= 0:
                shared_vars[ns] = j
                ns += 1
        for i in range(m):
            w[H, i] = h[row_index[r0 + i]]
            g_ptr[i + 1] = nz_ptr[r0 + i + 1] - base
        for k in range(nz_ptr[r0 + m] - base):
            g_val[k] = values[nz_index[base + k]]
            g_col[k] = nz_col[base + k]
        status[b], iterations[b] = _ipm(
            n, m, ns, v, w, kkt, rhs, shared[v0:v0 + n], private_row[v0:v0 + n],
            shared_vars, has_l, has_u, g_val, g_col, g_ptr, tol, accept, max_iter)
        for j in range(n):
            z[var_index[v0 + j]] = v[Z, j]
    return z, status, iterations
