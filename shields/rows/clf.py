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
that raises ``V`` while the row predicts a decrease. The paper's Lemma 1
(FxTS, "under a continuous control input") does not cover that input.

The sampled row (``clf_row="sampled"``) asks eq. C2's decrease of ``V`` over a horizon ``H``
with ``tau`` held, ``V(t + H) - V(t) <= H (delta_1 V_hat - ...)``, in every term that depends on
``tau``. The surge and yaw-rate errors ``e_c = dV/dnu_c`` (``c = u, r``; ``V`` is quadratic in
them with unit Hessian) are propagated exactly under the locally linear drift ``f_c`` with
damping ``lambda_c = -df_c/dnu_c``: ``dnu_c = phi_c (f_c + g_c tau_c)``,
``phi_c = (1 - exp(-lambda_c H)) / lambda_c``, so ``1/2 e_c^2`` changes by
``e_c dnu_c + 1/2 dnu_c^2``; every other ``tau`` term of ``V_ddot`` (the motion the thrust causes
over ``H``: ``rest_c``, ``lg2_V`` of ``shields.rows.rd2.clf_terms`` less its own-velocity part) acts
through that same damped change of ``nu_c``, ``phi_c(t) g_c tau_c`` at time ``t``, so over ``H``
it adds ``rest_c tau_c int_0^H phi_c(t) dt / H = rest_c tau_c psi_c``,
``psi_c = (H - phi_c) / (lambda_c H)``::

    L_f V + gamma |dV/dp| + sum_c [(phi_c/H) e_c g_c + (phi_c^2/H) f_c g_c + psi_c rest_c] tau_c
        + sum_c phi_c^2 / (2 H) (g_c tau_c)^2
        <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1 - alpha_2 max(0, V_hat)^gamma_2

(the ``tau``-free part of the change is left as in eq. C2: it shifts the row's level, not its
dependence on ``tau``; for ``lambda_c H -> 0``, ``psi_c -> H/2`` and this is the second-order
Taylor expansion ``(L_g V + H/2 lg2_V) tau + H/2 |g tau|^2``; the undamped ``H/2`` overstates
the rest 3-4 times at ``H = 4 s``). Its best
response is the one-horizon deadbeat of the velocity errors (``u -> u_d`` over ``H``), never an
overshoot, and continuous in the state; the ``rest`` terms hold what thrust buys through the
motion it causes (``-rho`` along the goal bearing, against ``u_d`` falling as the vessel closes
in). ``H = dt`` is the held step itself;
a longer horizon keeps the estimation error's jitter of ``e_c`` (up to ``eps``) from being
amplified by ``H / (phi_c^2 g_c tau_max_c)``, the deadbeat gain.

In the QP each ``H/2 (tau_c / m_c)^2`` is the epigraph variable ``t_c`` of tangent cuts at fixed
points of the normalized input and at the deadbeat point; the row adds the largest gap between
the parabola and its cuts (``q spacing^2 / 8``), so the linear row implies the quadratic one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from shields.rows.rd2 import ClfTerms

CLF_ROWS = ("paper", "sampled")


@dataclass(slots=True)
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
    """The CLF rows of ``kind`` (module docstring) from the CLF's terms; ``input_gain`` is
    ``(1/m11, 1/m33)``. (The filter's compiled rows stage, ``shields.rows.stage``, computes the
    same rows from its packed terms.)"""
    rhs, v_hat = clf_rows(terms, goal_level, eps, alpha, g1, g2)
    if kind == "paper":
        return ClfRows(terms.lg_v, rhs, v_hat)
    if kind != "sampled":
        raise ValueError(f"clf_row={kind!r}: expected one of {CLF_ROWS}")
    lg, rhs, q, points = _sampled(terms.lg_v, terms.lg2_v, terms.drift_nu, terms.damping_nu,
                                  rhs, *sampled_constants(horizon, tau_max, input_gain, n_grid))
    return ClfRows(lg, rhs, v_hat, q, points)


def sampled_constants(horizon: float, tau_max, input_gain, n_grid: int) -> tuple:
    """The step-independent arguments of :func:`_sampled` (``horizon``, ``tau_max``,
    ``input_gain``, the tangent grid on [-1, 1]); the rows stage holds them
    (``shields.rows.stage.RowsStage``)."""
    return (float(horizon), np.asarray(tau_max, dtype=np.float64),
            np.asarray(input_gain, dtype=np.float64), np.linspace(-1.0, 1.0, n_grid))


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
def _sampled(lg_v, lg2_v, drift_nu, damping, rhs, horizon, tau_max, gain, grid):
    """Coefficients of the sampled row (module docstring): linear (physical units), right-hand
    side less the cuts' gap, curvature ``q_c = phi_c^2 / H (g_c tau_max_c)^2`` of the normalized
    input and the sorted tangent points (grid + deadbeat)."""
    n, m = lg_v.shape[0], grid.shape[0]
    lg, out = np.empty((n, 2)), rhs.copy()
    q, points = np.empty((n, 2)), np.empty((n, 2, m + 1))
    for i in range(n):
        for c in range(2):
            lam, f, g = max(damping[i, c], 0.0), drift_nu[i, c], gain[c]
            phi = horizon if lam * horizon < 1e-9 else -np.expm1(-lam * horizon) / lam
            own = (2.0 * f - (lg_v[i, c] / g) * lam) * g  # the own-velocity part of lg2_V
            # the rest acts through nu_c's change phi_c(t) g tau_c: its mean over H
            rest = 0.5 * horizon if lam * horizon < 1e-6 else (horizon - phi) / (lam * horizon)
            lg[i, c] = (phi / horizon * lg_v[i, c] + phi * phi / horizon * f * g
                        + rest * (lg2_v[i, c] - own))
            q[i, c] = phi * phi / horizon * (tau_max[c] * g) ** 2
            deadbeat = -lg[i, c] * tau_max[c] / q[i, c]
            pts = np.sort(np.append(grid, min(max(deadbeat, -1.0), 1.0)))
            points[i, c] = pts
            gap = 0.0
            for j in range(m):
                gap = max(gap, pts[j + 1] - pts[j])
            out[i] -= q[i, c] * gap * gap / 8.0
    return lg, out, q, points


def row_value(rows: ClfRows, terms: ClfTerms, action: np.ndarray,
              tau_max: np.ndarray) -> np.ndarray:
    """Left-hand side of each agent's CLF row for the normalized ``action`` (N, 2), without the
    slack and with the current's worst case: ``L_f V + gamma |dV/dp| + lg tau`` plus, for the
    sampled row, the exact ``1/2 sum_c q_c a_c^2`` (not its cuts). Diagnostics and tests."""
    value = terms.lf_v + terms.push_v + np.sum(rows.lg * action * tau_max, axis=1)
    if rows.curvature is not None:
        value = value + 0.5 * np.sum(rows.curvature * action**2, axis=1)
    return value
