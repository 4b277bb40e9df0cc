"""Index bookkeeping of the QP of ``shields.solve.qp``: where each variable, row and non-zero of
``G``
sits for one barrier layout and option set (the decision vector and rows are stated in
``shields.solve.qp``'s docstring)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from marine_env.safety import BarrierLayout


@dataclass(frozen=True)
class QPStructure:
    """Index bookkeeping of the QP for one agent count and option set (built once)."""

    layout: BarrierLayout
    clf: bool
    slack_gain: bool
    elastic: bool = False  # one non-negative elastic variable per row (shields.fallback)
    clf_cuts: int = 0  # tangent cuts per input channel of the sampled CLF row (shields.rows.clf)

    @property
    def n_agents(self) -> int:
        return self.layout.n_agents

    @cached_property
    def n_actions(self) -> int:
        return 2 * self.n_agents

    @cached_property
    def clf_slice(self) -> slice:
        start = self.n_actions
        return slice(start, start + (self.n_agents if self.clf else 0))

    @cached_property
    def cbf_slice(self) -> slice:
        start = self.clf_slice.stop
        return slice(start, start + (self.layout.n_barriers if self.slack_gain else 0))

    @cached_property
    def elastic_slice(self) -> slice:
        """One per CLF and CBF row (the cut rows of the sampled CLF row never bind alone)."""
        start = self.cbf_slice.stop
        return slice(start, start + (self.n_clf_rows + self.layout.n_barriers
                                     if self.elastic else 0))

    @cached_property
    def clf_aux_slice(self) -> slice:
        """The sampled CLF row's epigraph variables ``t_c`` (2 per agent, last)."""
        start = self.elastic_slice.stop
        return slice(start, start + (self.n_actions if self.n_cut_rows else 0))

    @cached_property
    def n_cut_rows(self) -> int:
        """Tangent-cut rows of the sampled CLF row, after the CBF rows."""
        return self.n_actions * self.clf_cuts if self.clf else 0

    @cached_property
    def n_vars(self) -> int:
        return self.clf_aux_slice.stop

    @cached_property
    def n_clf_rows(self) -> int:
        return self.n_agents if self.clf else 0

    @cached_property
    def n_rows(self) -> int:
        return (self.n_agents if self.clf else 0) + self.layout.n_barriers + self.n_cut_rows

    @cached_property
    def n_values(self) -> int:
        """Non-zeros of ``G`` (the length of :attr:`pattern`)."""
        return len(self.pattern[0])

    @cached_property
    def absent_values(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``shields.solve.qp.unpack`` gives for the variables this structure lacks
        (read-only, shared by its steps): ``delta_1`` NaN (N,) without CLF rows, ``delta_k``
        NaN (K,) without slack gains, the elastic amounts 0 (rows,) without elastic
        variables."""
        out = (np.full(self.n_agents, np.nan), np.full(self.layout.n_barriers, np.nan),
               np.zeros(self.n_clf_rows + self.layout.n_barriers))
        for array in out:
            array.setflags(write=False)
        return out

    @cached_property
    def unpack_plan(self) -> tuple:
        """``(N, clf_slice, cbf_slice, elastic_slice, absent_values)`` with the slice of each
        absent part None: what ``shields.solve.qp.unpack`` reads (one lookup per step)."""
        return (self.n_agents, self.clf_slice if self.clf else None,
                self.cbf_slice if self.slack_gain else None,
                self.elastic_slice if self.elastic else None, self.absent_values)

    @cached_property
    def cost_cache(self) -> dict:
        """``id(weights) -> (weights, p_diag, q, lb, ub)`` (:func:`cost_and_bounds`)."""
        return {}

    @cached_property
    def pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of every non-zero of ``G``, in the order :func:`row_values` fills."""
        n, lay = self.n_agents, self.layout
        rows, cols = [], []
        if self.clf:
            agents = np.arange(n)
            rows += [agents, agents, agents]
            cols += [2 * agents, 2 * agents + 1, self.clf_slice.start + agents]
        offset = n if self.clf else 0
        k = np.arange(lay.n_barriers)
        rows += [offset + k, offset + k]
        cols += [2 * lay.agent_a, 2 * lay.agent_a + 1]
        pairs = np.flatnonzero(lay.has_b)
        rows += [offset + pairs, offset + pairs]
        cols += [2 * lay.agent_b[pairs], 2 * lay.agent_b[pairs] + 1]
        if self.slack_gain:
            rows.append(offset + k)
            cols.append(self.cbf_slice.start + k)
        if self.elastic:
            every = np.arange(self.n_clf_rows + lay.n_barriers)
            rows.append(every)
            cols.append(self.elastic_slice.start + every)
        if self.n_cut_rows:  # t_c in the CLF row, then per (agent, channel, cut): a_c and t_c
            channel = np.arange(self.n_actions)
            cut = offset + lay.n_barriers + np.arange(self.n_cut_rows)
            per = np.repeat(channel, self.clf_cuts)
            rows += [channel // 2, cut, cut]
            cols += [self.clf_aux_slice.start + channel, per, self.clf_aux_slice.start + per]
        return np.concatenate(rows), np.concatenate(cols)

    @cached_property
    def csc_order(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indices, indptr, permutation) so that ``data = values[permutation]`` is CSC."""
        rows, cols = self.pattern
        perm = np.lexsort((rows, cols))
        indptr = np.searchsorted(cols[perm], np.arange(self.n_vars + 1))
        return rows[perm].astype(np.int32), indptr.astype(np.int32), perm
