"""Dense reward of the go-to-goal-safely task; every term is reported in ``info``."""

from __future__ import annotations

import numpy as np
from numba import njit

from marine_env.config import RewardConfig

#: Names of the columns of :func:`reward_terms`, the last one their sum.
TERMS = ("progress", "arrival", "violation", "effort", "total")


def reward_terms(cfg: RewardConfig, dist_prev: np.ndarray, dist: np.ndarray,
                 arrived_now: np.ndarray, unsafe: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Per-agent reward terms (N, 5) in the order of :data:`TERMS`:
    ``progress * (d_prev - d)``, ``arrival`` once, ``-violation`` if unsafe during the step,
    ``-effort * |a|^2``, and their sum."""
    return _terms(np.array([cfg.progress, cfg.arrival, cfg.violation, cfg.effort]), dist_prev,
                  dist, arrived_now, unsafe, actions)


@njit(cache=True)
def _terms(weights, dist_prev, dist, arrived_now, unsafe, actions):
    n = dist.shape[0]
    out = np.empty((n, 5))
    for i in range(n):
        out[i, 0] = weights[0] * (dist_prev[i] - dist[i])
        out[i, 1] = weights[1] * arrived_now[i]
        out[i, 2] = -weights[2] * unsafe[i]
        out[i, 3] = -weights[3] * (actions[i, 0] ** 2 + actions[i, 1] ** 2)
        out[i, 4] = out[i, 0] + out[i, 1] + out[i, 2] + out[i, 3]
    return out
