"""Compiled rollouts of :class:`agents.approach.ApproachPlanner`: closed-loop candidate
manoeuvres, each simulated on the vessel model under the estimated current and scored on the
paper's CLF ``V`` (``marine_env.safety.clf_geometry``).

A candidate is ``(a_x, a_y, cap, mode)`` in the goal's frame (the goal at the origin):
``STEER`` steers to the aim point ``a`` with a braking speed profile ``min(cap,
sqrt(2 a_b rho_a))`` and, once within ``release`` of it, drifts (zero water speed, bow on the
point of interest); ``VIA`` steers to ``a`` and from there to the goal (at most ``VIA_CAP``),
then drifts; ``HOLD`` steers to a point ``a_x`` short of the goal on the line from the point
of interest and stays on it (station keeping once in the set, with the goal ahead of the bow);
``DRIFT`` drifts from the start. Steering keeps the bow within ``cone`` of
the point of interest: the wanted water velocity is met by the heading in the cone closest to it,
ahead or astern (:func:`guide`). An aim point upstream of the goal lets the current carry a
vessel in at rest in the water, which is how an underactuated vessel whose bow is held on the
point of interest enters ``{V <= 0.1}`` under a cross current.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.physics import _wrap, derivative_kernel
from marine_env.safety import _clf_kernel

DRIFT, STEER, VIA, HOLD = 1.0, 0.0, 2.0, 3.0
#: A ``VIA`` candidate's second leg, to the goal, at most this fast (m/s).
VIA_CAP = 0.6


def candidates(radii, directions: int, caps, via: bool = False, hold: tuple = ()
               ) -> np.ndarray:
    """(C, 4) candidates: drifting now, then per speed cap the goal itself and the aim points
    on circles of ``radii`` around it, ``directions`` to a circle; with ``via`` each aim point
    also as a waypoint (``VIA``: on to the goal from there, e.g. backing off and coming in
    again along the bow); per distance ``d`` in ``hold`` a hold point ``d`` short of the goal
    on the line from the point of interest, steered to at the first cap without release
    (``HOLD``: station keeping against the current with the goal ahead; ``a_x = d``)."""
    rows = [(0.0, 0.0, 0.0, DRIFT)]
    rows += [(float(d), 0.0, float(caps[0]), HOLD) for d in hold]
    angles = 2.0 * np.pi * np.arange(directions) / directions
    modes = (STEER, VIA) if via else (STEER,)
    for cap in caps:
        rows.append((0.0, 0.0, float(cap), STEER))
        rows += [(r * np.cos(a), r * np.sin(a), float(cap), m) for m in modes for r in radii
                 for a in angles]
    return np.array(rows, dtype=np.float64)


@njit(cache=True)
def _hold_point(d, poi):
    """The point ``d`` short of the goal (the origin) on the line from ``poi``."""
    norm = max(np.sqrt(poi[0] * poi[0] + poi[1] * poi[1]), 1e-9)
    return -d * poi[0] / norm, -d * poi[1] / norm


@njit(cache=True)
def guide(s, aim_x, aim_y, drift, cap, w, poi, cone, a_brake, vp, gains, hold=False):
    """``(tau_u, tau_r)`` of one candidate at state ``s`` (goal-relative position): a bearing
    set-point within ``cone`` of the point of interest and a surge set-point, each held by a
    model-based PD law (drag and Coriolis terms cancelled), clipped to the input box. With
    ``hold`` (station keeping): a proportional speed profile ``min(cap, gains[4] rho)`` and
    ahead or astern chosen on the squared velocity error plus ``gains[5] |g|^2`` times the
    squared turn, so that a wanted velocity ``g`` across the bearing does not flip the bow
    from one edge of the cone to the other every step."""
    m11, m22, m33, x_u, x_uu, n_r, n_rr = vp[0], vp[1], vp[2], vp[3], vp[4], vp[7], vp[8]
    x, y, psi, u, v, r = s[0], s[1], s[2], s[3], s[4], s[5]
    bearing = np.arctan2(poi[1] - y, poi[0] - x)
    psi_d, u_d = bearing, 0.0
    if not drift:
        dx, dy = aim_x - x, aim_y - y
        rho = np.sqrt(dx * dx + dy * dy)
        profile = gains[4] * rho if hold else np.sqrt(2.0 * a_brake * rho)
        speed = min(cap, profile) / max(rho, 1e-9)
        gx, gy = speed * dx - w[0], speed * dy - w[1]  # the wanted velocity through the water
        g2 = gx * gx + gy * gy
        if g2 > (1e-6 if hold else 2.5e-3):
            ahead = min(max(_wrap(np.arctan2(gy, gx) - bearing), -cone), cone)
            astern = min(max(_wrap(np.arctan2(-gy, -gx) - bearing), -cone), cone)
            p_ahead = gx * np.cos(bearing + ahead) + gy * np.sin(bearing + ahead)
            p_astern = gx * np.cos(bearing + astern) + gy * np.sin(bearing + astern)
            if hold:
                turn_a, turn_b = _wrap(bearing + ahead - psi), _wrap(bearing + astern - psi)
                better = (g2 - p_ahead * p_ahead + gains[5] * g2 * turn_a * turn_a
                          <= g2 - p_astern * p_astern + gains[5] * g2 * turn_b * turn_b)
            else:
                better = p_ahead >= -p_astern
            if better:
                psi_d, u_d = bearing + ahead, p_ahead
            else:
                psi_d, u_d = bearing + astern, max(p_astern, -gains[3])
    e = _wrap(psi_d - psi)
    tau_r = m33 * (gains[0] * e - gains[1] * r) - n_r * r - n_rr * abs(r) * r - (m11 - m22) * u * v
    tau_u = m11 * gains[2] * (u_d - u) - x_u * u - x_uu * abs(u) * u - m22 * v * r
    return min(max(tau_u, -vp[9]), vp[9]), min(max(tau_r, -vp[10]), vp[10])


@njit(cache=True)
def plan(states, currents, poi, cand, vp, gains, cone, fov, keep_off, a_brake, release, horizon,
         h, time_weight, c1, c2, rho0_sq, previous, hysteresis, hold_level, hold_weight):
    """Best candidate per agent and its input now.

    ``states`` (N, 6) goal-relative estimates, ``currents`` (N, 2), ``poi`` (N, 2) goal-relative.
    Each candidate is rolled out (explicit Euler, step ``h``, to ``horizon``) and scored
    ``min_k (V_k + time_weight t_k)``, plus ``hold_weight`` (N,: per agent) times the mean over
    the rollout of ``V_k``'s excess over ``hold_level`` from that best step on (staying in the
    set once there), plus ``10 x`` the excess of the bearing to the point of interest over
    ``fov`` and of ``keep_off`` over its distance, summed over the rollout; the previous choice
    gets ``hysteresis`` off. Returns (best (N,), tau (N, 2), score (N,))."""
    n, count = states.shape[0], cand.shape[0]
    steps = max(1, int(round(horizon / h)))
    best = np.empty(n, dtype=np.int64)
    tau = np.empty((n, 2))
    score = np.empty(n)
    origin = np.zeros((count, 2))
    x = np.empty((count, 6))
    drift = np.empty(count, dtype=np.bool_)
    aim = np.empty((count, 3))  # the current leg's aim point and cap
    via = np.empty(count, dtype=np.bool_)
    force = np.empty((count, 2))
    rate = np.empty((count, 6))
    w = np.empty((count, 2))
    values = np.empty((steps, count))
    first = np.zeros(count, dtype=np.int64)
    for i in range(n):
        w[:, 0], w[:, 1] = currents[i, 0], currents[i, 1]
        for c in range(count):
            x[c] = states[i]
            drift[c] = cand[c, 3] == DRIFT
            via[c] = cand[c, 3] == VIA
            aim[c, 0], aim[c, 1], aim[c, 2] = cand[c, 0], cand[c, 1], cand[c, 2]
            if cand[c, 3] == HOLD:
                aim[c, 0], aim[c, 1] = _hold_point(cand[c, 0], poi[i])
        cost = np.full(count, np.inf)
        first[:] = 0  # each candidate's best step
        penalty = np.zeros(count)
        for k in range(steps):
            for c in range(count):
                arrived = (x[c, 0] - aim[c, 0]) ** 2 + (x[c, 1] - aim[c, 1]) ** 2 < release ** 2
                if arrived and not drift[c] and cand[c, 3] != HOLD:  # a hold stays on
                    if via[c]:  # on to the goal
                        via[c] = False
                        aim[c, 0], aim[c, 1], aim[c, 2] = 0.0, 0.0, min(aim[c, 2], VIA_CAP)
                    else:
                        drift[c] = True
                force[c, 0], force[c, 1] = guide(x[c], aim[c, 0], aim[c, 1], drift[c],
                                                 aim[c, 2], currents[i], poi[i], cone, a_brake,
                                                 vp, gains, cand[c, 3] == HOLD)
            derivative_kernel(x, force, w, vp, rate)
            x += h * rate
            value, _ = _clf_kernel(x, origin, c1, c2, rho0_sq)
            t = (k + 1) * h
            values[k] = value
            for c in range(count):
                if value[c] + time_weight * t < cost[c]:
                    cost[c], first[c] = value[c] + time_weight * t, k
                dx, dy = poi[i, 0] - x[c, 0], poi[i, 1] - x[c, 1]
                off = abs(_wrap(np.arctan2(dy, dx) - x[c, 2]))
                penalty[c] += 10.0 * (max(0.0, off - fov) + max(0.0, keep_off - np.sqrt(dx * dx
                                                                                       + dy * dy)))
        total = cost + penalty
        if hold_weight[i] > 0.0:
            for c in range(count):
                excess = 0.0
                for k in range(first[c], steps):
                    excess += max(values[k, c] - hold_level, 0.0)
                total[c] += hold_weight[i] * excess / steps
        if previous[i] >= 0:
            total[previous[i]] -= hysteresis
        j = int(np.argmin(total))
        best[i], score[i] = j, total[j]
        ax, ay, cap = cand[j, 0], cand[j, 1], cand[j, 2]
        if cand[j, 3] == HOLD:
            ax, ay = _hold_point(cand[j, 0], poi[i])
        if cand[j, 3] == VIA and (states[i, 0] - ax) ** 2 + (states[i, 1] - ay) ** 2 \
                < release * release:
            ax, ay, cap = 0.0, 0.0, min(cap, VIA_CAP)  # at the waypoint: on to the goal
        tau[i, 0], tau[i, 1] = guide(states[i], ax, ay, cand[j, 3] == DRIFT, cap, currents[i],
                                     poi[i], cone, a_brake, vp, gains, cand[j, 3] == HOLD)
    return best, tau, score
