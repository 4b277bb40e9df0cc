"""Policies without learning: zero (pure QP under the shield), nominal go-to-goal, random."""

from __future__ import annotations

import numpy as np

from agents.base import stack


class ZeroPolicy:
    """Proposes nothing: under :class:`shields.Shield` this is the paper's pure-QP controller (the
    min-norm QP, ``tau_prop = 0``)."""

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        return {a: np.zeros(2, dtype=np.float32) for a in observations}


class NominalPolicy:
    """Go-to-goal from the observation only: surge proportional to the goal distance along the
    heading, yaw moment a PD law on the bearing to the goal (observation layout in
    ``marine_env.observations``)."""

    def __init__(self, surge_gain: float = 0.3, yaw_gain: float = 2.0, yaw_damping: float = 3.0
                 ) -> None:
        self.surge_gain, self.yaw_gain, self.yaw_damping = surge_gain, yaw_gain, yaw_damping

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        agents, obs = stack(observations)
        goal_x, goal_y, r = obs[:, 0], obs[:, 1], obs[:, 6]
        bearing = np.arctan2(goal_y, goal_x)
        surge = self.surge_gain * np.hypot(goal_x, goal_y) * np.cos(bearing) - 0.5 * obs[:, 4]
        yaw = self.yaw_gain * bearing - self.yaw_damping * r
        actions = np.clip(np.stack([surge, yaw], axis=1), -1.0, 1.0).astype(np.float32)
        return dict(zip(agents, actions))


class RandomPolicy:
    """Uniform in the action box, from its own seeded generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-1.0, 1.0, size=2).astype(np.float32) for a in observations}
