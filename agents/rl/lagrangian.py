"""PPO-Lagrangian: dual ascent on the multiplier of a safety cost (the unshielded baseline).

The constrained problem ``max J_r  s.t.  J_c <= d`` with ``J_c`` the expected cost per episode
and agent (cost 1 per agent-step with a true ``h_max > 0``) is solved by PPO on
``r - lambda c`` (:class:`agents.rl.shaping.TrainingReward`) and, after every rollout, the dual step
``lambda <- clip(lambda + lr (J_c - d), 0, lambda_max)`` with ``J_c`` the rollout's cost
per agent-episode (the cost of its agent-decisions scaled to an episode length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.rl.extra import require_sb3
from marine_env.validation import check_positive


@dataclass(frozen=True)
class LagrangianConfig:
    """Dual ascent: initial multiplier, its step size, the cost limit per agent-episode, the
    multiplier's upper bound."""

    lambda_init: float = 0.0
    lr: float = 0.05
    limit: float = 0.0
    lambda_max: float = 100.0

    def __post_init__(self) -> None:
        for name in ("lambda_init", "lr", "limit", "lambda_max"):
            object.__setattr__(self, name, check_positive(f"LagrangianConfig.{name}",
                                                          getattr(self, name), allow_zero=True))
        if self.lambda_init > self.lambda_max:
            raise ValueError(f"lagrangian.lambda_init={self.lambda_init!r} exceeds "
                             f"lambda_max={self.lambda_max!r}")


def dual_step(multiplier: float, cost: float, config: LagrangianConfig) -> float:
    """One projected dual-ascent step on ``lambda``."""
    return float(np.clip(multiplier + config.lr * (cost - config.limit), 0.0, config.lambda_max))


def lagrangian_callback(reward_env, config: LagrangianConfig, decisions_per_episode: float):
    """An SB3 callback that updates ``reward_env.cost_weight`` (the multiplier) after every
    rollout from the cost seen in it, and logs ``lagrangian/lambda`` and ``lagrangian/cost``."""
    require_sb3()
    from stable_baselines3.common.callbacks import BaseCallback

    class LagrangianCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.costs: list[float] = []
            self.history: list[dict] = []

        def _on_step(self) -> bool:
            self.costs.append(float(np.mean(reward_env.last_terms.get("cost", 0.0))))
            return True

        def _on_rollout_end(self) -> None:
            if not self.costs:
                return
            cost = float(np.mean(self.costs)) * decisions_per_episode
            reward_env.cost_weight = dual_step(reward_env.cost_weight, cost, config)
            self.history.append({"timesteps": int(self.num_timesteps), "cost": cost,
                                 "lambda": reward_env.cost_weight})
            self.logger.record("lagrangian/cost_per_episode", cost)
            self.logger.record("lagrangian/lambda", reward_env.cost_weight)
            self.costs = []

    return LagrangianCallback()
