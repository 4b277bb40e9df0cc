"""Compiled physics core (numba): RK4 sub-steps with the current, and the true barriers at every
sub-step. One call per env step; the formulas are those of ``vessel``, ``disturbances`` and
``safety`` (tests check the kernel against them).
"""

from __future__ import annotations

import numpy as np
from numba import njit

CURRENT_IDS = {"none": 0, "constant": 1, "time_varying": 2, "field": 3, "adversarial": 4}


def pack_vessel(p) -> np.ndarray:
    """VesselParams -> float array for the kernel."""
    return np.array([p.m11, p.m22, p.m33, p.x_u, p.x_uu, p.y_v, p.y_vv, p.n_r, p.n_rr])


@njit(cache=True)
def _wrap(a):
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


_ALL = np.empty(0, dtype=np.int64)  # neighbour lists meaning "every other agent"


@njit(cache=True)
def current_velocity(model, gamma, direction, phase, geo, t, s, out):
    """The current ``w`` (N, 2) of every model at states ``s`` (pair barriers over all agents)."""
    current_velocity_near(model, gamma, direction, phase, geo, t, s, out, _ALL, _ALL)


@njit(cache=True)
def _closer(i, j, s, d_s, best, gx, gy):
    """The pair barrier of ``(i, j)`` if it beats ``best``, with its gradient in ``p_i``."""
    dx, dy = s[i, 0] - s[j, 0], s[i, 1] - s[j, 1]
    h = d_s * d_s - dx * dx - dy * dy
    if h > best and dx * dx + dy * dy > 1e-18:
        return h, -2.0 * dx, -2.0 * dy
    return best, gx, gy


@njit(cache=True)
def current_velocity_near(model, gamma, direction, phase, geo, t, s, out, nbr_ptr, nbr_idx):
    """:func:`current_velocity` with the adversarial model's pair barriers of agent ``i`` taken
    over ``nbr_idx[nbr_ptr[i]:nbr_ptr[i + 1]]`` (ascending; empty ``nbr_ptr``: all agents). Equal
    to the all-agents search when every agent's nearest neighbour is in its list
    (``marine_env.reach``)."""
    n = s.shape[0]
    if model == 0 or gamma == 0.0:
        out[:] = 0.0
    elif model == 1:
        for i in range(n):
            out[i, 0] = gamma * np.cos(direction)
            out[i, 1] = gamma * np.sin(direction)
    elif model == 2:
        speed = gamma * (0.75 + 0.25 * np.sin(0.7 * t + phase[0]))
        angle = direction + 0.2 * t + 0.5 * np.sin(0.3 * t + phase[1])
        for i in range(n):
            out[i, 0] = speed * np.cos(angle)
            out[i, 1] = speed * np.sin(angle)
    elif model == 3:
        k = 2.0 * np.pi / 16.0
        for i in range(n):
            out[i, 0] = gamma / np.sqrt(2.0) * np.sin(k * s[i, 1] + phase[0])
            out[i, 1] = gamma / np.sqrt(2.0) * np.cos(k * s[i, 0] + phase[1])
    else:  # adversarial: up the position gradient of each agent's largest barrier
        d_s, radius, alpha, keep = geo[0], geo[1], geo[2], geo[3]
        poi = geo[4:].reshape(n, 2)
        every = nbr_ptr.shape[0] == 0
        for i in range(n):
            best, gx, gy = -np.inf, 0.0, 0.0
            if every:
                for j in range(n):
                    if j != i:
                        best, gx, gy = _closer(i, j, s, d_s, best, gx, gy)
            else:
                for m in range(nbr_ptr[i], nbr_ptr[i + 1]):
                    best, gx, gy = _closer(i, nbr_idx[m], s, d_s, best, gx, gy)
            rx, ry = s[i, 0] - poi[i, 0], s[i, 1] - poi[i, 1]
            h = rx * rx + ry * ry - radius * radius
            if h > best and rx * rx + ry * ry > 1e-18:
                best, gx, gy = h, 2.0 * rx, 2.0 * ry
            rho2 = rx * rx + ry * ry
            h = keep * keep - rho2  # keep-off h_c: pushed onto the point of interest
            if h > best and rho2 > 1e-18:
                best, gx, gy = h, -2.0 * rx, -2.0 * ry
            e = _wrap(np.arctan2(-ry, -rx) - s[i, 2])
            h = e * e - alpha * alpha
            ax, ay = 2.0 * e * (-ry) / max(rho2, 1e-18), -2.0 * e * (-rx) / max(rho2, 1e-18)
            if h > best and ax * ax + ay * ay > 1e-18:
                best, gx, gy = h, ax, ay
            norm = np.sqrt(gx * gx + gy * gy)
            if norm > 1e-12:
                out[i, 0], out[i, 1] = gamma * gx / norm, gamma * gy / norm
            else:
                out[i, 0], out[i, 1] = 0.0, 0.0


