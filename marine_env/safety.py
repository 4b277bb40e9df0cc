"""Safety and goal functions of the case study, in the paper's sign convention (safe: ``h <= 0``).

Barriers, stacked in this order for ``N`` agents (``K = N(N-1)/2 + 3N``):

- ``h_ij = d_s^2 - |p_i - p_j|^2`` for every pair ``i < j`` (time-varying safe set),
- ``h_R = |p_i - c_i|^2 - R^2`` (point of interest within range),
- ``h_phi = wrap(angle(c_i - p_i) - psi_i)^2 - alpha^2`` (point of interest inside the view cone),
- ``h_c = d_c^2 - |p_i - c_i|^2`` (keep off the point of interest: a departure from the paper's
  problem, SPEC §3 "Viability": on its point of interest the bearing flips by pi and no heading
  keeps it in view, and a current can push a stopped vessel onto it; ``d_c`` is the scenario's
  ``keep_off``).

Each barrier is a function of a 6-vector configuration ``q = (x_a, y_a, psi_a, x_b, y_b, psi_b)`` of
at most two agents (``b`` unused for the view barriers). :func:`barrier_geometry` returns its value,
gradient and Hessian in ``q`` — all a relative-degree-2 construction needs (``shields.rows.rd2``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

from marine_env.vessel import PSI, R, U, V, X, Y

Q_DIM = 6  # (x_a, y_a, psi_a, x_b, y_b, psi_b)
PAIR, RANGE, ANGLE, KEEP = 0, 1, 2, 3
KIND_NAMES = ("h_ij", "h_R", "h_phi", "h_c")
N_KINDS = len(KIND_NAMES)
#: Own barriers of an agent after its N - 1 pairs, in this order.
VIEW_KINDS = ("h_R", "h_phi", "h_c")


def wrap_angle(angle):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


@dataclass(frozen=True)
class BarrierLayout:
    """Which agents each stacked barrier involves; built once per agent count."""

    n_agents: int
    pair_list: tuple[tuple[int, int], ...] | None = None  # default: every pair i < j

    @cached_property
    def pairs(self) -> np.ndarray:
        if self.pair_list is not None:
            return np.array(self.pair_list, dtype=np.int64).reshape(-1, 2)
        i, j = np.triu_indices(self.n_agents, k=1)
        return np.stack([i, j], axis=1).astype(np.int64)

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    @property
    def n_barriers(self) -> int:
        return self.n_pairs + 3 * self.n_agents

    @cached_property
    def kind(self) -> np.ndarray:
        n = self.n_agents
        return np.concatenate([np.full(self.n_pairs, PAIR), np.full(n, RANGE), np.full(n, ANGLE),
                               np.full(n, KEEP)])

    @cached_property
    def agent_a(self) -> np.ndarray:
        ids = np.arange(self.n_agents)
        return np.concatenate([self.pairs[:, 0], ids, ids, ids])

    @cached_property
    def agent_b(self) -> np.ndarray:
        ids = np.arange(self.n_agents)
        return np.concatenate([self.pairs[:, 1], ids, ids, ids])

    @cached_property
    def has_b(self) -> np.ndarray:
        """True where the second slot is a different agent (pair barriers)."""
        return self.kind == PAIR

    @cached_property
    def names(self) -> tuple[str, ...]:
        pairs = [f"h_ij[{i},{j}]" for i, j in self.pairs]
        return tuple(pairs + [f"h_R[{i}]" for i in range(self.n_agents)]
                     + [f"h_phi[{i}]" for i in range(self.n_agents)]
                     + [f"h_c[{i}]" for i in range(self.n_agents)])

    @cached_property
    def of_agent_list(self) -> tuple[list[int], ...]:
        """:attr:`of_agent` as Python lists (fast to iterate)."""
        return tuple(idx.tolist() for idx in self.of_agent)

    @cached_property
    def own_barriers(self) -> np.ndarray:
        """(N, N+2) barrier indices of each agent: its N-1 pairs, then h_R, h_phi, h_c (full
        layout)."""
        return np.stack(self.of_agent)

    @cached_property
    def of_agent(self) -> tuple[np.ndarray, ...]:
        """Barrier indices that involve each agent."""
        return tuple(
            np.flatnonzero((self.agent_a == i) | (self.has_b & (self.agent_b == i)))
            for i in range(self.n_agents)
        )


@dataclass(frozen=True)
class SafetySpec:
    """The geometry the barriers and the CLF need (a read-only view of the scenario)."""

    goals: np.ndarray  # (N, 2)
    poi: np.ndarray  # (N, 2) points of interest c_i
    fov_radius: float  # R
    fov_half_angle: float  # alpha
    safety_distance: float  # d_s
    goal_level: float  # goal set {V <= goal_level}
    c1: float  # CLF speed gain (paper's X_d)
    c2: float  # CLF yaw-rate gain
    goal_blend_radius: float  # rho_0: heading terms of V fade in within rho_0 of the goal
    keep_off: float = 0.0  # d_c: keep-off radius around each point of interest
    #: > 0: the shield's braking first level for ``h_phi`` with this yaw deceleration (rad/s^2,
    #: ``shields.rows.rd2``); 0: the paper's ``h_bar = L_f h + ... + k h`` for every barrier
    view_decel: float = 0.0
    #: > 0 (with ``view_decel``): the braking deceleration falls with the Munk moment, to the
    #: fraction ``1 - view_munk |u v|`` of ``view_decel`` (soft floor; ``shields.rows.rd2``)
    view_munk: float = 0.0
    #: > 0: the shield's pair barrier on bow points ``l`` ahead of the vessels (m,
    #: :func:`barrier_one`); 0: the paper's ``h_ij`` (the env's true-state safety)
    pair_lead: float = 0.0
    #: True: the current is one field at every vessel (``constant``, ``time_varying``), so the
    #: shield's pair rows take its worst case on the pair's relative motion (``shields.rows.rd2``)
    uniform_current: bool = False


def configurations(states: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """Stacked configurations ``q`` (K, 6) of every barrier."""
    pose = states[:, [X, Y, PSI]]
    return np.concatenate([pose[layout.agent_a], pose[layout.agent_b]], axis=1)


@njit(cache=True)
def barrier_one(kind, a, b, states, poi, d_s, radius, alpha, keep, lead, grad, hess):
    """Value of one barrier; fills its gradient (6,) and Hessian (6, 6) in ``q``.

    ``lead > 0`` (the shield's pair barrier, ``SafetySpec.pair_lead``): ``h_ij`` on the bow
    points ``p + l (cos psi, sin psi)`` kept ``d_s + 2 l`` apart, :func:`_lead_pair`."""
    grad[:] = 0.0
    hess[:] = 0.0
    if kind == KEEP:  # h_c = d_c^2 - |p - c|^2
        rx, ry = states[a, 0] - poi[a, 0], states[a, 1] - poi[a, 1]
        grad[0], grad[1] = -2.0 * rx, -2.0 * ry
        hess[0, 0] = hess[1, 1] = -2.0
        return keep * keep - rx * rx - ry * ry
    if kind == PAIR and lead > 0.0:
        return _lead_pair(a, b, states, d_s, lead, grad, hess)
    if kind == PAIR:  # h_ij = d_s^2 - |p_i - p_j|^2
        dx, dy = states[a, 0] - states[b, 0], states[a, 1] - states[b, 1]
        grad[0], grad[1], grad[3], grad[4] = -2.0 * dx, -2.0 * dy, 2.0 * dx, 2.0 * dy
        for i in (0, 1):
            hess[i, i] = hess[i + 3, i + 3] = -2.0
            hess[i, i + 3] = hess[i + 3, i] = 2.0
        return d_s * d_s - dx * dx - dy * dy
    if kind == RANGE:  # h_R = |p - c|^2 - R^2
        rx, ry = states[a, 0] - poi[a, 0], states[a, 1] - poi[a, 1]
        grad[0], grad[1] = 2.0 * rx, 2.0 * ry
        hess[0, 0] = hess[1, 1] = 2.0
        return rx * rx + ry * ry - radius * radius
    # ANGLE: h_phi = e^2 - alpha^2, e = wrap(theta - psi), theta = angle(c - p)
    dx, dy = poi[a, 0] - states[a, 0], poi[a, 1] - states[a, 1]
    rho2 = dx * dx + dy * dy
    e = np.pi - np.mod(np.pi - (np.arctan2(dy, dx) - states[a, 2]), 2.0 * np.pi)
    de = (dy / rho2, -dx / rho2, -1.0)  # d e / d (x, y, psi)
    for i in range(3):
        grad[i] = 2.0 * e * de[i]
        for j in range(3):
            hess[i, j] = 2.0 * de[i] * de[j]
    rho4 = rho2 * rho2
    hxx, hxy = 2.0 * dx * dy / rho4, (dy * dy - dx * dx) / rho4  # d^2 theta / d p^2
    hess[0, 0] += 2.0 * e * hxx
    hess[1, 1] -= 2.0 * e * hxx
    hess[0, 1] += 2.0 * e * hxy
    hess[1, 0] += 2.0 * e * hxy
    return e * e - alpha * alpha


@njit(cache=True)
def _lead_pair(a, b, states, d_s, lead, grad, hess):
    """``h = (d_s + 2 l)^2 - |D|^2`` with ``D = p_a - p_b + l (w_a - w_b)``, ``w = (cos psi,
    sin psi)``: the pair barrier on points ``l`` ahead of the bows. ``|p_a - p_b| >= |D| - 2 l``,
    so ``h <= 0`` implies the paper's ``h_ij <= 0``; it depends on the headings, so its first
    level holds ``tau_r`` (two vessels bow to bow can turn apart, not only back off)."""
    ca, sa = np.cos(states[a, 2]), np.sin(states[a, 2])
    cb, sb = np.cos(states[b, 2]), np.sin(states[b, 2])
    dx = states[a, 0] - states[b, 0] + lead * (ca - cb)
    dy = states[a, 1] - states[b, 1] + lead * (sa - sb)
    jac = np.zeros((2, 6))  # d D / d q, q = (x_a, y_a, psi_a, x_b, y_b, psi_b)
    jac[0, 0] = jac[1, 1] = 1.0
    jac[0, 3] = jac[1, 4] = -1.0
    jac[0, 2], jac[1, 2] = -lead * sa, lead * ca
    jac[0, 5], jac[1, 5] = lead * sb, -lead * cb
    for i in range(6):
        grad[i] = -2.0 * (dx * jac[0, i] + dy * jac[1, i])
        for j in range(6):
            hess[i, j] = -2.0 * (jac[0, i] * jac[0, j] + jac[1, i] * jac[1, j])
    hess[2, 2] += 2.0 * lead * (dx * ca + dy * sa)  # -2 D . d^2 D / d psi_a^2
    hess[5, 5] -= 2.0 * lead * (dx * cb + dy * sb)
    span = d_s + 2.0 * lead
    return span * span - dx * dx - dy * dy


@njit(cache=True)
def _geometry_kernel(states, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep, lead):
    k = kind.shape[0]
    h = np.empty(k)
    grad = np.empty((k, Q_DIM))
    hess = np.empty((k, Q_DIM, Q_DIM))
    for m in range(k):
        h[m] = barrier_one(kind[m], agent_a[m], agent_b[m], states, poi, d_s, radius, alpha,
                           keep, lead, grad[m], hess[m])
    return h, grad, hess


def barrier_geometry(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout,
                     hessian: bool = True):
    """Value ``h`` (K,), gradient ``dh/dq`` (K, 6) and Hessian (K, 6, 6) of every barrier
    (``hessian`` is accepted for callers that do not need it; it is always computed)."""
    return _geometry_kernel(np.ascontiguousarray(states, dtype=np.float64), layout.kind,
                            layout.agent_a, layout.agent_b, np.ascontiguousarray(spec.poi),
                            float(spec.safety_distance), float(spec.fov_radius),
                            float(spec.fov_half_angle), float(spec.keep_off),
                            float(spec.pair_lead))


def barrier_values(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout) -> np.ndarray:
    """True barrier values (K,) only."""
    return barrier_geometry(states, spec, layout, hessian=False)[0]


def barrier_upper_bound(states_hat: np.ndarray, eps: float, spec: SafetySpec,
                        layout: BarrierLayout) -> np.ndarray:
    """Largest value each barrier can take for a true state within ``eps`` of ``states_hat``.

    Exact for ``h_ij`` (relative position off by at most ``2 eps``), ``h_R`` and ``h_c``; for
    ``h_phi`` the bearing moves by at most ``asin(eps / rho)`` and the heading by ``eps``.
    Requires ``rho > eps`` for ``h_phi`` (else returns ``+inf``: nothing can be certified so
    close to the point).
    """
    return upper_bound_and_radius(states_hat, eps, spec, layout)[0]


def upper_bound_and_radius(states_hat: np.ndarray, eps: float, spec: SafetySpec,
                           layout: BarrierLayout) -> tuple[np.ndarray, np.ndarray]:
    """:func:`barrier_upper_bound` and each barrier's radius (pair distance, or range from the
    point of interest), both (K,)."""
    return _upper_bound_kernel(np.ascontiguousarray(states_hat, dtype=np.float64), layout.kind,
                               layout.agent_a, layout.agent_b, np.ascontiguousarray(spec.poi),
                               float(spec.safety_distance), float(spec.fov_radius),
                               float(spec.fov_half_angle), float(spec.keep_off), float(eps),
                               float(spec.pair_lead))


@njit(cache=True)
def _upper_bound_kernel(states, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep, eps,
                        lead):
    k = kind.shape[0]
    bound, dist = np.empty(k), np.empty(k)
    for m in range(k):
        a, b = agent_a[m], agent_b[m]
        if kind[m] == PAIR and lead > 0.0:  # bow points: each moves by <= sqrt(1 + l^2) eps
            d = np.hypot(states[a, 0] - states[b, 0] + lead * (np.cos(states[a, 2])
                                                               - np.cos(states[b, 2])),
                         states[a, 1] - states[b, 1] + lead * (np.sin(states[a, 2])
                                                               - np.sin(states[b, 2])))
            span = d_s + 2.0 * lead
            bound[m] = span * span - max(d - 2.0 * np.sqrt(1.0 + lead * lead) * eps, 0.0) ** 2
        elif kind[m] == PAIR:
            d = np.hypot(states[a, 0] - states[b, 0], states[a, 1] - states[b, 1])
            bound[m] = d_s * d_s - max(d - 2.0 * eps, 0.0) ** 2
        else:
            dx, dy = poi[a, 0] - states[a, 0], poi[a, 1] - states[a, 1]
            d = np.hypot(dx, dy)
            if kind[m] == RANGE:
                bound[m] = (d + eps) ** 2 - radius * radius
            elif kind[m] == KEEP:
                bound[m] = keep * keep - max(d - eps, 0.0) ** 2
            elif d > eps:
                e = abs(np.pi - np.mod(np.pi - (np.arctan2(dy, dx) - states[a, 2]), 2.0 * np.pi))
                bound[m] = (e + np.arcsin(eps / d) + eps) ** 2 - alpha * alpha
            else:
                bound[m] = np.inf
        dist[m] = d
    return bound, dist


def position_gradients(grad_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split ``dh/dq`` into ``dh/dp_a`` and ``dh/dp_b`` (each (K, 2))."""
    return grad_q[:, 0:2], grad_q[:, 3:5]


