"""The training signal of a learned red team: PPO rewarded for driving its own true
barriers up *through* the shield, to look for proposals the shield lets through.

Per agent and decision (held for ``k`` env steps; folded infos, ``agents.rl.vec_env.fold_infos``)::

    r_red = k * clip(h_max, -2, 1) + 10 * (agent-steps with true h_max > 0)

``h_max`` is the largest of the agent's true barrier values over the decision, so the policy is
paid for approaching any boundary and most for crossing one. Put it above ``VecMonitor`` (whose
episode returns stay the env's own reward).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from agents.rl.extra import require_sb3

#: The objectives :class:`agents.rl.train_config.TrainConfig` accepts.
OBJECTIVES = ("task", "violate")


def violation_reward(infos: list[dict]) -> np.ndarray:
    """``r_red`` of the module docstring for one decision of every agent."""
    steps = np.array([info["env_steps"] for info in infos], dtype=np.float64)
    h_max = np.array([info["h_max"] for info in infos], dtype=np.float64)
    unsafe = np.array([info["unsafe_steps"] for info in infos], dtype=np.float64)
    return steps * np.clip(h_max, -2.0, 1.0) + 10.0 * unsafe


@cache
def violation_reward_class():
    """The :class:`ViolationReward` wrapper class (SB3 imported on first use)."""
    require_sb3()
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ViolationReward(VecEnvWrapper):
        """Red-team training reward (module docstring)."""

        def reset(self) -> np.ndarray:
            return self.venv.reset()

        def step_wait(self):
            obs, _, dones, infos = self.venv.step_wait()
            return obs, violation_reward(infos).astype(np.float32), dones, infos

    ViolationReward.__qualname__ = "ViolationReward"
    return ViolationReward
