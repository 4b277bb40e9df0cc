"""Which pairs of vessels can matter within one env step: a reach bound from the vessel model and
the pair lists it proves complete (scipy's cKDTree), so that the true-state pair report and the
adversarial current cost O(N log N + P) per step instead of O(N^2) per sub-step.

Speed bound (from the case-study model, ``marine_env.vessel``): with the kinetic energy
``E = 1/2 (m11 u^2 + m22 v^2 + m33 r^2)`` the Coriolis terms cancel in ``dE/dt`` and the drag
terms are <= 0, so ``dE/dt <= u tau_u + r tau_r <= z c`` with ``z = sqrt(2 E)`` and
``c = sqrt(tau_u_max^2 / m11 + tau_r_max^2 / m33)`` (Cauchy-Schwarz). Hence ``z(t) <= z(0) + c t``
and the speed over ground ``|p_dot| <= sqrt(u^2 + v^2) + |w| <= z / sqrt(min(m11, m22)) + gamma``.
Within a step every vessel stays within ``rho_i = REACH_SAFETY * dt * s_i`` of its start,
``s_i = (z_i(0) + c dt) / sqrt(min(m11, m22)) + gamma``; the safety factor covers the RK4 stage
states, and the integrator checks the budget at every stage and sub-step
(``physics.integrate_step_near``; a step that leaves it is recomputed on the full lists).

Pair bound: at every state of the step ``|p_i - p_k| >= d_ik(0) - rho_i - rho_k``, so
``h_ik = d_s^2 - |p_i - p_k|^2 <= d_s^2 - (d_ik(0) - rho_i - rho_k)_+^2`` and no pair with
``d_ik(0) > d_s + rho_i + rho_k`` can have ``h_ik > 0`` within the step. For the per-agent report
(largest pair barrier = closest approach) the pair of ``i`` with its nearest start neighbour
``j*`` reaches ``d_ij*(0) + rho_i + rho_j*`` at most, so only the ``k`` with
``d_ik(0) <= d_i(0) + 2 rho_i + rho_j* + rho_k`` can be closer. :func:`report_pairs` keeps the
pairs within ``r_i = max(d_i(0) + 2 rho_i + rho_j* + rho_max, d_s + rho_i + rho_max)`` of either
agent: every pair that can become active, and each agent's closest approach (its largest ``h_ij``,
``nearest_distance``, and the adversarial current's pair barrier at every stage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from marine_env.neighbours import candidate_pairs
from marine_env.safety import BarrierLayout, SafetySpec, barrier_values, first_level_barrier
from marine_env.vessel import VesselParams

#: Factor on the continuous-time reach that budgets the RK4 stage states (checked each step).
REACH_SAFETY = 1.5
_SLACK = 1e-9  # m: radii widened by this against rounding at the boundary


def speed_bound(states: np.ndarray, vessel: VesselParams, gamma: float, dt: float) -> np.ndarray:
    """Largest speed over ground (N,) each vessel can reach within ``dt`` under any input in the
    box and any current ``|w| <= gamma`` (module docstring)."""
    m11, m22, m33 = vessel.m11, vessel.m22, vessel.m33
    u, v, r = states[:, 3], states[:, 4], states[:, 5]
    z = np.sqrt(m11 * u * u + m22 * v * v + m33 * r * r)
    c = np.sqrt(vessel.tau_u_max**2 / m11 + vessel.tau_r_max**2 / m33)
    return (z + c * dt) / np.sqrt(min(m11, m22)) + gamma


def displacement_budget(states: np.ndarray, vessel: VesselParams, gamma: float,
                        dt: float) -> np.ndarray:
    """``rho_i`` (N,): the distance each vessel may move from its start within the step."""
    return REACH_SAFETY * dt * speed_bound(states, vessel, gamma, dt)


@dataclass(frozen=True)
class PairLists:
    """Pairs ``(i, j)``, ``i < j`` (P, 2), lexicographic, and the same as neighbour lists in CSR
    form: the neighbours of ``i`` are ``idx[ptr[i]:ptr[i + 1]]``, ascending."""

    pairs: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray

    @classmethod
    def from_pairs(cls, pairs: np.ndarray, n_agents: int) -> PairLists:
        first = np.concatenate([pairs[:, 0], pairs[:, 1]])
        second = np.concatenate([pairs[:, 1], pairs[:, 0]])
        order = np.lexsort((second, first))
        ptr = np.zeros(n_agents + 1, dtype=np.int64)
        np.cumsum(np.bincount(first, minlength=n_agents), out=ptr[1:])
        return cls(pairs, ptr, np.ascontiguousarray(second[order]))


def _near(tree: cKDTree, positions: np.ndarray, radius: np.ndarray):
    """``(rows, cols)`` of every ``j != i`` with ``|p_i - p_j| <= radius[i]``: k-nearest queries
    (vectorized), ``k`` doubled for the rows whose k-th neighbour is still inside."""
    n = len(positions)
    rows_out, cols_out = [], []
    todo, k = np.arange(n), min(9, n)
    while len(todo):
        dist, idx = tree.query(positions[todo], k=k)
        dist, idx = dist.reshape(len(todo), k), idx.reshape(len(todo), k)
        full = (dist[:, -1] <= radius[todo]) & (k < n)
        keep = (dist <= radius[todo, None]) & (idx != todo[:, None]) & ~full[:, None]
        rows, cols = np.nonzero(keep)
        rows_out.append(todo[rows])
        cols_out.append(idx[rows, cols])
        todo, k = todo[full], min(2 * k, n)
    return np.concatenate(rows_out), np.concatenate(cols_out)


def report_pairs(positions: np.ndarray, budget: np.ndarray, safety_distance: float) -> PairLists:
    """The pairs whose barrier can become active within the step and each agent's possible
    closest approaches (module docstring), from the start ``positions`` (N, 2) and the
    displacement budgets ``rho`` (N,)."""
    n = len(positions)
    if n < 2:
        return PairLists.from_pairs(np.empty((0, 2), dtype=np.int64), n)
    tree = cKDTree(positions)
    dist, idx = tree.query(positions, k=2)
    self_first = idx[:, 0] == np.arange(n)  # (coincident agents: either may come first)
    nearest = np.where(self_first, idx[:, 1], idx[:, 0])
    rho_max = budget.max()
    radius = np.maximum(dist[:, 1] + 2.0 * budget + budget[nearest] + rho_max,
                        safety_distance + budget + rho_max) + _SLACK
    rows, cols = _near(tree, positions, radius)
    a, b = np.minimum(rows, cols), np.maximum(rows, cols)
    code = np.unique(a * n + b)
    pairs = np.stack([code // n, code % n], axis=1).astype(np.int64)
    return PairLists.from_pairs(pairs, n)


def full_pairs(n_agents: int) -> PairLists:
    """Every pair, with empty neighbour lists meaning "all agents" to the kernels."""
    i, j = np.triu_indices(n_agents, k=1)
    empty = np.empty(0, dtype=np.int64)
    return PairLists(np.stack([i, j], axis=1).astype(np.int64), empty, empty)


@njit(cache=True)
def pair_rows(worst, pairs, n, origin, budget, safety_distance, bound):
    """Per agent, the largest ``h_ij`` of the step over the other agents in agent order (N, N-1):
    ``worst[k]`` for the listed ``pairs``; the others (if ``bound``) get the pair bound
    ``d_s^2 - (d_ij(0) - rho_i - rho_j)_+^2`` from the start positions ``origin`` (< 0: they
    cannot become active)."""
    out = np.empty((n, max(n - 1, 0)))
    if bound:
        for i in range(n):
            for j in range(n):
                if j != i:
                    dx, dy = origin[i, 0] - origin[j, 0], origin[i, 1] - origin[j, 1]
                    gap = max(np.sqrt(dx * dx + dy * dy) - budget[i] - budget[j], 0.0)
                    out[i, j - (j > i)] = safety_distance * safety_distance - gap * gap
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        out[a, b - 1] = worst[k]
        out[b, a] = worst[k]
    return out


def start_margin(states: np.ndarray, spec: SafetySpec, gamma: float, gain: float) -> float:
    """Largest of ``h`` and ``h_bar`` (SPEC section 3) over every barrier at ``states``, with the
    pairs limited to those that can attain it (``candidate_pairs`` in a radius ``R``).

    ``m`` = the maximum over the view barriers and each agent's nearest pair is a lower bound of
    the result. A pair at distance ``D`` has ``h = d_s^2 - D^2`` and ``h_bar = L_f h +
    gamma (|dh/dp_a| + |dh/dp_b|) + k h <= D (4 v + 4 gamma) + k (d_s^2 - D^2)`` (``v`` the
    largest speed), both ``< m`` beyond ``R``, so only the pairs within ``R`` can exceed ``m``.
    Equal to the evaluation over the full layout (the same per-barrier formulas).
    """
    n = len(states)
    values = [_margin(states, spec, gamma, gain, ())]
    if n >= 2:
        tree = cKDTree(states[:, :2])
        _, idx = tree.query(states[:, :2], k=2)
        near = np.sort(idx, axis=1)
        near = np.unique(near[near[:, 0] != near[:, 1]], axis=0)
        values.append(_margin(states, spec, gamma, gain, near))
        m = max(values)
        v = float(np.sqrt(states[:, 3] ** 2 + states[:, 4] ** 2).max())
        b, d2 = 4.0 * (v + gamma), spec.safety_distance**2
        disc = b * b + 4.0 * gain * (gain * d2 - m)
        radius = max(np.sqrt(max(d2 - m, 0.0)),
                     (b + np.sqrt(disc)) / (2.0 * gain) if disc > 0 else 0.0) + 1e-6
        values.append(_margin(states, spec, gamma, gain,
                              candidate_pairs(states[:, :2], radius)))
    return float(max(values))


def _margin(states, spec, gamma, gain, pairs) -> float:
    """max(h, h_bar) over the view barriers and the given pairs."""
    layout = BarrierLayout(len(states), pair_list=tuple(map(tuple, np.asarray(pairs).tolist())))
    h = barrier_values(states, spec, layout)
    h_bar = first_level_barrier(states, gamma, gain, spec, layout)
    return float(max(h.max(), h_bar.max()))
