"""The one interface of everything that proposes an action."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Policy(Protocol):
    """``predict(observations, env) -> {agent: action}``, actions normalized to [-1, 1]^2."""

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]: ...


def stack(observations: dict) -> tuple[list[str], np.ndarray]:
    """Agents and their observations as one (N, obs) array."""
    agents = list(observations)
    return agents, np.stack([observations[a] for a in agents])
