"""The decentralized strategy (``ShieldConfig.mode="decentralized"``): one small QP per agent.

Agent ``i``'s QP holds its two inputs, its CLF slack (and the sampled CLF row's epigraph), its
own barriers ``h_R, h_phi, h_c`` and one *half* row per pair it belongs to, limited to the pairs
whose ``h_bar`` can reach 0 within the step (``shields.strategies.neighbour_bound``). No variable
is shared,
so the agents' QPs are independent; they are solved in one call as the block-diagonal QP
(``shields.solve.qp`` on a :class:`HalfRowLayout`), which is the same as solving them one by one.

Split rule. The joint pair row (eq. C3/C4 on ``h_bar``) reads, with ``b = -L_f h_bar -
gamma |dh_bar/dp| - margin``::

    L_g,i h_bar tau_i + L_g,j h_bar tau_j + delta h_bar_hat <= b

Agent ``i`` takes the share ``w_i = A_i / (A_i + A_j)`` proportional to its control authority
``A_i = sum_c |L_g,i,c h_bar| tau_max,c`` (the most it can lower the row within the box) and
enforces ``L_g,i h_bar tau_i + delta_i w_i h_bar_hat <= w_i b`` with its own gain ``delta_i``.

- Both comply: the two half rows add up to the joint row with ``delta = w_i delta_i + w_j
  delta_j``, a convex combination, so within the same bounds ``[lb, 1/dt]`` as each: the joint
  row holds, and ``certified`` (checked on the joint row at the applied actions) means what it
  means in centralized mode. The reported ``delta`` of a pair is that ``delta``.
- Feasibility: taken alone with the box, agent ``i``'s half row is feasible iff
  ``-A_i <= w_i b``; for ``A_i > 0`` that is ``-(A_i + A_j) <= b``, so both half rows are
  feasible iff the joint row is (an agent without authority takes no share). The split loses no
  feasibility row by row; an agent with several binding rows can still be infeasible where the
  joint QP is not (it would shift load between pairs), and then falls back.
- One falls back (elastic, per row): its half row relaxed by ``e_i`` while the partner's holds,
  the joint row holds only up to ``e_i`` - the partner's share alone is not enough. One round
  of negotiation follows (:meth:`Decentralized.retry_rows`): the partner, whose half row was not
  relaxed, solves again with its share lowered by ``e_i`` (``w_j b - e_i``), so where it can
  absorb the shortfall the joint row holds again; what it cannot absorb (its own relaxation
  ``e_j'``) is left. The pair's remaining relaxation (``e_i + e_j' - e_i`` transferred, i.e.
  what the two halves together miss of the joint row) is reported under ``relaxed`` for both
  agents, which are both flagged ``fallback``, and the pair is not certified. Braking (no solve
  at all) brakes every agent, as in centralized mode.
- Then (``ShieldConfig.cluster.resolve``, :meth:`Decentralized.resolve`) the neighbourhood of
  every agent still relaxed is solved again as one joint elastic QP
  (``shields.strategies.cluster``): an
  agent whose own row gives way because its halves block it, or which cannot trade load
  between its pairs, gets its partners' help there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache

import numpy as np

from marine_env.safety import BarrierLayout
from shields.resolved import ResolvedShield
from shields.solve.qp import QPStructure, Rows, unpack
from shields.strategies.cluster import ClusterOutcome, resolve_clusters
from shields.strategies.neighbour_bound import active_pairs


@dataclass(frozen=True, eq=False)
class NeighbourLayout(BarrierLayout):
    """A :class:`BarrierLayout` on a given pair array (compared by identity)."""

    pair_array: np.ndarray = field(default=None, repr=False)

    def __eq__(self, other) -> bool:
        return self is other

    def __hash__(self) -> int:
        return id(self)

    @cached_property
    def pairs(self) -> np.ndarray:
        return np.asarray(self.pair_array, dtype=np.int64).reshape(-1, 2)

    @cached_property
    def names(self) -> tuple[str, ...]:
        """As ``BarrierLayout.names``; the own barriers' names are built once per N."""
        return tuple(f"h_ij[{i},{j}]" for i, j in self.pairs.tolist()) + _own_names(
            self.n_agents)

    @cached_property
    def of_agent(self) -> tuple[np.ndarray, ...]:
        """Barrier indices of each agent, ascending (one sort, not one scan per agent)."""
        pairs = np.flatnonzero(self.has_b)
        owner = np.concatenate([self.agent_a, self.agent_b[pairs]])
        index = np.concatenate([np.arange(self.n_barriers), pairs])
        order = np.lexsort((index, owner))
        counts = np.bincount(owner, minlength=self.n_agents)
        return tuple(np.split(index[order], np.cumsum(counts)[:-1]))


@lru_cache(maxsize=4)
def _own_names(n: int) -> tuple[str, ...]:
    return BarrierLayout(n, pair_list=[]).names


