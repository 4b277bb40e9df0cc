"""Robust fixed-time CLF rows (paper eq. C2), one per agent."""

from __future__ import annotations

import numpy as np
from numba import njit

from shields.rd2 import ClfTerms


def clf_rows(terms: ClfTerms, goal_level: float, eps: float, alpha: float, g1: float,
             g2: float) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand side and ``V_hat`` of every agent's robust FxT-CLF row (eq. C2):

        L_f V + L_g V tau + gamma |dV/dp| <= delta_1 V_hat - alpha_1 max(0, V_hat)^gamma_1
                                                          - alpha_2 max(0, V_hat)^gamma_2

    with ``V_hat = V - goal_level + eps |dV/dX|`` (the goal set shrunk by the estimation error).
    """
    return _clf_rows(terms.v, terms.lf_v, terms.push_v, terms.grad_norm, goal_level, eps, alpha,
                     g1, g2)


@njit(cache=True)
def _clf_rows(v, lf, push, grad_norm, goal_level, eps, alpha, g1, g2):
    n = v.shape[0]
    rhs, v_hat = np.empty(n), np.empty(n)
    for i in range(n):
        v_hat[i] = v[i] - goal_level + eps * grad_norm[i]
        pos = max(v_hat[i], 0.0)
        rhs[i] = -lf[i] - push[i] - alpha * pos**g1 - alpha * pos**g2
    return rhs, v_hat
