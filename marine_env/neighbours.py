"""Candidate pairs from a spatial index (scipy's cKDTree): the pairs of agents within a radius.

Both the env's true-state pair report and the shield's decentralized mode limit the pairwise
barriers to the pairs that can matter within a step; each derives its own radius (a bound, not a
magic number) and asks this module for the pairs inside it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def candidate_pairs(positions: np.ndarray, radius: float) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, with ``|p_i - p_j| <= radius``, as an (P, 2) int64 array in
    lexicographic order (the order of ``marine_env.safety.BarrierLayout``'s full pair list)."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions: expected an (N, 2) array, got shape {positions.shape}")
    if not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"radius={radius!r}: expected a finite value >= 0")
    if len(positions) < 2:
        return np.empty((0, 2), dtype=np.int64)
    pairs = cKDTree(positions).query_pairs(float(radius), output_type="ndarray")
    pairs = np.sort(pairs.astype(np.int64), axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]
