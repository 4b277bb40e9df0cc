"""The decentralized strategy's neighbourhood re-solve (``ShieldConfig.cluster``).

After the elastic fallback of the agents' QPs (and the shares-moved retry,
``shields.strategies.decentralized``), an agent can still carry a relaxed row that the joint QP
over it and
its neighbours would meet: its own row (``h_R``, ``h_phi``, ``h_c``) relaxed because its pair
halves block the way out, or several binding pair halves it cannot trade off. Here those
agents' neighbourhoods are solved again as joint elastic QPs (the centralized form):

1. **Seeds**: the agents with a relaxed barrier row (elastic amount above
   ``shields.fallback.RELAXED_TOL``; a relaxed goal (CLF) row is no safety fallback and seeds
   nothing). **Clusters**: the seeds and every agent within ``cluster.hops`` hops of one over
   the pairs of the step's ``NeighbourLayout``, split into the connected components of those
   pairs (:func:`clusters_of`).
2. Each cluster is ONE joint elastic QP over its agents' variables (:func:`cluster_rows` on a
   :class:`ClusterLayout`, assembled by ``shields.solve.qp.assemble``, solved by
   ``shields.solve.solver.solve``; the clusters share no variable, so they are solved in one call
   as a block-diagonal QP, one block per cluster): the full joint pair row (eq. C3/C4 on
   ``h_bar``) for a pair inside the cluster, each cluster agent's own rows, its CLF row as in
   the agent QPs. A pair between a cluster agent ``i`` and an agent ``j`` outside keeps
   ``j``'s solved action ``a_j*`` fixed: ``i``'s row is the joint row with the remaining budget
   ``b - L_g,j h_bar tau_j*`` (``tau_j* = a_j* tau_max``), so it holds iff the joint row holds
   at the applied actions.
3. A cluster's answer is taken where the solve succeeded and its weighted relaxation (the
   elastic penalty ``sum_r p_r (w_l e_r + 1/2 w_q e_r^2)``) is no larger than that of the
   amounts it replaces (the reported ones of the same rows); agents outside every taken cluster
   keep their answer bit for bit. The taken answers are written in the step's barrier order:
   a pair's gain and elastic amount are the joint row's, so ``relaxed``, ``delta``,
   ``fallback`` and ``certified`` mean what they mean for the agents' QPs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from shields.fallback import RELAXED_TOL
from shields.resolved import ResolvedShield
from shields.solve.qp import QPStructure, Rows, Weights, assemble, unpack
from shields.solve.solver import resolve_solver, solve

#: ``cluster.solver="auto"``: the compiled block solver (``shields.solve.batch_qp``, dense per
#: block) takes the clusters while the largest has at most this many agents; above, the joint
#: QP's size picks (``shields.solve.solver.resolve_solver``): a cluster's dense IPM grows as its
#: agents cubed (``scripts.bench_cluster --cluster-solver batch piqp`` compares them).
CLUSTER_BATCH_MAX_AGENTS = 16


@dataclass(frozen=True, eq=False)
class ClusterLayout:
    """The rows of the clusters' joint QPs (what ``shields.solve.qp`` reads of a layout; compared by
    identity): per row its kind, its agents (local: the clusters' agents in cluster order) and
    whether it couples two of them (a pair inside a cluster)."""

    n_agents: int
    kind: np.ndarray
    agent_a: np.ndarray
    agent_b: np.ndarray
    has_b: np.ndarray

    @property
    def n_barriers(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class Clusters:
    """The step's clusters: ``members`` the agents (global indices) in cluster order,
    ``start`` where each cluster begins in it (C+1,), ``barriers`` the step's barriers in the
    joint QPs' row order and ``row_label`` the cluster of each of those rows."""

    members: np.ndarray
    start: np.ndarray
    barriers: np.ndarray
    row_label: np.ndarray

    @property
    def n_clusters(self) -> int:
        return len(self.start) - 1

    @cached_property
    def member_label(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_clusters), np.diff(self.start))

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.start)


