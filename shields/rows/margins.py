"""Margins of the robust CBF rows at ``x_hat``: the estimation-error shift of ``h_bar`` and of the
row (Lipschitz bounds over the eps-ball, ``shields.rows.lipschitz``) and the sampled-data margin for
holding the control over ``dt``; for the braking view rows, a local margin at ``x_hat``
(:func:`view_step_change`) where it is below the tables'."""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.physics import derivative_kernel
from marine_env.safety import ANGLE, PAIR
from shields.rows.rd2 import _braking_view

#: The estimation margins of ``ShieldConfig.margin``, as the rows kernel takes them.
MARGIN_CODES = {"paper": 0, "full": 1, "local": 2}


@njit(cache=True)
def row_margins(h_bar, lf, push, grad_norm, kind, radius, cell, tables, finite_bins, bin_width,
                eps, dt, mode, share, sampled_data):
    """Per barrier: the CBF row's right-hand side and ``h_bar_hat`` as enforced in the QP, the
    certified margin ``l_row eps + 1/2 M dt``, ``s`` (a bound of ``h_bar`` over the eps-ball)
    and the QP's margin.

    Also the ``paper`` mode's QP margin and ``h_bar_hat``, which the elastic fallback gives the
    rows already outside their robust sets (``shields.fallback.elastic_rows``). Where a shift's
    constant is inf (past the calibrated speeds), ``h_bar_hat`` takes ``paper``'s shift.

    ``tables`` (4, kinds, cells+1, B+1): ``l_h_bar``, ``l_row``, ``M`` and ``h_bar``'s
    curvature ``H`` by kind, speed cell and radius bin (``shields.rows.lipschitz``; the last
    cell and bin inf). ``cell`` is each barrier's speed cell over the step (the larger of its
    agents'), so the constants are local: they bound the row at the speeds and radii this
    state can reach. Outside the calibrated domain the constants are inf: nothing is certified
    there. The QP's margins take the radius bin clamped into ``finite_bins`` (the calibrated
    bins of the kind and cell, ``LipschitzBounds.finite_bins``): the domain starts at
    ``0.8 d_s`` for pairs and at ``rho_min`` for the point of interest, and the widening by a
    step's motion makes the first bins inf, which would give a pair at contact or a vessel
    inside its keep-off disc no sampled-data margin at all. Past the last speed cell the QP
    keeps the paper's rows (margin 0).

    The estimation shift of ``h_bar`` by ``mode`` (:data:`MARGIN_CODES`):

    - ``local`` (2): ``min(l_h_bar eps, eps |dh_bar/dX(x_hat)| + c H eps^2)``, both bounds of
      ``h_bar``'s rise over the ball. The second is Taylor's: along the segment to a true state
      ``X`` (``|X_i - x_hat_i| <= eps`` for each of the barrier's agents) the gradient term is
      at most ``eps (|dh_bar/dX_a| + |dh_bar/dX_b|)`` and the second-order term
      ``1/2 H |X - x_hat|^2``, with ``|X - x_hat|^2 <= 2 eps^2`` for a pair (``c = 1``) and
      ``eps^2`` for one agent (``c = 1/2``). The row margin is ``l_row eps``.
    - ``full`` (1): ``l_h_bar eps``, the domain cell's worst gradient; the row margin
      ``l_row eps``.
    - ``paper`` (0): ``eps |dh_bar/dX(x_hat)|``, the gradient at one point (the paper's ``l
      eps`` with ``l`` taken at ``x_hat``), no row margin: a heuristic, not a bound over the
      ball; ``s`` is then ``full``'s, so such a step is certified only where it meets that.
    """
    k = kind.shape[0]
    rhs, h_bar_hat, certified, s, margin = (np.empty(k), np.empty(k), np.empty(k), np.empty(k),
                                            np.empty(k))
    paper_margin, paper_h_bar_hat = np.empty(k), np.empty(k)
    last = tables.shape[3] - 1
    for m in range(k):
        point = eps * grad_norm[m]
        second = (1.0 if kind[m] == PAIR else 0.5) * eps * eps  # a pair: two agents' errors
        b = min(int(radius[m] / bin_width), last)
        c = cell[m]
        l_h_bar, l_row = tables[0, kind[m], c, b], tables[1, kind[m], c, b]
        rate, curve = tables[2, kind[m], c, b], tables[3, kind[m], c, b]
        if eps == 0.0:
            l_h_bar, l_row, point, second = 0.0, 0.0, 0.0, 0.0
        certified[m] = l_row * eps + 0.5 * rate * dt
        bound = l_h_bar * eps
        if mode == 2:
            bound = min(bound, point + curve * second)
        s[m] = h_bar[m] + bound
        # the QP's constants: the nearest calibrated bin (docstring)
        b = min(max(b, finite_bins[0, kind[m], c]), finite_bins[1, kind[m], c])
        l_h_bar, l_row = tables[0, kind[m], c, b], tables[1, kind[m], c, b]
        curve = tables[3, kind[m], c, b]
        if eps == 0.0:
            l_h_bar, l_row = 0.0, 0.0
        sampled = 0.5 * tables[2, kind[m], c, b] * dt
        if mode == 0:
            shift = point
            mg = sampled if sampled_data else 0.0
        else:
            shift, row = l_h_bar * eps, l_row * eps
            if mode == 2:
                shift = point + share * (min(shift, point + curve * second) - point)
                row *= share
            mg = row + (sampled if sampled_data else 0.0)
        margin[m] = mg if np.isfinite(mg) else 0.0
        h_bar_hat[m] = h_bar[m] + (shift if np.isfinite(shift) else point)
        rhs[m] = -lf[m] - push[m] - margin[m]
        paper = sampled if sampled_data else 0.0
        paper_margin[m] = paper if np.isfinite(paper) else 0.0
        paper_h_bar_hat[m] = h_bar[m] + point
    return rhs, h_bar_hat, certified, s, margin, paper_margin, paper_h_bar_hat


