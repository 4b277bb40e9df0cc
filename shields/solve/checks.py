"""The checks of an assembled QP (``shields.solve.qp``) and its dense form: every entry finite,
an answer's largest row or bound violation (the residual the solver's answer is accepted on,
``shields.solve.solver``), and the dense matrix and bounds daqp takes
(``shields.solve.sessions``), all compiled."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["DAQP_INF", "check", "dense_data", "finite", "finite4", "residual"]


@njit(cache=True)
def finite(array) -> bool:
    for value in array:
        if not np.isfinite(value):
            return False
    return True


@njit(cache=True)
def finite4(a, b, c, d) -> bool:
    """Every entry of the four arrays finite (one dispatch)."""
    return finite(a) and finite(b) and finite(c) and finite(d)


#: daqp takes finite bounds: beyond this magnitude a bound is none.
DAQP_INF = 1e30


@njit(cache=True)
def dense_data(rows, cols, values, h, lb, ub, a, upper, lower):
    """The QP's dense form in place, as daqp takes it: ``a[rows, cols] = values`` (the
    pattern's other entries stay 0), ``upper = (ub, h)``, ``lower = (lb, -inf)``, clamped to
    +-``DAQP_INF``."""
    for m in range(values.shape[0]):
        a[rows[m], cols[m]] = values[m]
    n = lb.shape[0]
    for i in range(n):
        upper[i] = min(ub[i], DAQP_INF)
        lower[i] = max(lb[i], -DAQP_INF)
    for r in range(h.shape[0]):
        upper[n + r] = min(h[r], DAQP_INF)
        lower[n + r] = -DAQP_INF


@njit(cache=True)
def residual(rows, cols, values, h, lb, ub, z) -> float:
    gz = np.zeros(h.shape[0])
    for m in range(values.shape[0]):
        gz[rows[m]] += values[m] * z[cols[m]]
    worst = 0.0
    for r in range(h.shape[0]):
        worst = max(worst, gz[r] - h[r])
    for i in range(z.shape[0]):
        worst = max(worst, lb[i] - z[i], z[i] - ub[i])
    return worst


@njit(cache=True)
def check(rows, cols, values, h, lb, ub, z):
    scale = 0.0
    for r in range(h.shape[0]):
        scale = max(scale, abs(h[r]))
    for i in range(z.shape[0]):
        if not np.isfinite(z[i]):
            return False, np.inf, 1.0 + scale
    return True, residual(rows, cols, values, h, lb, ub, z), 1.0 + scale
