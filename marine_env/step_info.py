"""The per-agent ``info`` of one env step, from the step's true-state summary: every barrier's
worst (largest) value over the step's RK4 sub-steps, on the true state, not the estimate."""

from __future__ import annotations

import numpy as np

from marine_env.rewards import TERMS


def step_infos(agents, t: float, rows, pair_max: np.ndarray, view_max: np.ndarray,
               value: np.ndarray, nearest: np.ndarray, goal_time: np.ndarray,
               n_clipped: np.ndarray, terms: np.ndarray, view: np.ndarray) -> dict:
    """``info[agent]``: ``rows`` the agent's ``h_ij`` entries, ``view`` (N, 3) its ``h_R,
    h_phi, h_c``, ``value`` its ``V``, ``terms`` (N, len(TERMS)) its reward terms."""
    cols = zip(pair_max.tolist(), view_max.tolist(), value.tolist(), nearest.tolist(),
               goal_time.tolist(), n_clipped.tolist(), terms.tolist(), view.tolist())
    infos = {}
    for agent, h_ij, (p_max, v_max, v_i, near, goal_t, clip, term, (h_r, h_phi, h_c)) in zip(
            agents, rows, cols):
        infos[agent] = {
            "t": t, "h_ij": h_ij, "h_ij_max": p_max, "h_R": h_r, "h_phi": h_phi,
            "h_c": h_c,
            "h_max": max(p_max, v_max), "V": v_i, "collision": p_max > 0.0,
            "fov_violation": v_max > 0.0, "nearest_distance": near,
            "goal_reached": goal_t == goal_t, "goal_time": None if goal_t != goal_t else goal_t,
            "action_clipped": clip, "reward_terms": dict(zip(TERMS, term)),
        }
    return infos
