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
``nearest_distance``, and the adversarial current's pair barrier at every stage); ``d_i(0)`` is
the distance to the nearest partner farther than :data:`COINCIDENT` (a larger radius only adds
pairs).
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
#: m: partners closer than this are skipped for ``d_i(0)`` (the adversarial current skips a
#: coincident vessel, whose pair barrier has no gradient, for the next one)
COINCIDENT = 1e-9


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


@njit(cache=True)
def _lists(n, candidates, positions, radius):
    """The candidate pairs (i < j, duplicates allowed) within ``radius`` of either agent,
    sorted and unique, and their CSR neighbour lists (rows ascending)."""
    codes = np.empty(candidates.shape[0], dtype=np.int64)
    m = 0
    for k in range(candidates.shape[0]):
        a, b = candidates[k, 0], candidates[k, 1]
        dx, dy = positions[a, 0] - positions[b, 0], positions[a, 1] - positions[b, 1]
        if np.sqrt(dx * dx + dy * dy) <= max(radius[a], radius[b]):
            codes[m] = a * n + b
            m += 1
    codes = np.unique(codes[:m])
    pairs = np.empty((codes.shape[0], 2), dtype=np.int64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    for k in range(codes.shape[0]):
        pairs[k, 0], pairs[k, 1] = codes[k] // n, codes[k] % n
        ptr[pairs[k, 0] + 1] += 1
        ptr[pairs[k, 1] + 1] += 1
    for i in range(n):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    idx = np.empty(2 * codes.shape[0], dtype=np.int64)
    for k in range(codes.shape[0]):  # lexicographic order keeps every row ascending
        a, b = pairs[k, 0], pairs[k, 1]
        idx[fill[a]], idx[fill[b]] = b, a
        fill[a] += 1
        fill[b] += 1
    return pairs, ptr, idx


def report_pairs(positions: np.ndarray, budget: np.ndarray, safety_distance: float) -> PairLists:
    """The pairs whose barrier can become active within the step and each agent's possible
    closest approaches (module docstring): every pair within ``r_i`` of either agent, from the
    start ``positions`` (N, 2) and the displacement budgets ``rho`` (N,). The bulk are the pairs
    within ``min(max r, 2 median r)`` (the query of
    :func:`~marine_env.neighbours.candidate_pairs`, on the tree this function already holds,
    filtered and sorted in one compiled pass: 8x faster at N = 1024); the agents with a larger
    ``r`` (isolated ones, if any) are queried alone."""
    n = len(positions)
    if n < 2:
        empty = np.empty(0, dtype=np.int64)
        return PairLists(np.empty((0, 2), dtype=np.int64), np.zeros(n + 1, np.int64), empty)
    tree = cKDTree(positions)
    dist, idx = tree.query(positions, k=2)
    near_d, nearest = dist[:, 1], idx[:, 1]
    for i in np.flatnonzero(near_d <= COINCIDENT):  # skip coincident partners (see above)
        gap = np.linalg.norm(positions - positions[i], axis=1)
        gap[gap <= COINCIDENT] = np.inf
        nearest[i] = np.argmin(gap)
        near_d[i] = gap[nearest[i]] if np.isfinite(gap[nearest[i]]) else 0.0
    rho_max = budget.max()
    radius = np.maximum(near_d + 2.0 * budget + budget[nearest] + rho_max,
                        safety_distance + budget + rho_max) + _SLACK
    cap = min(float(radius.max()), 2.0 * float(np.median(radius)))
    found = [tree.query_pairs(cap, output_type="ndarray").astype(np.int64).reshape(-1, 2)]
    wide = np.flatnonzero(radius > cap)
    for i, near in zip(wide, tree.query_ball_point(positions[wide], radius[wide])):
        others = np.array(near, dtype=np.int64)
        others = others[others != i]
        found.append(np.stack([np.minimum(others, i), np.maximum(others, i)], axis=1))
    candidates = found[0] if len(found) == 1 else np.concatenate(found)
    return PairLists(*_lists(n, candidates, np.ascontiguousarray(positions), radius))


def full_pairs(n_agents: int) -> PairLists:
    """Every pair, with empty neighbour lists meaning "all agents" to the kernels."""
    i, j = np.triu_indices(n_agents, k=1)
    empty = np.empty(0, dtype=np.int64)
    return PairLists(np.stack([i, j], axis=1).astype(np.int64), empty, empty)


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