def clusters_of(seeds: np.ndarray, pairs: np.ndarray, n_agents: int, hops: int) -> Clusters:
    """Clusters of ``seeds`` (N,) bool over ``pairs`` (P, 2): the seeds and the agents within
    ``hops`` hops, split into connected components of the pairs between them, each cluster's
    agents ascending, clusters by their first agent. Rows: every pair with an agent in a cluster
    (in the step's pair order), then the own barriers (``h_R``, ``h_phi``, ``h_c`` of
    ``marine_env.safety.BarrierLayout``) of the clusters' agents."""
    chosen = np.asarray(seeds, dtype=bool).copy()
    a, b = pairs[:, 0], pairs[:, 1]
    for _ in range(hops):
        reached = chosen.copy()
        reached[b[chosen[a]]] = True
        reached[a[chosen[b]]] = True
        if np.array_equal(reached, chosen):
            break
        chosen = reached
    inside = chosen[a] & chosen[b]
    graph = coo_matrix((np.ones(int(inside.sum())), (a[inside], b[inside])),
                       shape=(n_agents, n_agents))
    _, component = connected_components(graph, directed=False)
    agents = np.flatnonzero(chosen)
    # clusters numbered by their first (smallest) agent: agents are ascending already
    _, first, label = np.unique(component[agents], return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    label = rank[label]
    order = np.lexsort((agents, label))
    members = agents[order]
    start = np.searchsorted(label[order], np.arange(len(first) + 1))
    cluster_of = np.full(n_agents, -1)
    cluster_of[members] = label[order]
    touched = np.flatnonzero(chosen[a] | chosen[b])
    owner = np.where(chosen[a[touched]], a[touched], b[touched])
    p = len(pairs)
    own = (p + np.arange(3)[:, None] * n_agents + members[None, :]).ravel()
    own_owner = np.tile(members, 3)
    barriers = np.concatenate([touched, own])
    row_label = cluster_of[np.concatenate([owner, own_owner])]
    return Clusters(members, start, barriers, row_label)


def cluster_rows(rows: Rows, layout, clusters: Clusters, actions: np.ndarray,
                 tau_max: np.ndarray) -> tuple[Rows, ClusterLayout]:
    """The clusters' joint rows (module docstring) from the step's ``rows`` (physical, in the
    step's barrier order of ``layout``) and the agents' solved ``actions`` (N, 2, normalized):
    a pair with one agent outside keeps the cluster agent's coefficients in slot a and the
    remaining budget ``b - L_g,j h_bar tau_j*``."""
    n, m = layout.n_agents, len(clusters.members)
    local = np.full(n, -1)
    local[clusters.members] = np.arange(m)
    k = clusters.barriers
    a, b = layout.agent_a[k], layout.agent_b[k]
    pair = layout.has_b[k]
    in_a, in_b = local[a] >= 0, local[b] >= 0
    lg = rows.cbf_lg[k].copy()
    rhs = rows.cbf_rhs[k].copy()
    tau = actions * tau_max
    only_a = pair & in_a & ~in_b  # the second agent outside: its push moves to the budget
    rhs[only_a] -= np.einsum("rc,rc->r", lg[only_a, 2:], tau[b[only_a]])
    lg[only_a, 2:] = 0.0
    only_b = pair & ~in_a & in_b  # the first agent outside: the cluster agent into slot a
    rhs[only_b] -= np.einsum("rc,rc->r", lg[only_b, :2], tau[a[only_b]])
    lg[only_b, :2], lg[only_b, 2:] = lg[only_b, 2:], 0.0
    joint = pair & in_a & in_b
    owner = np.where(in_a, local[a], local[b])
    second = np.where(joint, local[b], owner)
    members, sampled = clusters.members, rows.clf_points is not None  # sampled CLF row
    cluster = Rows(clf_lg=rows.clf_lg[members], clf_rhs=rows.clf_rhs[members],
                   v_hat=rows.v_hat[members], cbf_lg=lg, cbf_rhs=rhs, h_bar_hat=rows.h_bar_hat[k],
                   clf_curvature=rows.clf_curvature[members] if sampled else None,
                   clf_points=rows.clf_points[members] if sampled else None,
                   surge_floor=None if rows.surge_floor is None else rows.surge_floor[members])
    return cluster, ClusterLayout(m, layout.kind[k], owner, second, joint)


def weighted_relaxation(elastic: np.ndarray, kinds: np.ndarray, n_clf: int, labels: np.ndarray,
                        n_clusters: int, weights: Weights) -> np.ndarray:
    """Per cluster, the elastic penalty ``sum_r p_r (w_l e_r + 1/2 w_q e_r^2)`` of its rows'
    amounts ``elastic`` (the CLF rows' ``n_clf`` first, then the barrier rows of ``kinds``;
    ``labels`` the cluster of each row; amounts below ``RELAXED_TOL`` count as 0)."""
    e = np.where(elastic > RELAXED_TOL, elastic, 0.0)
    priority = np.concatenate([np.full(n_clf, weights.elastic_clf_priority),
                               np.asarray(weights.elastic_priority)[kinds]])
    cost = priority * (weights.elastic_linear * e + 0.5 * weights.elastic * e * e)
    return np.bincount(labels, weights=cost, minlength=n_clusters)


@dataclass(frozen=True)
class ClusterOutcome:
    """What a re-solve did: the answer (actions, CLF slacks, gains, elastic amounts, in the
    step's order), a message, its wall time and its solver's time."""

    answer: tuple
    message: str
    wall_time: float
    solver_time: float


def resolve_clusters(rows: Rows, layout, proposal: np.ndarray, answer: tuple,
                     resolved: ResolvedShield, weights: Weights, tau_max: np.ndarray
                     ) -> ClusterOutcome | None:
    """The re-solve of the module docstring on the agents' QPs' ``answer = (actions, d1, dk,
    elastic)`` (``Decentralized.unpack``) under the options ``resolved`` (``cluster_hops``,
    ``cluster_solver``, ...); None where no barrier row is relaxed."""
    start = time.perf_counter()
    actions, d1, dk, elastic = answer
    n = layout.n_agents
    n_clf = n if resolved.clf else 0
    relaxed = elastic[n_clf:] > RELAXED_TOL
    if not relaxed.any():
        return None
    seeds = np.zeros(n, dtype=bool)
    seeds[layout.agent_a[relaxed]] = True
    seeds[layout.agent_b[relaxed]] = True
    clusters = clusters_of(seeds, layout.pairs, n, resolved.cluster_hops)
    joint, joint_layout = cluster_rows(rows, layout, clusters, actions, tau_max)
    structure = QPStructure(joint_layout, resolved.clf, resolved.slack_gain, elastic=True,
                            clf_cuts=resolved.clf_cuts)
    problem = assemble(joint, proposal[clusters.members], tau_max, structure, weights)
    solver = resolved.cluster_solver
    if solver == "auto":
        solver = resolve_solver(resolved.solver, structure.n_vars,
                                structure.n_cut_rows > 0 and structure.elastic,
                                blocks=int(clusters.sizes.max()) <= CLUSTER_BATCH_MAX_AGENTS)
    result = solve(problem, solver, resolved.residual_tol)
    sizes = ", ".join(map(str, clusters.sizes.tolist()))
    head = f"clusters re-solved ({clusters.n_clusters}, agents {sizes})"
    if not result.ok:
        return ClusterOutcome(answer, f"{head}: {result.status} {result.message}; kept",
                              time.perf_counter() - start, result.solver_time)
    new_actions, new_d1, new_dk, new_elastic = unpack(result.z, structure)
    c_clf = structure.n_clf_rows
    members, k = clusters.members, clusters.barriers
    labels = np.concatenate([clusters.member_label[:c_clf], clusters.row_label])
    old = np.concatenate([elastic[members[:c_clf]], elastic[n_clf + k]])
    count = clusters.n_clusters
    before = weighted_relaxation(old, joint_layout.kind, c_clf, labels, count, weights)
    after = weighted_relaxation(new_elastic, joint_layout.kind, c_clf, labels, count, weights)
    take = after <= before + 1e-9 * (1.0 + before)
    agents, barrier_rows = take[clusters.member_label], take[clusters.row_label]
    actions, d1, dk, elastic = actions.copy(), d1.copy(), dk.copy(), elastic.copy()
    actions[members[agents]] = new_actions[agents]
    d1[members[agents]] = new_d1[agents]
    dk[k[barrier_rows]] = new_dk[barrier_rows]
    if c_clf:
        elastic[members[agents]] = new_elastic[:c_clf][agents]
    elastic[n_clf + k[barrier_rows]] = new_elastic[c_clf:][barrier_rows]
    message = f"{head}: {int(take.sum())} taken; {result.message}".rstrip("; ")
    return ClusterOutcome((actions, d1, dk, elastic), message, time.perf_counter() - start,
                          result.solver_time)


__all__ = ["CLUSTER_BATCH_MAX_AGENTS", "ClusterLayout", "Clusters", "ClusterOutcome",
           "clusters_of", "cluster_rows", "resolve_clusters", "weighted_relaxation"]
