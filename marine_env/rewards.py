"""Dense reward of the go-to-goal-safely task; every term is reported in ``info``."""

from __future__ import annotations

import numpy as np

from marine_env.config import RewardConfig


def reward_terms(cfg: RewardConfig, dist_prev: np.ndarray, dist: np.ndarray,
                 arrived_now: np.ndarray, unsafe: np.ndarray, actions: np.ndarray) -> dict:
    """Per-agent reward terms (each (N,)) and their sum under ``"total"``."""
    terms = {
        "progress": cfg.progress * (dist_prev - dist),
        "arrival": cfg.arrival * arrived_now,
        "violation": -cfg.violation * unsafe,
        "effort": -cfg.effort * np.einsum("na,na->n", actions, actions),
    }
    terms["total"] = terms["progress"] + terms["arrival"] + terms["violation"] + terms["effort"]
    return terms
