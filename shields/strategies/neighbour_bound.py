"""Which pair barriers can matter within one held step: a distance bound derived from ``h_bar``.

For a pair ``h = d_s^2 - D^2`` (``D = |p_i - p_j|``) the robust first-level barrier
(``shields.rows.rd2``) is bounded by the distance and the two speeds ``s = |(u, v)|`` alone::

    h_bar = L_f h + gamma sum_a sqrt(|dh/dp_a|^2 + sigma^2) + k h
          <= 2 D (s_i + s_j) + 2 gamma (2 D + sigma) + k (d_s^2 - D^2)  =: g(D)

(``|L_f h| = |2 (p_i - p_j) . (p_i_dot - p_j_dot)| <= 2 D (s_i + s_j)``, ``|dh/dp_a| = 2 D``).
``g`` is concave in ``D`` and negative beyond its larger root

    D* = [(S + 2 gamma) + sqrt((S + 2 gamma)^2 + k (k d_s^2 + 2 gamma sigma))] / k,
    S = s_i+ + s_j+.

Over one held step of ``dt``, for every true state within ``eps`` of ``x_hat``, every input in
the box and every current ``|w| <= gamma``, the true distance stays above
``D_hat - 2 eps - dt (S + 2 gamma)`` and the speeds below their bounds ``s+``
(:func:`speed_bounds`),
so a pair with ``D_hat > D* + 2 eps + dt (S + 2 gamma)`` (:func:`pair_radius`) keeps
``h_bar < 0`` (and ``h < 0``) over the whole step whatever the shield does: its row is dropped.
``tests/test_decentralized.py`` checks it on randomized states simulated through the step.

The shield's pair barrier on bow points ``l`` ahead (``ShieldConfig.barrier.pair_lead``,
``marine_env.safety._lead_pair``: ``h = (d_s + 2 l)^2 - |Delta|^2``, ``Delta = p_i - p_j + l (w_i
- w_j)``) has the same ``g`` in ``|Delta|`` with ``d_s + 2 l`` for ``d_s`` and the bow points'
speeds ``S' = S + l (r_i+ + r_j+)`` for ``S`` (``|Delta_dot| <= s_i + s_j + l (|r_i| + |r_j|)``);
``|Delta|`` moves by at most ``2 sqrt(1 + l^2) eps + dt (S' + 2 gamma)`` over the step and the
eps-ball, so a pair whose estimated bow points are farther apart than ``D*(S', d_s + 2 l) + 2
sqrt(1 + l^2) eps + dt (S' + 2 gamma)`` is dropped. The radius is in ``|Delta_hat|`` (the bow
points' distance, direction-aware), not in the centres' ``D``: the candidates come from the
spatial index at that radius plus ``2 l`` (``|Delta| <= D + 2 l``), which it then filters.

Under a uniform current (``ShieldConfig.barrier.uniform_current``) the pair rows' current term is
smaller than the ``2 gamma`` used here, which only keeps more pairs: the bound stays sound.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.neighbours import candidate_pairs
from marine_env.vessel import VesselParams

#: Fixed-point iterations of :func:`speed_bounds` (dt a / speed is ~0.1 at the default dt).
SPEED_ITERATIONS = 12


def speed_bounds(x_hat: np.ndarray, eps: float, dt: float, vessel: VesselParams
                 ) -> np.ndarray:
    """Per agent, a bound ``s+`` on the true speed ``|(u, v)|`` over the held step (N,).

    The body speeds' magnitudes grow at most at ``d|u|/dt <= (tau_u,max + m22 |v||r|) / m11``,
    ``d|v|/dt <= m11 |u||r| / m22``, ``d|r|/dt <= (tau_r,max + |m11 - m22| |u||v|) / m33`` (the
    drag only slows them), so bounds ``B >= |nu_hat| + eps + dt a(B)`` hold over the step; ``B``
    is the least fixed point, reached by iteration from ``|nu_hat| + eps``. Raises
    ``FloatingPointError`` when it does not converge (``dt`` far too large for the speeds)."""
    return speed_and_yaw_bounds(x_hat, eps, dt, vessel)[0]


def speed_and_yaw_bounds(x_hat: np.ndarray, eps: float, dt: float, vessel: VesselParams
                         ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`speed_bounds` and the matching bounds on ``|r|`` over the held step, both (N,)."""
    bounds, yaw = _speed_kernel(np.ascontiguousarray(x_hat, dtype=np.float64), float(eps),
                                float(dt), vessel.m11, vessel.m22, vessel.m33, vessel.tau_u_max,
                                vessel.tau_r_max, SPEED_ITERATIONS)
    if not np.all(np.isfinite(bounds)):
        bad = int(np.flatnonzero(~np.isfinite(bounds))[0])
        raise FloatingPointError(f"speed_bounds: no bound over dt={dt} for agent {bad} at "
                                 f"x_hat={x_hat[bad].tolist()} (non-finite or not converged)")
    return bounds, yaw


