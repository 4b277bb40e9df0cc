"""SB3 callbacks of the training route: true-state safety and reach per rollout, held-out
evaluation on fixed seeds, a tqdm bar. Built on first use (SB3 is an optional dependency)."""

from __future__ import annotations

import time
from functools import cache

import numpy as np

from agents.rl.extra import require_sb3
from shields.report import SAFETY_STATUSES


@cache
def callback_classes():
    """``(SafetyLogger, TqdmProgress)``."""
    require_sb3()
    from stable_baselines3.common.callbacks import BaseCallback

    class SafetyLogger(BaseCallback):
        """Per rollout, from the folded infos of :class:`agents.rl.batch_vec_env.BatchVecEnv` (true
        state): agent-steps with ``h_max > 0`` (``safety/unsafe_agent_steps`` and its running
        total ``safety/cum_unsafe_agent_steps``), the fraction of agent-steps under a shield
        fallback, the mean intervention ``|a_applied - a_proposed|``, and over the episodes
        that ended in it the goal reach within T_bar (per agent, and all agents in), the env's
        own return per agent (``VecMonitor``), and behind a shield the share of agent-steps in
        each safety status (``safety/certified`` ... ``safety/braking``,
        ``shields.report.SAFETY_STATUSES``). ``history`` keeps one record per rollout, with
        ``cpu_s``, this process's CPU time since training started (learning curves per
        CPU-second)."""

        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.history: list[dict] = []
            self.sim_steps = 0  # simulated agent-steps (env steps x agents)
            self.cum_unsafe = 0
            self.cum_fallback = 0
            self.episodes = 0
            self._cpu0 = time.process_time()
            self._new()

        def _on_training_start(self) -> None:
            self._cpu0 = time.process_time()

        def _new(self) -> None:
            self._unsafe = self._fallback = self._steps = 0
            self._safety = np.zeros(len(SAFETY_STATUSES), dtype=np.int64)
            self._intervention = 0.0
            self._reach: list[float] = []
            self._all_in: list[float] = []
            self._returns: list[float] = []

        def _on_step(self) -> bool:
            infos = self.locals["infos"]
            for info in infos:
                self._unsafe += info["unsafe_steps"]
                self._fallback += info["fallback_steps"]
                self._steps += info["env_steps"]
                self._intervention += info["intervention_sum"]
                if "safety_steps" in info:
                    self._safety += info["safety_steps"]
            if np.any(self.locals["dones"]):
                success = [bool(info.get("is_success", False)) for info in infos]
                self._reach.append(float(np.mean(success)))
                self._all_in.append(float(all(success)))
                self._returns += [info["episode"]["r"] for info in infos if "episode" in info]
                self.episodes += 1
            return True

        def _on_rollout_end(self) -> None:
            self.sim_steps += self._steps
            self.cum_unsafe += self._unsafe
            self.cum_fallback += self._fallback
            steps = max(self._steps, 1)
            record = {
                "timesteps": int(self.num_timesteps), "sim_agent_steps": self.sim_steps,
                "cpu_s": time.process_time() - self._cpu0,
                "episodes": self.episodes, "unsafe_agent_steps": self._unsafe,
                "cum_unsafe_agent_steps": self.cum_unsafe, "fallback_frac": self._fallback / steps,
                "cum_fallback_steps": self.cum_fallback,
                "intervention_mean": self._intervention / steps,
                "reach": float(np.mean(self._reach)) if self._reach else None,
                "all_in": float(np.mean(self._all_in)) if self._all_in else None,
                "env_return": float(np.mean(self._returns)) if self._returns else None,
                "safety_shares": (dict(zip(SAFETY_STATUSES, (self._safety / total).tolist()))
                                  if (total := self._safety.sum()) else None),
            }
            self.history.append(record)
            for key in ("sim_agent_steps", "unsafe_agent_steps", "cum_unsafe_agent_steps",
                        "fallback_frac", "intervention_mean"):
                self.logger.record(f"safety/{key}", record[key])
            for key in ("reach", "all_in", "env_return"):
                if record[key] is not None:
                    self.logger.record(f"rollout/{key}", record[key])
            for status, share in (record["safety_shares"] or {}).items():
                self.logger.record(f"safety/{status}", share)
            self._new()

    class TqdmProgress(BaseCallback):
        """A plain tqdm bar (SB3's own needs ``rich``) over the simulated agent-steps of the
        budget (``sim_steps``, as ``--sim-steps`` counts them: env steps x agents, summed
        from the folded infos), closed when the budget is spent (PPO ends its last rollout
        past it)."""

        def __init__(self, sim_steps: int, label: str = "train") -> None:
            super().__init__(verbose=0)
            self.sim_steps, self.label, self.bar = sim_steps, label, None

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.sim_steps, desc=self.label, unit="agent-step",
                            unit_scale=True, mininterval=2.0, dynamic_ncols=True)

        def _on_step(self) -> bool:
            if self.bar is not None:
                steps = sum(info["env_steps"] for info in self.locals["infos"])
                if self.bar.n + steps < self.bar.total:
                    self.bar.update(steps)
                else:  # the budget is spent: the 100% line once, not redrawn by later logs
                    self.bar.n = self.bar.total
                    self._on_training_end()
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()
                self.bar = None

    return SafetyLogger, TqdmProgress