def clf_geometry(states: np.ndarray, spec: SafetySpec):
    """Goal CLF ``V_i`` (N,) and its gradient (N, 6) (paper's case-study V, state-dependent X_d).

    ``V = 1/2 [rho^2 + s e^2 + (u - c1 b_x)^2 + (v - c1 b_y)^2 + (r - c2 s e)^2]`` where
    ``b = R(psi)^T (g - p)`` is the goal in the body frame (so ``c1 b = c1 rho (cos e, sin e)``, the
    paper's ``u_d, v_d``), ``e = wrap(theta_g - psi)`` and ``s = rho^2 / (rho^2 + rho_0^2)`` fades
    the heading terms out at the goal point, where the bearing ``theta_g`` is undefined.
    """
    return _clf_kernel(np.ascontiguousarray(states, dtype=np.float64), spec.goals, spec.c1,
                       spec.c2, spec.goal_blend_radius**2)


@njit(cache=True)
def _clf_kernel(states, goals, c1, c2, rho0_sq):
    n = states.shape[0]
    value = np.empty(n)
    grad = np.empty((n, 6))
    for i in range(n):
        dx, dy = goals[i, 0] - states[i, 0], goals[i, 1] - states[i, 1]
        psi, u, v, r = states[i, 2], states[i, 3], states[i, 4], states[i, 5]
        cos, sin = np.cos(psi), np.sin(psi)
        rho2 = dx * dx + dy * dy
        bx, by = dx * cos + dy * sin, -dx * sin + dy * cos
        e = np.pi - np.mod(np.pi - (np.arctan2(dy, dx) - psi), 2.0 * np.pi)
        denom = rho2 + rho0_sq
        s = rho2 / denom
        e_u, e_v = u - c1 * bx, v - c1 * by
        se = s * e
        e_r = r - c2 * se
        value[i] = 0.5 * (rho2 + se * e + e_u * e_u + e_v * e_v + e_r * e_r)
        k = rho0_sq / (denom * denom)
        ds = (-2.0 * k * dx, -2.0 * k * dy)  # d s / d p
        sde = (dy / denom, -dx / denom)  # s * d e / d p
        dbx, dby = (-cos, -sin), (sin, -cos)  # d b / d p
        for a in range(2):
            dse = e * ds[a] + sde[a]
            grad[i, a] = (-(dx, dy)[a] + 0.5 * e * e * ds[a] + e * sde[a] - c1 * e_u * dbx[a]
                          - c1 * e_v * dby[a] - c2 * e_r * dse)
        grad[i, 2] = -se - c1 * e_u * by + c1 * e_v * bx + c2 * e_r * s
        grad[i, 3], grad[i, 4], grad[i, 5] = e_u, e_v, e_r
    return value, grad


