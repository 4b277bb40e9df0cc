"""Robust fixed-time CLF rows (paper eq. C2), one per agent: the paper's continuous-time row and
a sampled-data row that holds the input over a horizon ``H``.

The paper's row (``clf_row="paper"``) is linear in ``tau``::

    L_f V + L_g V tau + gamma |dV/dp| <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1
                                                      - alpha_2 max(0, V_hat)^gamma_2     (C2)

with ``V_hat = V - goal_level + eps |dV/dX|``. It is exact only as the hold time goes to zero.
``V`` holds ``1/2 (u - u_d)^2 + 1/2 (r - r_d)^2`` (``marine_env.safety.clf_geometry``), so the true
change of ``V`` over a held step is quadratic in ``tau``; where the row needs its slack (under a
current the robust term ``gamma |dV/dp|`` exceeds ``-L_f V`` near the goal), the QP's multiplier
drives ``tau`` to the box along ``-sign(L_g V)`` however small ``L_g V`` is, a full step overshoots
``u_d``, ``L_g V`` changes sign, and the next step saturates the other way: a period-2 limit cycle
that raises ``V`` while the row predicts a decrease (README, issue 7). The paper's Lemma 1
(FxTS, "under a continuous control input") does not cover that input.

The sampled row (``clf_row="sampled"``) asks eq. C2's decrease of ``V`` over a horizon ``H``
with ``tau`` held, ``V(t + H) - V(t) <= H (delta_1 V_hat - ...)``, to second order in ``H``
in every term that depends on ``tau`` (``V_ddot``, ``shields.rd2.clf_terms``)::

    L_f V + gamma |dV/dp| + (L_g V + H/2 lg2_V) tau + H/2 |g tau|^2
        <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1 - alpha_2 max(0, V_hat)^gamma_2

(``|g tau|^2 = (tau_u / m11)^2 + (tau_r / m33)^2``: the Hessian of ``V`` in ``(u, r)`` is the
identity; the ``tau``-free part of ``V_ddot`` is left out: it shifts the row's level, not its
dependence on ``tau``). Its best response is the one-horizon deadbeat of the velocity errors
(``u -> u_d`` over ``H``), never an overshoot, and continuous in the state; ``lg2_V`` holds what
one more unit of thrust buys through the motion it causes over ``H`` (``-rho`` along the goal
bearing, against ``u_d`` falling as the vessel closes in), which moves the balance point of a
vessel held off its goal by a current ``w`` from ``c1 rho = w`` to ``(c1 + H/2) rho ~ w``.
``H = dt`` is the sampled-data condition of the held step; a longer horizon also keeps the
estimation error's jitter of ``dV/dnu`` (up to ``eps``) from being amplified by
``m / (H tau_max)``.

In the QP each ``H/2 (tau_c / m_c)^2`` is the epigraph variable ``t_c`` of tangent cuts at fixed
points of the normalized input and at the deadbeat point; the row adds the largest gap between
the parabola and its cuts (``q spacing^2 / 8``), so the linear row implies the quadratic one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from shields.rd2 import ClfTerms

CLF_ROWS = ("paper", "sampled")


@dataclass(frozen=True)
class ClfRows:
    """The CLF rows of one step. ``curvature``/``points`` are ``None`` for the paper's row."""

    lg: np.ndarray  # (N, 2) coefficient of tau (physical units) in the row
    rhs: np.ndarray  # (N,)
    v_hat: np.ndarray  # (N,)
    curvature: np.ndarray | None = None  # (N, 2) q_c = H (tau_max_c / m_c)^2, normalized input
    points: np.ndarray | None = None  # (N, 2, C) tangent points of t_c >= q_c a_c^2 / 2


def clf_rows(terms: ClfTerms, goal_level: float, eps: float, alpha: float, g1: float,
             g2: float) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand side and ``V_hat`` of every agent's robust FxT-CLF row (eq. C2):

        L_f V + L_g V tau + gamma |dV/dp| <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1
                                                          - alpha_2 max(0, V_hat)^gamma_2

    with ``V_hat = V - goal_level + eps |dV/dX|`` (the goal set shrunk by the estimation error).
    """
    return _clf_rows(terms.v, terms.lf_v, terms.push_v, terms.grad_norm, goal_level, eps, alpha,
                     g1, g2)


def fixed_time_clf_rows(terms: ClfTerms, goal_level: float, eps: float, alpha: float, g1: float,
                        g2: float, kind: str = "paper", horizon: float = 0.0,
                        tau_max: np.ndarray | None = None, input_gain: np.ndarray | None = None,
                        n_grid: int = 5) -> ClfRows:
    """The CLF rows of ``kind`` (module docstring). ``input_gain`` is ``(1/m11, 1/m33)``."""
    rhs, v_hat = clf_rows(terms, goal_level, eps, alpha, g1, g2)
    if kind == "paper":
        return ClfRows(terms.lg_v, rhs, v_hat)
    if kind != "sampled":
        raise ValueError(f"clf_row={kind!r}: expected one of {CLF_ROWS}")
    lg, rhs, q, points = _sampled(terms.lg_v, terms.lg2_v, rhs, float(horizon),
                                  np.asarray(tau_max, dtype=np.float64),
                                  np.asarray(input_gain, dtype=np.float64),
                                  np.linspace(-1.0, 1.0, n_grid))
    return ClfRows(lg, rhs, v_hat, q, points)


@njit(cache=True)
def _clf_rows(v, lf, push, grad_norm, goal_level, eps, alpha, g1, g2):
    n = v.shape[0]
    rhs, v_hat = np.empty(n), np.empty(n)
    for i in range(n):
        v_hat[i] = v[i] - goal_level + eps * grad_norm[i]
        pos = max(v_hat[i], 0.0)
        rhs[i] = -lf[i] - push[i] - alpha * pos**g1 - alpha * pos**g2
    return rhs, v_hat


@njit(cache=True)
def _sampled(lg_v, lg2_v, rhs, horizon, tau_max, gain, grid):
    """Coefficients of the sampled row: linear ``L_g V + H/2 lg2_V``, right-hand side less the
    cuts' gap, curvature ``q`` (normalized input) and sorted tangent points (grid + deadbeat)."""
    n, m = lg_v.shape[0], grid.shape[0]
    lg, out = np.empty((n, 2)), rhs.copy()
    q, points = np.empty((n, 2)), np.empty((n, 2, m + 1))
    for i in range(n):
        for c in range(2):
            lg[i, c] = lg_v[i, c] + 0.5 * horizon * lg2_v[i, c]
            q[i, c] = horizon * (tau_max[c] * gain[c]) ** 2
            deadbeat = -lg[i, c] * tau_max[c] / q[i, c]
            pts = np.sort(np.append(grid, min(max(deadbeat, -1.0), 1.0)))
            points[i, c] = pts
            gap = 0.0
            for j in range(m):
                gap = max(gap, pts[j + 1] - pts[j])
            out[i] -= q[i, c] * gap * gap / 8.0
    return lg, out, q, points


def predicted_rate(terms: ClfTerms, tau: np.ndarray, horizon: float,
                   input_gain: np.ndarray) -> np.ndarray:
    """The sampled row's ``(V(t + H) - V(t)) / H`` for ``tau`` (N, 2), without the current and the
    ``tau``-free part of ``V_ddot`` (diagonostics, tests)."""
    lg = terms.lg_v + 0.5 * horizon * terms.lg2_v
    return terms.lf_v + np.sum(lg * tau, axis=1) + 0.5 * horizon * np.sum((tau * input_gain) ** 2,
                                                                           axis=1)
