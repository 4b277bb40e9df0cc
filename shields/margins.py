"""Margins of the robust CBF rows at ``x_hat``: the estimation-error shift of ``h_bar`` and of the
row (Lipschitz bounds over the eps-ball, ``shields.lipschitz``) and the sampled-data margin for
holding the control over ``dt``."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def row_margins(h_bar, lf, push, grad_norm, kind, radius, cell, tables, finite_bins, bin_width,
                eps, dt, full, sampled_data):
    """Per barrier: the CBF row's right-hand side and ``h_bar_hat`` as enforced in the QP, the
    certified margin ``l_row eps + 1/2 M dt``, ``s = h_bar + l_h_bar eps`` and the QP's margin.

    ``tables`` (3, kinds, cells+1, B+1): ``l_h_bar``, ``l_row``, ``M`` by kind, speed cell and
    radius bin (``shields.lipschitz``; the last cell and bin inf). ``cell`` is each barrier's
    speed cell over the step (the larger of its agents'), so the sampled-data margin
    ``1/2 M dt`` is local: it bounds the row's rate at the speeds this state can reach.
    Outside the calibrated domain the constants are inf: nothing is certified there. The QP's
    margins take the radius bin clamped into ``finite_bins`` (the calibrated bins of the kind
    and cell, ``LipschitzBounds.finite_bins``): the domain starts at ``0.8 d_s`` for pairs and
    at ``rho_min`` for the point of interest, and the widening by a step's motion makes the
    first bins inf, which once gave a pair at contact or a vessel inside its keep-off disc no
    sampled-data margin at all. Past the last speed cell the QP keeps the paper's rows (margin
    0). In ``paper`` mode the estimation shift is the local gradient norm of
    ``h_bar`` times eps (the paper's ``l eps`` with ``l`` taken at ``x_hat``).
    """
    k = kind.shape[0]
    rhs, h_bar_hat, certified, s, margin = (np.empty(k), np.empty(k), np.empty(k), np.empty(k),
                                            np.empty(k))
    last = tables.shape[3] - 1
    for m in range(k):
        b = min(int(radius[m] / bin_width), last)
        c = cell[m]
        l_h_bar, l_row = tables[0, kind[m], c, b], tables[1, kind[m], c, b]
        rate = tables[2, kind[m], c, b]
        if eps == 0.0:
            l_h_bar, l_row = 0.0, 0.0
        certified[m] = l_row * eps + 0.5 * rate * dt
        s[m] = h_bar[m] + l_h_bar * eps
        # the QP's constants: the nearest calibrated bin (docstring)
        b = min(max(b, finite_bins[0, kind[m], c]), finite_bins[1, kind[m], c])
        l_h_bar, l_row = tables[0, kind[m], c, b], tables[1, kind[m], c, b]
        if eps == 0.0:
            l_h_bar, l_row = 0.0, 0.0
        sampled = 0.5 * tables[2, kind[m], c, b] * dt
        if full:
            shift = l_h_bar * eps
            mg = l_row * eps + (sampled if sampled_data else 0.0)
        else:
            shift = eps * grad_norm[m]
            mg = sampled if sampled_data else 0.0
        margin[m] = mg if np.isfinite(mg) else 0.0
        h_bar_hat[m] = h_bar[m] + (shift if np.isfinite(shift) else 0.0)
        rhs[m] = -lf[m] - push[m] - margin[m]
    return rhs, h_bar_hat, certified, s, margin
