"""Shared helpers for the marine_env tests."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # no display in tests; rgb_array rendering only

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def ball_samples(states: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    """A point of each agent's eps-ball (6-D), on its surface half of the time."""
    direction = rng.standard_normal(states.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = eps * np.where(rng.uniform(size=(len(states), 1)) < 0.5, 1.0,
                            rng.uniform(size=(len(states), 1)) ** (1 / 6))
    return states + radius * direction