@njit(cache=True)
def _speed_kernel(x_hat, eps, dt, m11, m22, m33, tau_u, tau_r, iterations):
    n = x_hat.shape[0]
    out, yaw = np.empty(n), np.empty(n)
    for i in range(n):
        u0, v0, r0 = abs(x_hat[i, 3]) + eps, abs(x_hat[i, 4]) + eps, abs(x_hat[i, 5]) + eps
        u, v, r = u0, v0, r0
        for _ in range(iterations):
            u, v, r = (u0 + dt * (tau_u + m22 * v * r) / m11, v0 + dt * m11 * u * r / m22,
                       r0 + dt * (tau_r + abs(m11 - m22) * u * v) / m33)
        need_u = u0 + dt * (tau_u + m22 * v * r) / m11
        need_v = v0 + dt * m11 * u * r / m22
        need_r = r0 + dt * (tau_r + abs(m11 - m22) * u * v) / m33
        slack = 1e-9 * (1.0 + u + v + r)
        ok = need_u <= u + slack and need_v <= v + slack and need_r <= r + slack
        out[i] = np.sqrt(u * u + v * v) if ok else np.inf
        yaw[i] = r if ok else np.inf
    return out, yaw


def pair_radius(speed_sum, gamma: float, gain: float, safety_distance: float, sigma: float,
                eps: float, dt: float, lead: float = 0.0, yaw_sum=0.0):
    """``D* + 2 eps + dt (S + 2 gamma)`` of the module docstring for ``S = speed_sum``
    (scalar or array): pairs estimated farther apart keep ``h_bar < 0`` over the step; with
    ``lead`` (the bow-point barrier) and ``yaw_sum = r_i+ + r_j+``, its radius in the bow points'
    distance ``|Delta_hat|`` (:func:`bow_gap`)."""
    drive = (np.asarray(speed_sum, dtype=np.float64) + lead * np.asarray(yaw_sum, dtype=np.float64)
             + 2.0 * gamma)
    span = safety_distance + 2.0 * lead
    root = (drive + np.sqrt(drive**2 + gain * (gain * span**2 + 2.0 * gamma * sigma))) / gain
    return root + 2.0 * np.sqrt(1.0 + lead * lead) * eps + dt * drive


def bow_gap(x_hat: np.ndarray, i: np.ndarray, j: np.ndarray, lead: float) -> np.ndarray:
    """``|Delta| = |p_i - p_j + l (w_i - w_j)|`` of the pairs ``(i, j)`` (``w``: the heading's
    unit vector; the centres' distance for ``lead = 0``)."""
    dx = x_hat[i, 0] - x_hat[j, 0] + lead * (np.cos(x_hat[i, 2]) - np.cos(x_hat[j, 2]))
    dy = x_hat[i, 1] - x_hat[j, 1] + lead * (np.sin(x_hat[i, 2]) - np.sin(x_hat[j, 2]))
    return np.hypot(dx, dy)


def active_pairs(x_hat: np.ndarray, eps: float, dt: float, vessel: VesselParams, gamma: float,
                 gain: float, safety_distance: float, sigma: float, lead: float = 0.0
                 ) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j`` (lexicographic, (P, 2)) whose ``h_bar`` may reach 0 within
    the step: a cKDTree query at the largest radius (``marine_env.neighbours``), then each
    pair against the radius of its own two speed bounds (``lead``: the bow-point barrier's)."""
    speeds, yaw = speed_and_yaw_bounds(x_hat, eps, dt, vessel)
    top = pair_radius(2.0 * speeds.max(initial=0.0), gamma, gain, safety_distance, sigma, eps,
                      dt, lead, 2.0 * yaw.max(initial=0.0))
    pairs = candidate_pairs(x_hat[:, :2], float(top) + 2.0 * lead)
    if not len(pairs):
        return pairs
    i, j = pairs[:, 0], pairs[:, 1]
    keep = bow_gap(x_hat, i, j, lead) <= pair_radius(speeds[i] + speeds[j], gamma, gain,
                                                     safety_distance, sigma, eps, dt, lead,
                                                     yaw[i] + yaw[j])
    return pairs[keep]