@njit(cache=True)
def _view_row(state, zero, poi, alpha, gamma, decel, munk, vp, f, grad):
    """The braking view row ``r(X, tau) = r0 + a_u tau_u + a_r tau_r`` at ``state`` (1, 6)
    (``r0 = L_f h_bar + gamma |dh_bar/dp|``, ``a = L_g h_bar``): ``(r0, a_u, a_r)``; ``zero``,
    ``f`` and ``grad`` are work arrays."""
    derivative_kernel(state, zero, zero, vp, f)
    _, lf, push, _ = _braking_view(state[0], poi, alpha, gamma, decel, munk, f[0], grad)
    return lf + push, grad[3] / vp[0], grad[5] / vp[2]


@njit(cache=True)
def view_step_change(x, poi, alpha, gamma, decel, munk, vp, tau_max, dt, safety, eps):
    """Local margin of one agent's braking view row (the rows stage's, ``shields.rows.stage``):
    the row's largest change ``|r(X', tau) - r(x, tau)|`` over the corners ``X'`` of the box of
    headings and speeds that the true state can hold within the step, for inputs ``tau`` on a
    3 x 3 grid of the box (``r`` is affine in ``tau``: one evaluation per corner). The box
    around the estimate ``x``: ``|nu_c' - nu_c| <= eps + safety dt a_c`` with ``a_c`` the
    drift's ``|nu_c_dot|`` at ``x`` plus the input's reach (as ``shields.rows.lipschitz.
    reach_level``), and ``|psi' - psi| <= eps (1 + 1/rho') + dt (|r| + the reach of r)``, the
    heading error and the bearing's from a position error at ``rho' = max(rho - eps, 0.5)``
    from the point. It bounds the true row's mean excess over a held step where
    ``1/2 M dt`` takes the speed cell's steepest corner (and ``l_row eps`` the domain's worst
    gradient); ``tests/test_view_margin.py`` checks it against held steps of the true dynamics
    under the current, from corner-biased states and points of their eps-balls.

    It is not a proven bound: the box is evaluated at its 16 corners, not over its faces, and
    it holds (by search) only inside the speed domain (``SafetyDomain``); outside it, where
    ``|r| + eps`` exceeds the domain's yaw rate, a search over the eps-ball finds the row's
    change up to 1.11 times this margin. The certificate asks for the domain, so a certified
    step never rests on it there; the QP still uses it."""
    state, zero = np.empty((1, 6)), np.zeros((1, 2))
    f, grad = np.empty((1, 6)), np.empty(6)
    state[0, :] = x
    r0, a_u, a_r = _view_row(state, zero, poi, alpha, gamma, decel, munk, vp, f, grad)
    reach = np.empty(3)  # f holds the drift at x
    for c in range(3):
        reach[c] = abs(f[0, 3 + c])
    reach[0] += tau_max[0] / vp[0]
    reach[2] += tau_max[1] / vp[2]
    for c in range(3):
        reach[c] *= safety * dt
    rho = max(np.hypot(poi[0] - x[0], poi[1] - x[1]) - eps, 0.5)
    d_psi = dt * (abs(x[5]) + reach[2]) + eps * (1.0 + 1.0 / rho)
    for c in range(3):
        reach[c] += eps
    worst = 0.0
    for k in range(16):
        state[0, 2] = x[2] + (d_psi if k & 1 else -d_psi)
        for c in range(3):
            state[0, 3 + c] = x[3 + c] + (reach[c] if (k >> (c + 1)) & 1 else -reach[c])
        q0, q_u, q_r = _view_row(state, zero, poi, alpha, gamma, decel, munk, vp, f, grad)
        d0, d_u, d_r = q0 - r0, (q_u - a_u) * tau_max[0], (q_r - a_r) * tau_max[1]
        worst = max(worst, abs(d0) + abs(d_u) + abs(d_r))  # the 3 x 3 grid's largest
    return worst


@njit(cache=True)
def local_view_margins(x, kind, agent_a, poi, alpha, gamma, decel, munk, vp, tau_max, dt,
                       safety, eps, rhs, margin, certified, paper_margin):
    """In place: each braking view row's QP margin, certified margin and ``paper`` margin
    lowered to :func:`view_step_change` where that is below them (the QP's right-hand side
    raised by the difference): the box holds every state the true state can reach within the
    step."""
    for m in range(kind.shape[0]):
        if kind[m] == ANGLE:
            a = agent_a[m]
            local = view_step_change(x[a], poi[a], alpha, gamma, decel, munk, vp, tau_max, dt,
                                     safety, eps)
            if local < margin[m]:
                rhs[m] += margin[m] - local
                margin[m] = local
            if local < certified[m]:
                certified[m] = local
            if local < paper_margin[m]:
                paper_margin[m] = local
