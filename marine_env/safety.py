"""Safety and goal functions of the case study, in the paper's sign convention (safe set ``h <= 0``).

Barriers, stacked in this order for ``N`` agents (``K = N(N-1)/2 + 2N``):

- ``h_ij = d_s^2 - |p_i - p_j|^2`` for every pair ``i < j`` (time-varying safe set),
- ``h_R = |p_i - c_i|^2 - R^2`` (point of interest within range),
- ``h_phi = wrap(angle(c_i - p_i) - psi_i)^2 - alpha^2`` (point of interest inside the view cone).

Each barrier is a function of a 6-vector configuration ``q = (x_a, y_a, psi_a, x_b, y_b, psi_b)`` of
at most two agents (``b`` unused for the view barriers). :func:`barrier_geometry` returns its value,
gradient and Hessian in ``q`` — all a relative-degree-2 construction needs (``shields.rd2``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

from marine_env.vessel import PSI, R, U, V, X, Y

Q_DIM = 6  # (x_a, y_a, psi_a, x_b, y_b, psi_b)
PAIR, RANGE, ANGLE = 0, 1, 2
KIND_NAMES = ("h_ij", "h_R", "h_phi")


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
        return self.n_pairs + 2 * self.n_agents

    @cached_property
    def kind(self) -> np.ndarray:
        n = self.n_agents
        return np.concatenate([np.full(self.n_pairs, PAIR), np.full(n, RANGE), np.full(n, ANGLE)])

    @cached_property
    def agent_a(self) -> np.ndarray:
        ids = np.arange(self.n_agents)
        return np.concatenate([self.pairs[:, 0], ids, ids])

    @cached_property
    def agent_b(self) -> np.ndarray:
        ids = np.arange(self.n_agents)
        return np.concatenate([self.pairs[:, 1], ids, ids])

    @cached_property
    def has_b(self) -> np.ndarray:
        """True where the second slot is a different agent (pair barriers)."""
        return self.kind == PAIR

    @cached_property
    def names(self) -> tuple[str, ...]:
        pairs = [f"h_ij[{i},{j}]" for i, j in self.pairs]
        return tuple(pairs + [f"h_R[{i}]" for i in range(self.n_agents)]
                     + [f"h_phi[{i}]" for i in range(self.n_agents)])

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


def configurations(states: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """Stacked configurations ``q`` (K, 6) of every barrier."""
    pose = states[:, [X, Y, PSI]]
    return np.concatenate([pose[layout.agent_a], pose[layout.agent_b]], axis=1)


def barrier_geometry(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout,
                     hessian: bool = True):
    """Value ``h`` (K,), gradient ``dh/dq`` (K, 6) and, if asked, Hessian (K, 6, 6)."""
    n, n_pairs = layout.n_agents, layout.n_pairs
    k = layout.n_barriers
    h = np.empty(k)
    grad = np.zeros((k, Q_DIM))
    hess = np.zeros((k, Q_DIM, Q_DIM)) if hessian else None
    pos = states[:, [X, Y]]
    psi = states[:, PSI]

    # pairs: h_ij = d_s^2 - |p_i - p_j|^2
    if n_pairs:
        delta = pos[layout.pairs[:, 0]] - pos[layout.pairs[:, 1]]
        h[:n_pairs] = spec.safety_distance**2 - np.einsum("kd,kd->k", delta, delta)
        grad[:n_pairs, 0:2] = -2.0 * delta
        grad[:n_pairs, 3:5] = 2.0 * delta
        if hessian:
            eye = np.eye(2)
            hess[:n_pairs, 0:2, 0:2] = -2.0 * eye
            hess[:n_pairs, 3:5, 3:5] = -2.0 * eye
            hess[:n_pairs, 0:2, 3:5] = 2.0 * eye
            hess[:n_pairs, 3:5, 0:2] = 2.0 * eye

    # range: h_R = |p - c|^2 - R^2
    sl = slice(n_pairs, n_pairs + n)
    rel = pos - spec.poi
    h[sl] = np.einsum("kd,kd->k", rel, rel) - spec.fov_radius**2
    grad[sl, 0:2] = 2.0 * rel
    if hessian:
        hess[sl, 0, 0] = hess[sl, 1, 1] = 2.0

    # angle: h_phi = e^2 - alpha^2, e = wrap(theta - psi), theta = atan2(c - p)
    sl = slice(n_pairs + n, n_pairs + 2 * n)
    dx, dy = spec.poi[:, 0] - pos[:, 0], spec.poi[:, 1] - pos[:, 1]
    rho2 = dx * dx + dy * dy
    e = wrap_angle(np.arctan2(dy, dx) - psi)
    h[sl] = e * e - spec.fov_half_angle**2
    dtheta = np.stack([dy, -dx], axis=1) / rho2[:, None]  # d theta / d p
    grad[sl, 0:2] = 2.0 * e[:, None] * dtheta
    grad[sl, 2] = -2.0 * e
    if hessian:
        de = np.concatenate([dtheta, -np.ones((n, 1))], axis=1)  # d e / d (x, y, psi)
        block = 2.0 * de[:, :, None] * de[:, None, :]
        rho4 = rho2 * rho2
        hxx = 2.0 * dx * dy / rho4
        hxy = (dy * dy - dx * dx) / rho4
        block[:, 0, 0] += 2.0 * e * hxx
        block[:, 1, 1] -= 2.0 * e * hxx
        block[:, 0, 1] += 2.0 * e * hxy
        block[:, 1, 0] += 2.0 * e * hxy
        hess[sl, 0:3, 0:3] = block
    return h, grad, hess


def barrier_values(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout) -> np.ndarray:
    """True barrier values (K,) only."""
    return barrier_geometry(states, spec, layout, hessian=False)[0]


def barrier_upper_bound(states_hat: np.ndarray, eps: float, spec: SafetySpec,
                        layout: BarrierLayout) -> np.ndarray:
    """Largest value each barrier can take for a true state within ``eps`` of ``states_hat``.

    Exact for ``h_ij`` (relative position off by at most ``2 eps``) and ``h_R``; for ``h_phi`` the
    bearing moves by at most ``asin(eps / rho)`` and the heading by ``eps``. Requires ``rho > eps``
    for ``h_phi`` (else returns ``+inf``: nothing can be certified so close to the point).
    """
    n, n_pairs = layout.n_agents, layout.n_pairs
    out = np.empty(layout.n_barriers)
    pos = states_hat[:, [X, Y]]
    if n_pairs:
        dist = np.linalg.norm(pos[layout.pairs[:, 0]] - pos[layout.pairs[:, 1]], axis=1)
        out[:n_pairs] = spec.safety_distance**2 - np.maximum(dist - 2.0 * eps, 0.0) ** 2
    rho = np.linalg.norm(pos - spec.poi, axis=1)
    out[n_pairs:n_pairs + n] = (rho + eps) ** 2 - spec.fov_radius**2
    e = np.abs(wrap_angle(np.arctan2(spec.poi[:, 1] - pos[:, 1], spec.poi[:, 0] - pos[:, 0])
                          - states_hat[:, PSI]))
    ratio = np.clip(eps / np.maximum(rho, 1e-12), 0.0, 1.0)
    spread = np.where(rho > eps, np.arcsin(ratio) + eps, np.inf)
    out[n_pairs + n:] = (e + spread) ** 2 - spec.fov_half_angle**2
    return out


def position_gradients(grad_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split ``dh/dq`` into ``dh/dp_a`` and ``dh/dp_b`` (each (K, 2))."""
    return grad_q[:, 0:2], grad_q[:, 3:5]


def clf_geometry(states: np.ndarray, spec: SafetySpec):
    """Goal CLF ``V_i`` (N,) and its gradient (N, 6) (paper's case-study V with state-dependent X_d).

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
    non-positive (SPEC §3). The shield uses the same quantity with its derivatives (``shields.rd2``).
    """
    h, grad, _ = barrier_geometry(states, spec, layout, hessian=False)
    lf_h = np.einsum("kq,kq->k", grad, kinematic_rates(states, layout))
    grad_a, grad_b = position_gradients(grad)
    push = np.linalg.norm(grad_a, axis=1) + layout.has_b * np.linalg.norm(grad_b, axis=1)
    return lf_h + gamma * push + gain * h