@dataclass(frozen=True, eq=False)
class HalfRowLayout:
    """The rows of the agents' QPs, each owned by one agent: the pairs' halves for their first
    agents, then for their second agents, then the own barriers (what ``shields.solve.qp`` reads of
    a
    layout; compared by identity)."""

    n_agents: int
    kind: np.ndarray
    agent_a: np.ndarray

    @classmethod
    def of(cls, layout: BarrierLayout) -> HalfRowLayout:
        p = layout.n_pairs
        kind = np.concatenate([layout.kind[:p], layout.kind])
        owner = np.concatenate([layout.agent_a[:p], layout.agent_b[:p], layout.agent_a[p:]])
        return cls(layout.n_agents, kind, owner)

    @property
    def n_barriers(self) -> int:
        return len(self.kind)

    @property
    def agent_b(self) -> np.ndarray:
        return self.agent_a

    @cached_property
    def has_b(self) -> np.ndarray:
        return np.zeros(self.n_barriers, dtype=bool)


def split_weights(cbf_lg: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Share ``w_i = A_i / (A_i + A_j)`` of each pair row taken by its first agent (P,), from the
    pair rows' ``L_g h_bar`` (P, 4); ``1/2`` where neither agent has any authority."""
    authority_a = np.abs(cbf_lg[:, :2]) @ tau_max
    authority_b = np.abs(cbf_lg[:, 2:]) @ tau_max
    total = authority_a + authority_b
    return np.divide(authority_a, total, out=np.full(len(total), 0.5), where=total > 0.0)


def split_budget(cbf_lg: np.ndarray, rhs: np.ndarray, h_bar_hat: np.ndarray,
                 tau_max: np.ndarray, proposal: np.ndarray, pairs: np.ndarray,
                 share: np.ndarray, gain_max: float, recovery_gain: float) -> np.ndarray:
    """The first agents' parts ``b_i`` of the pair rows' budgets ``b`` (P,); the second
    agents get ``b - b_i``, and the gain term ``delta h_bar_hat`` is split by ``share``.

    With ``l = L_g h_bar tau_max`` per agent and the proposals ``p``, the joint row
    ``l_i a_i + l_j a_j <= b`` alone (the gain term aside) has the least-squares answer
    ``a = p - nu l`` with the price ``nu = max(0, (l_i p_i + l_j p_j - b) / (|l_i|^2 +
    |l_j|^2))``, which the centralized QP would give: ``b_i = l_i p_i - nu |l_i|^2`` (an
    inactive row's slack ``b - l.p`` is split by the shares). An agent whose proposal already
    lowers the row is asked for no more, and its partner keeps that room; an agent whose
    proposal raises it pays for its own push. Then, with the room the gain can give
    (``-delta h_bar_hat`` at its best bound), the effective budget ``B_i = b_i + room w_i``
    is clipped into ``[-A_i, B + A_j]`` (``A`` the authorities of :func:`split_weights`): each
    half row is feasible within the box whenever the joint row is, and the halves still add
    up to it."""
    l_a, l_b = cbf_lg[:, :2] * tau_max, cbf_lg[:, 2:] * tau_max
    own_a = np.einsum("pc,pc->p", l_a, proposal[pairs[:, 0]])
    own_b = np.einsum("pc,pc->p", l_b, proposal[pairs[:, 1]])
    norm_a, norm_b = np.einsum("pc,pc->p", l_a, l_a), np.einsum("pc,pc->p", l_b, l_b)
    excess = own_a + own_b - rhs
    total = norm_a + norm_b
    price = np.divide(excess, total, out=np.zeros_like(excess), where=total > 0.0)
    first = np.where(excess > 0.0, own_a - price * norm_a, own_a - share * excess)
    room = -np.where(h_bar_hat <= 0.0, gain_max, recovery_gain) * h_bar_hat
    authority_a, authority_b = np.abs(l_a).sum(axis=1), np.abs(l_b).sum(axis=1)
    effective = np.clip(first + share * room, -authority_a,
                        np.maximum(rhs + room + authority_b, -authority_a))
    return effective - share * room


class Decentralized:
    """The strategy of the module docstring (``shields.strategies.centralized`` for the
    interface)."""

    name = "decentralized"
    block_diagonal = True  # no variable shared between agents: shields.solve.batch_qp

    def __init__(self, model, resolved: ResolvedShield) -> None:
        self.model, self.resolved = model, resolved
        self._last: tuple | None = None  # (pairs, layout, structures): reused while unchanged
        self._share: np.ndarray | None = None  # the last qp_rows' split, for unpack
        self._moved: np.ndarray | None = None  # shortfalls moved to partners (half rows)
        self._pending: np.ndarray | None = None

    def layout(self, x_hat: np.ndarray) -> NeighbourLayout:
        m = self.model
        r = self.resolved
        pairs = active_pairs(x_hat, m.eps, m.dt, m.vessel, m.gamma, r.h_bar_gain,
                             m.scenario.safety_distance, r.sigma, r.pair_lead)
        if self._last is not None and np.array_equal(self._last[0], pairs):
            return self._last[1]  # same pattern: the solver session is only updated
        layout = NeighbourLayout(m.layout.n_agents, pair_array=pairs)
        halves = HalfRowLayout.of(layout)
        structures = tuple(QPStructure(halves, r.clf, r.slack_gain, elastic=elastic,
                                       clf_cuts=r.clf_cuts) for elastic in (False, True))
        self._last = (pairs, layout, structures)
        return layout

    def structures(self, layout: NeighbourLayout) -> tuple[QPStructure, QPStructure]:
        if self._last is None or self._last[1] is not layout:
            raise ValueError("Decentralized.structures: expected the layout of the last "
                             "layout(x_hat) call")
        return self._last[2]

    def qp_rows(self, rows: Rows, layout: NeighbourLayout,
                proposal: np.ndarray | None = None) -> Rows:
        """The half rows (module docstring), owner's coefficients in slot a; with the
        ``proposal``, each pair's budget split by :func:`split_budget`."""
        p, k = layout.n_pairs, layout.n_barriers
        tau_max = self.model.action_scale
        share = split_weights(rows.cbf_lg[:p], tau_max)
        self._share, self._moved = share, None
        rhs = rows.cbf_rhs[:p]
        if proposal is None:
            first = share * rhs
        else:
            r = self.resolved
            first = split_budget(rows.cbf_lg[:p], rhs, rows.h_bar_hat[:p], tau_max, proposal,
                                 layout.pairs, share, r.gain_max, r.recovery_gain)
        weight = np.concatenate([share, 1.0 - share, np.ones(k - p)])
        source = np.concatenate([np.arange(p), np.arange(p), np.arange(p, k)])
        lg = np.zeros((k + p, 4))
        lg[:p, :2], lg[p:2 * p, :2] = rows.cbf_lg[:p, :2], rows.cbf_lg[:p, 2:]
        lg[2 * p:, :2] = rows.cbf_lg[p:, :2]
        cbf_rhs = np.concatenate([first, rhs - first, rows.cbf_rhs[p:]])
        return replace(rows, cbf_lg=lg, cbf_rhs=cbf_rhs,
                       h_bar_hat=weight * rows.h_bar_hat[source])

    def unpack(self, z: np.ndarray, structure: QPStructure, layout: NeighbourLayout):
        """Actions, CLF slacks, each barrier's gain (a pair's: ``w_i delta_i + w_j delta_j``)
        and elastic amounts (a pair's: ``e_i + e_j``, the joint row's relaxation)."""
        actions, d1, gains, elastic = unpack(z, structure)
        p, share, n_clf = layout.n_pairs, self._share, structure.n_clf_rows
        gains = np.concatenate([share * gains[:p] + (1.0 - share) * gains[p:2 * p],
                                gains[2 * p:]])
        rows = elastic[n_clf:]
        if self._moved is not None:  # the halves' joint shortfall: less what was moved
            rows = np.concatenate([rows[:2 * p] - self._moved, rows[2 * p:]])
        pair = np.maximum(rows[:p] + rows[p:2 * p], 0.0)
        elastic = np.concatenate([elastic[:n_clf], pair, rows[2 * p:]])
        return actions, d1, gains, elastic

    def retry_rows(self, rows: Rows, z: np.ndarray, structure: QPStructure,
                   layout: NeighbourLayout) -> Rows | None:
        """The half rows again, each pair's shortfall moved to the partner whose half held
        (module docstring); None when no pair has exactly one half relaxed."""
        p = layout.n_pairs
        start = structure.elastic_slice.start + structure.n_clf_rows
        relaxed = z[start:start + 2 * p]
        relaxed = np.where(relaxed > 1e-7, relaxed, 0.0)  # shields.fallback.RELAXED_TOL
        first, second = relaxed[:p], relaxed[p:]
        moved = np.concatenate([np.where(first == 0.0, second, 0.0),
                                np.where(second == 0.0, first, 0.0)])
        if not np.any(moved > 0.0):
            return None
        self._pending = moved
        k = len(rows.cbf_rhs)
        return replace(rows, cbf_rhs=rows.cbf_rhs - np.concatenate([moved, np.zeros(k - 2 * p)]))

    def accept_retry(self, ok: bool) -> None:
        self._moved = self._pending if ok else None
        self._pending = None

    def resolve(self, rows: Rows, layout: NeighbourLayout, proposal: np.ndarray,
                answer: tuple, weights) -> ClusterOutcome | None:
        """The neighbourhood re-solve (``shields.strategies.cluster``) of the unpacked elastic
        ``answer``; None when it is off or no barrier row is relaxed."""
        if not self.resolved.cluster_resolve:
            return None
        return resolve_clusters(rows, layout, proposal, answer, self.resolved, weights,
                                self.model.action_scale)