@njit(cache=True)
def derivative_kernel(s, tau, w, vp, out):
    m11, m22, m33, x_u, x_uu = vp[0], vp[1], vp[2], vp[3], vp[4]
    y_v, y_vv, n_r, n_rr = vp[5], vp[6], vp[7], vp[8]
    for i in range(s.shape[0]):
        psi, u, v, r = s[i, 2], s[i, 3], s[i, 4], s[i, 5]
        c, sn = np.cos(psi), np.sin(psi)
        out[i, 0] = u * c - v * sn + w[i, 0]
        out[i, 1] = u * sn + v * c + w[i, 1]
        out[i, 2] = r
        out[i, 3] = (m22 * v * r + x_u * u + x_uu * abs(u) * u + tau[i, 0]) / m11
        out[i, 4] = (-m11 * u * r + y_v * v + y_vv * abs(v) * v) / m22
        out[i, 5] = ((m11 - m22) * u * v + n_r * r + n_rr * abs(r) * r + tau[i, 1]) / m33


@njit(cache=True)
def _barriers_max(s, pairs, geo, worst):
    """worst = max(worst, h) for the stacked barriers (pairs, h_R, h_phi, h_c) at state s."""
    n, n_pairs = s.shape[0], pairs.shape[0]
    d_s, radius, alpha, keep = geo[0], geo[1], geo[2], geo[3]
    for k in range(n_pairs):
        i, j = pairs[k, 0], pairs[k, 1]
        dx, dy = s[i, 0] - s[j, 0], s[i, 1] - s[j, 1]
        worst[k] = max(worst[k], d_s * d_s - dx * dx - dy * dy)
    for i in range(n):
        dx, dy = geo[4 + 2 * i] - s[i, 0], geo[5 + 2 * i] - s[i, 1]
        worst[n_pairs + i] = max(worst[n_pairs + i], dx * dx + dy * dy - radius * radius)
        e = _wrap(np.arctan2(dy, dx) - s[i, 2])
        worst[n_pairs + n + i] = max(worst[n_pairs + n + i], e * e - alpha * alpha)
        worst[n_pairs + 2 * n + i] = max(worst[n_pairs + 2 * n + i],
                                         keep * keep - dx * dx - dy * dy)


@njit(cache=True)
def integrate_step(states, tau, vp, model, gamma, direction, phase, geo, pairs, t0, dt,
                   substeps, worst):
    """Advance ``states`` by ``dt`` (RK4 on ``substeps``), control held; ``worst`` collects the
    largest true value of every barrier (``pairs``, then h_R, h_phi, h_c) at the end of every
    sub-step. The adversarial current searches all agents. Returns the new states."""
    return integrate_step_near(states, tau, vp, model, gamma, direction, phase, geo, pairs,
                               _ALL, _ALL, np.full(states.shape[0], np.inf), t0, dt, substeps,
                               worst)[0]


@njit(cache=True)
def _within(s, origin, budget):
    """Every agent within ``budget`` (N,) of its ``origin`` position."""
    for i in range(s.shape[0]):
        dx, dy = s[i, 0] - origin[i, 0], s[i, 1] - origin[i, 1]
        if dx * dx + dy * dy > budget[i] * budget[i]:
            return False
    return True


@njit(cache=True)
def integrate_step_near(states, tau, vp, model, gamma, direction, phase, geo, pairs, nbr_ptr,
                        nbr_idx, budget, t0, dt, substeps, worst):
    """:func:`integrate_step` on a limited pair list: ``pairs`` (P, 2) fill ``worst[:P]``, the
    adversarial current searches the neighbour lists ``nbr_ptr, nbr_idx``
    (:func:`current_velocity_near`), and every state evaluated (RK4 stages and sub-step ends)
    is checked to keep each agent within ``budget`` of its start. Returns ``(states, ok)``;
    ``ok`` is False if an agent left its budget (the limited lists are then not proven
    complete: recompute on the full ones)."""
    n = states.shape[0]
    h = dt / substeps
    s = states.copy()
    origin = states[:, :2].copy()
    k1, k2, k3, k4 = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
    tmp = np.empty((n, 6))
    w = np.empty((n, 2))
    ok = True
    for step in range(substeps):
        t = t0 + step * h
        current_velocity_near(model, gamma, direction, phase, geo, t, s, w, nbr_ptr, nbr_idx)
        derivative_kernel(s, tau, w, vp, k1)
        tmp[:] = s + 0.5 * h * k1
        ok &= _within(tmp, origin, budget)
        current_velocity_near(model, gamma, direction, phase, geo, t + 0.5 * h, tmp, w,
                              nbr_ptr, nbr_idx)
        derivative_kernel(tmp, tau, w, vp, k2)
        tmp[:] = s + 0.5 * h * k2
        ok &= _within(tmp, origin, budget)
        current_velocity_near(model, gamma, direction, phase, geo, t + 0.5 * h, tmp, w,
                              nbr_ptr, nbr_idx)
        derivative_kernel(tmp, tau, w, vp, k3)
        tmp[:] = s + h * k3
        ok &= _within(tmp, origin, budget)
        current_velocity_near(model, gamma, direction, phase, geo, t + h, tmp, w, nbr_ptr,
                              nbr_idx)
        derivative_kernel(tmp, tau, w, vp, k4)
        s += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        ok &= _within(s, origin, budget)
        _barriers_max(s, pairs, geo, worst)
    return s, ok
