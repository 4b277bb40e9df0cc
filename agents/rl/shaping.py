"""The training signal: the env's reward plus potential-based shaping, an intervention penalty
and a safety cost, as an SB3 ``VecEnvWrapper`` over :class:`agents.rl.vec_env.MarineVecEnv`.

Put it above ``VecMonitor``: the monitor's episode returns (SB3's ``rollout/ep_rew_mean``) stay
the env's own reward, unchanged; only what PPO learns from is shaped.

Per agent and decision ``s -> s'`` (held for ``n`` env steps)::

    r_train = r_env + gamma Phi(s') - Phi(s) - w_I * sum |a_applied - a_proposed| - lambda * c
    Phi = -w_V sqrt(2 V) - w_G log(1 + V / V_goal),   c = agent-steps with true h_max > 0

``Phi`` is the paper's goal CLF ``V`` (true state, as the env's reward) turned into a distance-like
potential, plus optionally a log term that is steep only near the goal set ``{V <= V_goal}``
(where ``sqrt(2V)`` pays little for the last few decimetres and the right heading);
``gamma`` is PPO's discount per decision, so the shaping is potential-based and keeps the optimal
policy (Ng, Harada & Russell 1999). ``lambda`` is set from outside (the Lagrange
multiplier of :mod:`agents.rl.lagrangian`; 0 otherwise). The terms of the last step are kept in
``last_terms`` for loggers.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from agents.rl.extra import require_sb3


def potential(value, shaping: float = 1.0, goal_shaping: float = 0.0,
              goal_level: float = 0.1) -> np.ndarray:
    """``Phi = -w_V sqrt(2 V) - w_G log(1 + V / V_goal)`` (``sqrt(2V) >= rho``: distance-like)."""
    value = np.maximum(np.asarray(value, dtype=np.float64), 0.0)
    phi = -shaping * np.sqrt(2.0 * value)
    if goal_shaping:
        phi -= goal_shaping * np.log1p(value / goal_level)
    return phi


@cache
def training_reward_class():
    """The :class:`TrainingReward` wrapper class (SB3 imported on first use)."""
    require_sb3()
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TrainingReward(VecEnvWrapper):
        """Shaped training reward (module docstring); ``cost_weight`` is ``lambda``."""

        def __init__(self, venv, gamma: float, shaping: float = 1.0, intervention: float = 0.0,
                     cost_weight: float = 0.0, goal_shaping: float = 0.0,
                     goal_level: float = 0.1) -> None:
            for name, value in (("shaping", shaping), ("intervention", intervention),
                                ("cost_weight", cost_weight), ("goal_shaping", goal_shaping)):
                if not np.isfinite(value) or value < 0:
                    raise ValueError(f"{name}={value!r}: expected a finite number >= 0")
            if not 0.0 < gamma <= 1.0:
                raise ValueError(f"gamma={gamma!r}: expected a number in (0, 1]")
            super().__init__(venv)
            self.gamma, self.shaping, self.intervention = gamma, shaping, intervention
            self.cost_weight = cost_weight
            self.weights = (shaping, goal_shaping, goal_level)
            self._phi: np.ndarray | None = None
            self.last_terms: dict[str, np.ndarray] = {}

        def _start_potential(self) -> np.ndarray:
            infos = self.venv.unwrapped.reset_infos
            return potential([info["V"] for info in infos], *self.weights)

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            self._phi = self._start_potential()
            return obs

        def step_wait(self):
            obs, reward, dones, infos = self.venv.step_wait()
            phi_next = potential([info["V"] for info in infos], *self.weights)
            shaping = self.gamma * phi_next - self._phi
            penalty = self.intervention * np.array([i["intervention_sum"] for i in infos])
            cost = np.array([i["unsafe_steps"] for i in infos], dtype=np.float64)
            train = reward + shaping - penalty - self.cost_weight * cost
            self.last_terms = {"shaping": shaping, "intervention": -penalty, "cost": cost}
            for i in np.flatnonzero(dones):  # auto-reset: the next decision starts anew
                phi_next[i] = potential(infos[i]["next_V"], *self.weights)
            self._phi = phi_next
            return obs, train.astype(np.float32), dones, infos

    TrainingReward.__qualname__ = "TrainingReward"
    return TrainingReward
