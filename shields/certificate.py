"""The per-step, per-barrier certificate of the shield.

Guarantee behind ``certified`` (per step, per agent): the solve succeeded, no fallback acted, and
for every barrier of the agent, with ``s = h_bar(x_hat) + l_h_bar eps``:

1. every true state the step can reach (the eps-ball of ``x_hat``, moved by the largest
   accelerations over ``dt``: ``shields.rows.lipschitz.reach_level <= 1``) lies in the declared
   domain, the eps-ball lies in ``{h <= 0}`` (``barrier_upper_bound <= 0``) and ``s <= 0``;
2. the applied action meets the full robust row
   ``L_f h_bar + L_g h_bar tau + gamma |dh_bar/dp| + l_row eps + 1/2 M dt <= -delta s``
   at ``x_hat`` with ``0 <= delta <= 1/dt`` (``l_row`` bounds the row's change over the eps-ball,
   ``M`` its rate of change along the motion; ``shields.rows.lipschitz``).

Then for every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``, the true
``h_bar`` stays ``<= s (1 - delta t) <= 0`` over the held step, so ``h_dot <= -k h`` and the true
``h`` stays ``<= 0`` at every instant of the step (``shields.rows.lipschitz`` for the constants). An
uncertified step may still be safe; it carries no guarantee.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def certificate(lf, lg, push, certified_margin, s, h_hat, dk, tau, in_domain, agent_a, agent_b,
                has_b, dt):
    """The per-barrier certificate of the module docstring, for the applied ``tau``;
    ``in_domain`` (N,): every state the agent can reach within the step lies in D."""
    k = lf.shape[0]
    out = np.empty(k, dtype=np.bool_)
    for m in range(k):
        a, b = agent_a[m], agent_b[m]
        row = lf[m] + push[m] + certified_margin[m] + lg[m, 0] * tau[a, 0] + lg[m, 1] * tau[a, 1]
        if has_b[m]:
            row += lg[m, 2] * tau[b, 0] + lg[m, 3] * tau[b, 1]
        tol = 1e-6 * (1.0 + abs(row))
        out[m] = (h_hat[m] <= 0.0 and s[m] <= 0.0 and dk[m] >= 0.0 and dk[m] * dt <= 1.0
                  and row <= -dk[m] * s[m] + tol and in_domain[a] and in_domain[b])
    return out


@njit(cache=True)
def clip_and_certify(actions, elastic, relaxed_tol, lf, lg, push, certified_margin, s, h_hat,
                     dk, tau_max, in_domain, agent_a, agent_b, has_b, dt):
    """The applied action (the QP's ``actions`` clipped into the box), the elastic amounts
    (those below ``relaxed_tol`` are solver noise: 0) and :func:`certificate` of the applied
    ``tau``, in one compiled pass."""
    n = actions.shape[0]
    applied, tau = np.empty((n, 2)), np.empty((n, 2))
    for i in range(n):
        for c in range(2):
            applied[i, c] = min(max(actions[i, c], -1.0), 1.0)
            tau[i, c] = applied[i, c] * tau_max[c]
    relaxed = np.empty(elastic.shape[0])
    for r in range(elastic.shape[0]):
        relaxed[r] = elastic[r] if elastic[r] > relaxed_tol else 0.0
    return applied, relaxed, certificate(lf, lg, push, certified_margin, s, h_hat, dk, tau,
                                         in_domain, agent_a, agent_b, has_b, dt)