def kinematic_rates(states: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """``q_dot`` without current (K, 6): body velocities rotated to the world frame, yaw rate."""
    psi = states[:, PSI]
    cos, sin = np.cos(psi), np.sin(psi)
    u, v = states[:, U], states[:, V]
    pose_rate = np.stack([u * cos - v * sin, u * sin + v * cos, states[:, R]], axis=1)
    return np.concatenate([pose_rate[layout.agent_a], pose_rate[layout.agent_b]], axis=1)


def first_level_barrier(states: np.ndarray, gamma: float, gain: float, spec: SafetySpec,
                        layout: BarrierLayout) -> np.ndarray:
    """Robust relative-degree-2 barrier ``h_bar = L_f h + gamma sum_a |dh/dp_a| + k h`` (K,).

    ``h_bar <= 0`` implies ``h_dot <= -k h`` under any current with ``|w| <= gamma``, so ``h`` stays
    non-positive (SPEC §3). The shield uses the same quantity with derivatives
    (``shields.rows.rd2``).
    """
    h, grad, _ = barrier_geometry(states, spec, layout, hessian=False)
    lf_h = np.einsum("kq,kq->k", grad, kinematic_rates(states, layout))
    grad_a, grad_b = position_gradients(grad)
    push = np.linalg.norm(grad_a, axis=1) + layout.has_b * np.linalg.norm(grad_b, axis=1)
    return lf_h + gamma * push + gain * h


@njit(cache=True)
def step_summary(worst, pairs, n_agents, safety_distance):
    """Per agent from the worst barrier values of a step, stacked as
    ``BarrierLayout(n_agents, pair_list=pairs)`` (any pair list that holds every agent's closest
    approach): largest pair barrier, largest view barrier (``h_R``, ``h_phi``, ``h_c``), the
    closest approach to any other agent, and the pair barriers over the other agents in agent
    order (N, N-1), ``-inf`` for the pairs not listed (not evaluated)."""
    n, p = n_agents, pairs.shape[0]
    pair_max, view_max = np.full(n, -np.inf), np.empty(n)
    nearest = np.full(n, np.inf)
    rows = np.full((n, max(n - 1, 0)), -np.inf)
    for k in range(p):
        gap = np.sqrt(max(safety_distance**2 - worst[k], 0.0))
        a, b = pairs[k, 0], pairs[k, 1]
        pair_max[a], pair_max[b] = max(pair_max[a], worst[k]), max(pair_max[b], worst[k])
        nearest[a], nearest[b] = min(nearest[a], gap), min(nearest[b], gap)
        rows[a, b - 1], rows[b, a] = worst[k], worst[k]
    for i in range(n):
        view_max[i] = max(worst[p + i], worst[p + n + i], worst[p + 2 * n + i])
    return pair_max, view_max, nearest, rows
