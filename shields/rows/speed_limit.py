"""The reverse-speed limit: a state-dependent lower bound on each agent's surge input.

A departure from the paper. The barrier

    h_u = -u - u_rev <= 0,   h_u_dot = -u_dot <= k (u + u_rev)  (a first-order CBF, gain k)

is linear in ``tau_u`` alone (``u_dot = f_u(nu) + tau_u / m11``, no current), so it is the
bound ``tau_u >= m11 (-k (u + u_rev) - f_u(nu))`` on one variable: a tightening of the input
box that the QP always meets (clipped to the box; at ``u <= -u_rev`` it asks for forward
thrust). It holds the estimate's speed, ``u_hat >= -u_rev``, so the true one within ``eps``
of it: it is a viability aid, not a safety barrier (the env does not report it), and a robust
form (the bound plus ``eps`` times its gradient, about ``m11 k eps``) would forbid reversing
altogether at the paper's ``eps = 0.5``.

Why (dense crowds): a vessel backing away from a neighbour at full
reverse reaches ``u = -1.3 m/s`` with sway; the Munk moment ``(m11 - m22) u v`` then takes up to
40% of the yaw moment, the braking view row (``shields.rows.rd2``) assumes the whole of it, and the
point of interest leaves the cone while the pair row is relaxed. The limit keeps the vessel out
of that corner; at the default gain it does not bind at ``u >= -0.1 m/s`` (full reverse thrust
stays available to brake from any forward speed).
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def surge_floor(x, vp, tau_u_max, speed, gain, out):
    """Write each agent's least normalized surge input ``a_u = tau_u / tau_u_max`` into
    ``out`` (N,), in ``[-1, 1]``; ``speed <= 0`` turns the limit off (``out = -1``).
    ``vp``: ``marine_env.physics.pack_vessel``."""
    m11, m22, x_u, x_uu = vp[0], vp[1], vp[3], vp[4]
    for i in range(x.shape[0]):
        if speed <= 0.0:
            out[i] = -1.0
            continue
        u, v, r = x[i, 3], x[i, 4], x[i, 5]
        f_u = (m22 * v * r + x_u * u + x_uu * abs(u) * u) / m11
        tau = m11 * (-gain * (u + speed) - f_u)
        out[i] = min(max(tau / tau_u_max, -1.0), 1.0)
