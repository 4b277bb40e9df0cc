"""Robust relative-degree-2 barriers and the goal CLF: values and Lie derivatives at ``x_hat``.

For a barrier ``h(q)`` of one or two agents' configurations (``marine_env.safety``), the first level
(paper eq. ``h_rel_deg_2``, generalized with a gain ``k`` and made robust to the current) is

    h_bar = L_f h + gamma * sum_a sqrt(|dh/dp_a|^2 + sigma^2) + k h,

so ``h_bar <= 0`` gives ``h_dot <= -k h`` for every current ``|w| <= gamma`` (the smoothing
``sigma`` only enlarges the term and keeps ``h_bar`` C^1 where ``dh/dp`` vanishes). Where the
current is one field for every vessel (``SafetySpec.uniform_current``: ``constant``,
``time_varying``) a pair sees ``(dh/dp_a + dh/dp_b) . w``, so its term is ``gamma sqrt(|dh/dp_a +
dh/dp_b|^2 + sigma^2)`` (``gamma sigma`` for ``h`` of ``p_a - p_b``: a common drift does not move
the pair together) and the second level's ``gamma |dh_bar/dp_a + dh_bar/dp_b|``. The second
level is the robust CBF condition on ``h_bar`` (paper eq. C3/C4), whose disturbance term
``gamma * sum_a |dh_bar/dp_a|`` is computed here.

The view barrier ``h_phi`` has a second first level, used by the shield by default
(``SafetySpec.view_decel = a > 0``): the braking form

    h_bar = phi(e_stop) - phi(alpha_eff),  e_stop = e + b(e_dot),
    b(z) = z sqrt(z^2 + c0^2) / (2 a),

where ``e_dot = theta_dot - r`` (no current) and ``b`` is the turn still to come when braking the
yaw at ``a`` (``c0`` = :data:`VIEW_LEAD` keeps ``b' > 0``, so ``tau_r`` acts at ``e_dot = 0``),
and ``phi(z) = sqrt(z^2 + s^2)`` (``s`` = :data:`VIEW_SMOOTHING`) grows like ``|z|``, so the row's
gradient and rate stay bounded far outside the set (they set the margins) where ``z^2`` would
grow them with ``e_stop``. ``h_bar <= 0`` keeps ``e`` in the cone: where ``e`` peaks the true
``e_dot`` is 0, so the model's ``e_dot`` is minus the current's part, at most ``gamma / rho``,
and ``|e| <= |e_stop| + b(gamma / rho) <= alpha`` with ``alpha_eff = alpha - b(gamma / rho)``.
Unlike ``L_f h + k h`` for ``h = e^2 - alpha^2`` (``2 e e_dot + k (e^2 - alpha^2)``: any yaw rate
is allowed through ``e = 0``), it bounds the yaw rate everywhere in the cone by what the yaw
moment can still stop.

With ``SafetySpec.view_munk = kappa > 0`` the deceleration is state-dependent,
``a(u, v) = a0 g(1 - kappa q)``, ``q`` a smooth ``|u v|`` and ``g`` a soft floor at
:data:`MUNK_FLOOR`: braking the yaw rate works against the Munk moment ``(m11 - m22) u v``, which
at ``kappa = |m11 - m22| / tau_r_max`` is the share of the yaw authority it can take. Then
``h_bar`` depends on ``u`` and ``v``, and ``tau_u`` enters the view row: slowing down is a way
to keep the cone viable (a vessel reversing at 1.3 m/s with 0.2 m/s of sway has 40% of its yaw
moment taken).

Everything is analytic (compiled with numba): gradients and Hessians of ``h`` in ``q`` come from
``marine_env.safety.barrier_one``; tests compare every derivative with finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from marine_env.physics import derivative_kernel, pack_vessel
from marine_env.safety import ANGLE, PAIR, BarrierLayout, SafetySpec, barrier_one, clf_geometry
from marine_env.vessel import VesselParams

#: ``c0`` of the braking view barrier (rad/s; module docstring).
VIEW_LEAD = 0.5
#: ``s`` in ``phi(z) = sqrt(z^2 + s^2)`` of the braking view barrier (rad).
VIEW_SMOOTHING = 0.5
#: The Munk-aware deceleration's soft floor (a fraction of ``a0``) and its smoothing widths
#: (of the floor, and of ``|u v|`` in m^2/s^2).
MUNK_FLOOR, MUNK_FLOOR_WIDTH, MUNK_UV_WIDTH = 0.5, 0.1, 0.02


@dataclass(frozen=True)
class BarrierTerms:
    """Per-barrier quantities at one state (K barriers, slots a and b of 6 states each)."""

    h: np.ndarray  # (K,)
    h_bar: np.ndarray  # (K,)
    grad_h_bar: np.ndarray  # (K, 12): d h_bar / d(X_a, X_b)
    lf_h_bar: np.ndarray  # (K,)
    lg_h_bar: np.ndarray  # (K, 4): coefficients of (tau_u_a, tau_r_a, tau_u_b, tau_r_b)
    push_h_bar: np.ndarray  # (K,): gamma * sum_a |d h_bar / d p_a|, the current's worst case
    grad_norm: np.ndarray  # (K,): |d h_bar / d X_a| + |d h_bar / d X_b|


@dataclass(frozen=True)
class ClfTerms:
    """Goal CLF per agent (paper's V with state-dependent X_d)."""

    v: np.ndarray  # (N,)
    grad_v: np.ndarray  # (N, 6)
    lf_v: np.ndarray  # (N,)
    lg_v: np.ndarray  # (N, 2)
    push_v: np.ndarray  # (N,): gamma * |dV/dp|
    grad_norm: np.ndarray  # (N,): |dV/dX|
    lg2_v: np.ndarray  # (N, 2): d/dtau of V's second time derivative at zero input (clf_terms)
    drift_nu: np.ndarray  # (N, 2): the drift's (u_dot, r_dot) at zero input
    damping_nu: np.ndarray  # (N, 2): -d u_dot/du, -d r_dot/dr (the drag's local rates, 1/s)


def _norms(vectors: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...d,...d->...", vectors, vectors))


def barrier_terms(states: np.ndarray, spec: SafetySpec, layout: BarrierLayout,
                  vessel: VesselParams, gamma: float, gain: float, sigma: float) -> BarrierTerms:
    """``h``, ``h_bar`` and the Lie derivatives of ``h_bar`` for every barrier at ``states``."""
    out = _barrier_terms_kernel(
        np.ascontiguousarray(states, dtype=np.float64), layout.kind, layout.agent_a,
        layout.agent_b, np.ascontiguousarray(spec.poi), float(spec.safety_distance),
        float(spec.fov_radius), float(spec.fov_half_angle), float(spec.keep_off),
        float(spec.view_decel), float(spec.view_munk), float(gamma), float(gain), float(sigma),
        pack_vessel(vessel), float(spec.pair_lead), bool(spec.uniform_current))
    return BarrierTerms(*out)


@njit(cache=True)
def _barrier_terms_kernel(states, kind, agent_a, agent_b, poi, d_s, radius, alpha, keep, decel,
                          munk, gamma, gain, sigma, vp, lead, common):
    n, k = states.shape[0], kind.shape[0]
    f = np.empty((n, 6))
    derivative_kernel(states, np.zeros((n, 2)), np.zeros((n, 2)), vp, f)  # drift f(X)
    h, h_bar, lf, push, norm = np.empty(k), np.empty(k), np.empty(k), np.empty(k), np.empty(k)
    grad_bar, lg = np.zeros((k, 12)), np.empty((k, 4))
    grad, hess = np.empty(6), np.empty((6, 6))
    qdot, d_q, d_nu = np.empty(6), np.empty(6), np.empty(6)
    for m in range(k):
        a, b = agent_a[m], agent_b[m]
        two = kind[m] == PAIR  # a second agent in slot b
        h[m] = barrier_one(kind[m], a, b, states, poi, d_s, radius, alpha, keep, lead, grad,
                           hess)
        if kind[m] == ANGLE and decel > 0.0:
            h_bar[m], lf[m], push[m], norm[m] = _braking_view(states[a], poi[a], alpha, gamma,
                                                              decel, munk, f[a], grad_bar[m])
            lg[m, 0], lg[m, 1] = grad_bar[m, 3] / vp[0], grad_bar[m, 5] / vp[2]
            lg[m, 2], lg[m, 3] = 0.0, 0.0
            continue
        for slot, i in ((0, a), (3, b)):
            c, s = np.cos(states[i, 2]), np.sin(states[i, 2])
            u, v, r = states[i, 3], states[i, 4], states[i, 5]
            use = 1.0 if (slot == 0 or two) else 0.0
            qdot[slot] = use * (u * c - v * s)
            qdot[slot + 1] = use * (u * s + v * c)
            qdot[slot + 2] = use * r
            # d(L_f h)/d nu = (R(psi)^T dh/dp, dh/dpsi)
            d_nu[slot] = grad[slot] * c + grad[slot + 1] * s
            d_nu[slot + 1] = -grad[slot] * s + grad[slot + 1] * c
            d_nu[slot + 2] = grad[slot + 2]
        lf_h = 0.0
        for i in range(6):
            lf_h += grad[i] * qdot[i]
            acc = 0.0
            for j in range(6):
                acc += hess[i, j] * qdot[j]
            d_q[i] = acc
        # the rotation of q_dot with psi: d p_dot / d psi = (-y_dot, x_dot)
        d_q[2] += -grad[0] * qdot[1] + grad[1] * qdot[0]
        d_q[5] += -grad[3] * qdot[4] + grad[4] * qdot[3]
        if two and common:  # one current for both: gamma sqrt(|dh/dp_a + dh/dp_b|^2 + sigma^2)
            jx, jy = grad[0] + grad[3], grad[1] + grad[4]
            norm_a, norm_b = np.sqrt(jx * jx + jy * jy + sigma * sigma), 0.0
            for i in range(6):
                d_q[i] += gamma * (jx * (hess[i, 0] + hess[i, 3])
                                   + jy * (hess[i, 1] + hess[i, 4])) / norm_a + gain * grad[i]
        else:  # robust first-level term gamma * sqrt(|dh/dp_a|^2 + sigma^2) (+ slot b)
            norm_a = np.sqrt(grad[0] ** 2 + grad[1] ** 2 + sigma * sigma)
            norm_b = np.sqrt(grad[3] ** 2 + grad[4] ** 2 + sigma * sigma) if two else 0.0
            for i in range(6):
                d_q[i] += gamma * (hess[i, 0] * grad[0] + hess[i, 1] * grad[1]) / norm_a
                if two:
                    d_q[i] += gamma * (hess[i, 3] * grad[3] + hess[i, 4] * grad[4]) / norm_b
                d_q[i] += gain * grad[i]
        h_bar[m] = lf_h + gamma * (norm_a + norm_b) + gain * h[m]
        for i in range(3):
            grad_bar[m, i], grad_bar[m, 3 + i] = d_q[i], d_nu[i]
            if two:
                grad_bar[m, 6 + i], grad_bar[m, 9 + i] = d_q[3 + i], d_nu[3 + i]
        acc = 0.0
        for i in range(6):
            acc += grad_bar[m, i] * f[a, i] + grad_bar[m, 6 + i] * f[b, i]
        lf[m] = acc
        lg[m, 0], lg[m, 1] = grad_bar[m, 3] / vp[0], grad_bar[m, 5] / vp[2]
        lg[m, 2], lg[m, 3] = grad_bar[m, 9] / vp[0], grad_bar[m, 11] / vp[2]
        if two and common:
            push[m] = gamma * np.hypot(grad_bar[m, 0] + grad_bar[m, 6],
                                       grad_bar[m, 1] + grad_bar[m, 7])
        else:
            push[m] = gamma * (np.sqrt(grad_bar[m, 0] ** 2 + grad_bar[m, 1] ** 2)
                               + np.sqrt(grad_bar[m, 6] ** 2 + grad_bar[m, 7] ** 2))
        norm[m] = np.sqrt(np.sum(grad_bar[m, :6] ** 2)) + np.sqrt(np.sum(grad_bar[m, 6:] ** 2))
    return h, h_bar, grad_bar, lf, lg, push, norm


@njit(cache=True)
def _brake(z, decel):
    """``b(z)`` and ``b'(z)`` of the braking view barrier (module docstring)."""
    root = np.sqrt(z * z + VIEW_LEAD * VIEW_LEAD)
    return z * root / (2.0 * decel), (2.0 * z * z + VIEW_LEAD * VIEW_LEAD) / (2.0 * decel * root)


@njit(cache=True)
def _munk_decel(u, v, decel, munk):
    """``a(u, v)`` and its ``d/du``, ``d/dv`` (module docstring; ``munk = 0``: ``a0``)."""
    if munk <= 0.0:
        return decel, 0.0, 0.0
    uv = u * v
    root = np.sqrt(uv * uv + MUNK_UV_WIDTH * MUNK_UV_WIDTH)
    frac = 1.0 - munk * (root - MUNK_UV_WIDTH)
    gap = frac - MUNK_FLOOR
    soft = np.sqrt(gap * gap + MUNK_FLOOR_WIDTH * MUNK_FLOOR_WIDTH)
    g = 0.5 * (frac + MUNK_FLOOR + soft)
    dg = 0.5 * (1.0 + gap / soft) * (-munk) * uv / root  # d g / d(uv)
    return decel * g, decel * dg * v, decel * dg * u


@njit(cache=True)
def _braking_view(x, poi, alpha, gamma, decel0, munk, f, out):
    """Braking first level of ``h_phi`` at one agent's state ``x`` (module docstring): fills
    ``d h_bar / d X`` into ``out[:6]`` and returns ``h_bar, L_f h_bar, gamma |dh_bar/dp|`` and
    ``|dh_bar/dX|``."""
    dx, dy = poi[0] - x[0], poi[1] - x[1]
    psi, u, v, r = x[2], x[3], x[4], x[5]
    rho2 = dx * dx + dy * dy
    rho = np.sqrt(rho2)
    c, s = np.cos(psi), np.sin(psi)
    xd, yd = u * c - v * s, u * s + v * c
    e = np.pi - np.mod(np.pi - (np.arctan2(dy, dx) - psi), 2.0 * np.pi)
    th_dot = (dy * xd - dx * yd) / rho2  # bearing rate
    e_dot = th_dot - r
    decel, da_u, da_v = _munk_decel(u, v, decel0, munk)
    b, db = _brake(e_dot, decel)
    e_stop = e + b
    bw, dbw = _brake(gamma / rho, decel)
    alpha_eff = alpha - bw
    # b and bw scale as 1 / a: d b / d a = -b / a
    # d e / dX and d e_dot / dX, X = (x, y, psi, u, v, r)
    ge = (dy / rho2, -dx / rho2, -1.0, 0.0, 0.0, 0.0)
    ged = ((yd + 2.0 * dx * th_dot) / rho2, (-xd + 2.0 * dy * th_dot) / rho2,
           -(dx * xd + dy * yd) / rho2, (dy * c - dx * s) / rho2, (-dy * s - dx * c) / rho2, -1.0)
    s2 = VIEW_SMOOTHING * VIEW_SMOOTHING
    phi, phi_alpha = np.sqrt(e_stop * e_stop + s2), np.sqrt(alpha_eff * alpha_eff + s2)
    out[:] = 0.0
    for i in range(6):
        out[i] = e_stop / phi * (ge[i] + db * ged[i])
    # alpha_eff depends on rho: d (gamma / rho) / dp = gamma (dx, dy) / rho^3
    out[0] += alpha_eff / phi_alpha * dbw * gamma * dx / (rho2 * rho)
    out[1] += alpha_eff / phi_alpha * dbw * gamma * dy / (rho2 * rho)
    for i, da in ((3, da_u), (4, da_v)):
        out[i] += (-e_stop / phi * b + alpha_eff / phi_alpha * (-bw)) / decel * da
    lf = 0.0
    for i in range(6):
        lf += out[i] * f[i]
    push = gamma * np.sqrt(out[0] ** 2 + out[1] ** 2)
    squares = 0.0  # |out[:6]|^2, summed in order without a temporary array
    for i in range(6):
        squares += out[i] ** 2
    return phi - phi_alpha, lf, push, np.sqrt(squares)


def clf_terms(states: np.ndarray, spec: SafetySpec, vessel: VesselParams,
              gamma: float) -> ClfTerms:
    """``V``, ``L_f V``, ``L_g V``, the current's worst case ``gamma |dV/dp|`` and ``lg2_v``, the
    part of ``V_ddot = d/dt (dV/dX F)`` linear in ``tau`` (no current)::

        V_ddot = F' (d2V/dX2) F + dV/dX (df/dX) F,  F = f + g tau
        lg2_v  = 2 f' (d2V/dX2) g + dV/dX (df/dX) g  (per input; g is constant)

    used by the sampled CLF row (``shields.rows.clf``). The columns ``(d2V/dX2) g`` are the
    derivatives of ``dV/dX`` in ``u`` and ``r``, which enter ``V`` only through
    ``u - c1 b_x`` and ``r - c2 s e`` (``marine_env.safety.clf_geometry``)."""
    v, grad = clf_geometry(states, spec)
    states = np.ascontiguousarray(states, dtype=np.float64)
    return ClfTerms(v, grad, *_clf_lie(states, grad, pack_vessel(vessel), float(gamma)),
                    *_clf_second_order(states, grad, np.ascontiguousarray(spec.goals),
                                       float(spec.c1), float(spec.c2),
                                       float(spec.goal_blend_radius) ** 2, pack_vessel(vessel)))


@njit(cache=True)
def _clf_lie(states, grad, vp, gamma):
    n = states.shape[0]
    f = np.empty((n, 6))
    derivative_kernel(states, np.zeros((n, 2)), np.zeros((n, 2)), vp, f)
    lf, lg, push, norm = np.empty(n), np.empty((n, 2)), np.empty(n), np.empty(n)
    for i in range(n):
        lf[i] = np.sum(grad[i] * f[i])
        lg[i, 0], lg[i, 1] = grad[i, 3] / vp[0], grad[i, 5] / vp[2]
        push[i] = gamma * np.sqrt(grad[i, 0] ** 2 + grad[i, 1] ** 2)
        norm[i] = np.sqrt(np.sum(grad[i] ** 2))
    return lf, lg, push, norm


@njit(cache=True)
def _clf_second_order(states, grad, goals, c1, c2, rho0_sq, vp):
    """``lg2_v`` of :func:`clf_terms` (N, 2), per N of ``tau_u`` and per N m of ``tau_r``, and
    the drift's ``(u_dot, r_dot)`` and their damping rates ``-(du_dot/du, dr_dot/dr)``."""
    m11, m22, m33, x_u, x_uu, n_r, n_rr = vp[0], vp[1], vp[2], vp[3], vp[4], vp[7], vp[8]
    n = states.shape[0]
    f = np.empty((n, 6))
    derivative_kernel(states, np.zeros((n, 2)), np.zeros((n, 2)), vp, f)
    out, nu, damping = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    for i in range(n):
        dx, dy = goals[i, 0] - states[i, 0], goals[i, 1] - states[i, 1]
        psi, u, v, r = states[i, 2], states[i, 3], states[i, 4], states[i, 5]
        cos, sin = np.cos(psi), np.sin(psi)
        by = -dx * sin + dy * cos
        e = np.pi - np.mod(np.pi - (np.arctan2(dy, dx) - psi), 2.0 * np.pi)
        denom = dx * dx + dy * dy + rho0_sq
        s = (dx * dx + dy * dy) / denom
        k = rho0_sq / (denom * denom)
        dse_x, dse_y = -2.0 * k * dx * e + dy / denom, -2.0 * k * dy * e - dx / denom
        fi, gi = f[i], grad[i]
        # u: d(dV/dX)/du = d(e_u)/dX = (c1 cos, c1 sin, -c1 b_y, 1, 0, 0); df/du
        hess_f = c1 * (cos * fi[0] + sin * fi[1] - by * fi[2]) + fi[3]
        grad_df = (gi[0] * cos + gi[1] * sin + gi[3] * (x_u + 2.0 * x_uu * abs(u)) / m11
                   - gi[4] * m11 * r / m22 + gi[5] * (m11 - m22) * v / m33)
        out[i, 0] = (2.0 * hess_f + grad_df) / m11
        damping[i, 0] = -(x_u + 2.0 * x_uu * abs(u)) / m11
        # r: d(dV/dX)/dr = d(e_r)/dX = (-c2 dse_x, -c2 dse_y, c2 s, 0, 0, 1); df/dr
        hess_f = c2 * (-dse_x * fi[0] - dse_y * fi[1] + s * fi[2]) + fi[5]
        grad_df = (gi[2] + gi[3] * m22 * v / m11 - gi[4] * m11 * u / m22
                   + gi[5] * (n_r + 2.0 * n_rr * abs(r)) / m33)
        out[i, 1] = (2.0 * hess_f + grad_df) / m33
        damping[i, 1] = -(n_r + 2.0 * n_rr * abs(r)) / m33
        nu[i, 0], nu[i, 1] = fi[3], fi[5]
    return out, nu, damping
