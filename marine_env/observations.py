"""Per-agent observation vectors, computed for all agents at once from the estimate ``x_hat``.

Layout (float32), ``K`` = ``n_neighbors``:

| slice | content |
|---|---|
| 0:2 | goal in the body frame (m) |
| 2:4 | sin psi, cos psi |
| 4:7 | body velocities u, v (m/s), r (rad/s) |
| 7:9 | point of interest: range (m), bearing from the heading (rad, wrapped) |
| 9:9+4K | K nearest neighbours: relative position, relative velocity, body frame, zero-padded |
| -1 | remaining time to T_bar, as a fraction of T_bar (negative once past it) |
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

#: From this N on the K nearest neighbours come from scipy's cKDTree (O(N log N)) instead of a
#: sort of all distances per agent (O(N^2 log N), faster for small N; measured crossover).
TREE_MIN_N = 64
_NONE = np.empty((0, 0), dtype=np.int64)


def observation_size(n_neighbors: int) -> int:
    return 10 + 4 * n_neighbors


def observations(x_hat: np.ndarray, goals: np.ndarray, poi: np.ndarray, n_neighbors: int,
                 time_left: float) -> np.ndarray:
    """Stacked observations (N, size) as float32."""
    x_hat = np.ascontiguousarray(x_hat, dtype=np.float64)
    near = _NONE
    if len(x_hat) >= max(TREE_MIN_N, n_neighbors + 1) and n_neighbors > 0:
        near = nearest_neighbours(x_hat[:, :2], n_neighbors)
    return _observations(x_hat, goals, poi, n_neighbors, float(time_left), near)


def nearest_neighbours(positions: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` nearest other agents of each agent, nearest first (N, k), ``k < N``."""
    n = len(positions)
    _, idx = cKDTree(positions).query(positions, k=k + 1)
    others = idx != np.arange(n)[:, None]  # self is usually first; coincident agents may swap
    order = np.argsort(~others, axis=1, kind="stable")
    return np.ascontiguousarray(np.take_along_axis(idx, order, axis=1)[:, :k])


@njit(cache=True)
def _observations(x_hat, goals, poi, n_neighbors, time_left, near):
    n = x_hat.shape[0]
    out = np.zeros((n, 10 + 4 * n_neighbors), dtype=np.float32)
    k = min(n_neighbors, n - 1)
    cos, sin = np.cos(x_hat[:, 2]), np.sin(x_hat[:, 2])
    vx = x_hat[:, 3] * cos - x_hat[:, 4] * sin  # world-frame velocities
    vy = x_hat[:, 3] * sin + x_hat[:, 4] * cos
    dist = np.empty(n)
    for i in range(n):
        c, s = cos[i], sin[i]
        gx, gy = goals[i, 0] - x_hat[i, 0], goals[i, 1] - x_hat[i, 1]
        out[i, 0], out[i, 1] = c * gx + s * gy, -s * gx + c * gy
        out[i, 2], out[i, 3] = s, c
        out[i, 4], out[i, 5], out[i, 6] = x_hat[i, 3], x_hat[i, 4], x_hat[i, 5]
        px, py = poi[i, 0] - x_hat[i, 0], poi[i, 1] - x_hat[i, 1]
        out[i, 7] = np.sqrt(px * px + py * py)
        out[i, 8] = np.pi - np.mod(np.pi - (np.arctan2(py, px) - x_hat[i, 2]), 2.0 * np.pi)
        if k > 0:
            if near.shape[0] > 0:
                order = near[i]
            else:
                for j in range(n):
                    dx, dy = x_hat[j, 0] - x_hat[i, 0], x_hat[j, 1] - x_hat[i, 1]
                    dist[j] = np.inf if j == i else dx * dx + dy * dy
                order = np.argsort(dist, kind="mergesort")
            for m in range(k):
                j = order[m]
                dx, dy = x_hat[j, 0] - x_hat[i, 0], x_hat[j, 1] - x_hat[i, 1]
                wx, wy = vx[j] - vx[i], vy[j] - vy[i]
                base = 9 + 4 * m
                out[i, base], out[i, base + 1] = c * dx + s * dy, -s * dx + c * dy
                out[i, base + 2], out[i, base + 3] = c * wx + s * wy, -s * wx + c * wy
        out[i, 9 + 4 * n_neighbors] = time_left
    return out
