"""SB3 ``VecEnv`` over a batched env: entry ``b N + i`` is agent ``i`` of scenario ``b`` of a
:class:`marine_env.vector.MarineVectorEnv`, or of one in a :class:`shields.VectorShield` (the
shield then filters every env step of all B scenarios in one call), one shared policy over the
B x N agents. This is the training route's VecEnv (:mod:`agents.rl.training`).

It acts as :class:`agents.rl.vec_env.MarineVecEnv` does over one env, entry for entry (a test
holds the two equal): the decision held ``decision_interval`` env steps, the residual or the
velocity set-point inner loop recomputed at every env step from the current observation, the
``features`` appended, and the per-step figures folded into one info per decision (worst true
barrier, any violation, counts of violating and fallback agent-steps, the intervention, the
env's reward summed; behind a shield also ``safety_steps``, the agent's steps per safety
status of ``shields.report.SAFETY_STATUSES``).

Episodes: every scenario of a batch runs the same number of steps (marine_env truncates all
agents at ``max_time``), so the B scenarios end at the same step and the batched env resets
them within that step (Gymnasium's same-step autoreset). The decision is cut short there; each
entry's info then has ``terminal_observation`` (its last observation, with features),
``TimeLimit.truncated`` (SB3 bootstraps the value of the truncated state), ``is_success`` (goal
reached within T_bar, for SB3's ``EvalCallback``) and ``next_V`` (the next episode's start,
for the shaping of :mod:`agents.rl.shaping`).

Seeding: scenario ``b`` is seeded ``seed + b`` at the first reset (``seed()`` or the batched
env's own seed) and later resets continue each scenario's generator; with ``episode_seeds`` (B
seeds, e.g. held-out scenarios) every ``reset()`` starts those scenarios again.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from agents.rl.extra import require_sb3
from agents.rl.vec_env import (
    combine,
    decision_options,
    features_of,
    features_size,
    pending_actions,
)
from agents.simple import NominalPolicy
from marine_env.safety import clf_geometry
from marine_env.vector import MarineVectorEnv, seed_list
from shields.report import SAFETY_STATUSES


def _batched(env) -> tuple[MarineVectorEnv, bool]:
    """The batched env under ``env`` and whether ``env`` is a shield over it."""
    if isinstance(env, MarineVectorEnv):
        return env, False
    inner = getattr(env, "venv", None)
    if isinstance(inner, MarineVectorEnv) and hasattr(env, "cores"):  # shields.VectorShield
        return inner, True
    raise TypeError(f"BatchVecEnv(env={env!r}): expected a marine_env.vector_env or a "
                    "shields.VectorShield over one; one env takes agents.rl.MarineVecEnv")


class DecisionFold:
    """The per-step figures of one decision, accumulated as (B, N) arrays."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.reward = np.zeros(shape)
        self.h_max = np.full(shape, -np.inf)
        self.unsafe = np.zeros(shape, dtype=np.int64)
        self.collision = np.zeros(shape, dtype=bool)
        self.fov = np.zeros(shape, dtype=bool)
        self.intervention = np.zeros(shape)
        self.fallback = np.zeros(shape, dtype=np.int64)
        #: agent-steps per safety status (``shields.report.SAFETY_STATUSES``), (statuses, B, N)
        self.safety = np.zeros((len(SAFETY_STATUSES), *shape), dtype=np.int64)
        self.steps = 0

    def add(self, step) -> None:
        infos = step.infos
        self.reward += step.rewards
        np.maximum(self.h_max, infos["h_max"], out=self.h_max)
        self.unsafe += infos["h_max"] > 0.0
        self.collision |= infos["collision"]
        self.fov |= infos["fov_violation"]
        shield = infos.get("shield")
        if shield is not None:
            self.intervention += shield["shield_intervention"]
            self.fallback += shield["shield_fallback"] > 0.0
            for k, count in enumerate(self.safety):
                count += shield["safety"] == k
        self.steps += 1


@cache
def batch_vec_env_class():
    """The :class:`BatchVecEnv` class (SB3 is an optional dependency: built on first use)."""
    require_sb3()
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnv

    class BatchVecEnv(VecEnv):
        """SB3 ``VecEnv`` of the B x N agents of a batched env (module docstring).

        ``env``: a ``marine_env.vector_env`` or a ``shields.VectorShield``; observations
        ``(B N, obs + features)`` float32, rewards ``(B N,)`` float32 (the env's reward summed
        over the decision), dones ``(B N,)``, one info per entry."""

        def __init__(self, env, decision_interval: int = 1, residual_scale: float | None = None,
                     features=(), episode_seeds=None, setpoint=None) -> None:
            self.env = env
            self.batch, self.shielded = _batched(env)
            b, n = self.batch.num_envs, self.batch.config.n_agents
            self.shape = (b, n)
            (self.decision_interval, self.residual_scale, self.features,
             self.setpoint) = decision_options(decision_interval, residual_scale, features,
                                               setpoint, self.batch.vessel)
            self.nominal = NominalPolicy()
            self.episode_seeds = seed_list(episode_seeds, b) if episode_seeds is not None \
                else None
            self._seed = None
            self._actions: np.ndarray | None = None
            self._raw: np.ndarray | None = None  # the last observations (B N, obs)
            self.render_mode = None
            space = self.batch.single_observation_space
            size = space.shape[0] + features_size(self.features)
            obs_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
            super().__init__(b * n, obs_space, self.batch.single_action_space)

        # -- core API --------------------------------------------------------------------
        def seed(self, seed: int | None = None):
            """Scenario ``b`` starts from ``seed + b`` at the next reset."""
            self._seed = None if seed is None else int(seed)
            return [None if seed is None else self._seed + i // self.shape[1]
                    for i in range(self.num_envs)]

        def reset(self) -> np.ndarray:
            seed = self.episode_seeds if self.episode_seeds is not None else self._seed
            obs, infos = self.env.reset(seed=seed)
            self._seed = None
            self._reset_seeds()
            self._reset_options()
            self.reset_infos = [{"V": float(v)} for v in infos["V"].reshape(-1)]
            self._raw = obs.reshape(self.num_envs, -1)
            return self._observe(self._raw, self.batch.x_hat, self.batch.scenarios)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions)

        def step_wait(self):
            actions = pending_actions(self)
            fold = DecisionFold(self.shape)
            scenarios = self.batch.scenarios  # the episodes' (a reset replaces them)
            for _ in range(self.decision_interval):
                proposal = combine(actions, self._raw, self.residual_scale, self.nominal,
                                   self.setpoint)
                step = self.env.step(proposal.reshape(*self.shape, -1))
                fold.add(step)
                self._raw = step.observations.reshape(self.num_envs, -1)
                done = bool(step.infos["_final"].any())
                if done:
                    break
            infos = step.infos
            final = infos.get("final_obs")
            if done:  # every scenario ends at the same step (module docstring)
                last = final.reshape(self.num_envs, -1)
                terminal = self._observe(last, infos["final_x_hat"], scenarios)
            obs = self._observe(self._raw, self.batch.x_hat, self.batch.scenarios)
            info_list = self._infos(fold, infos)
            if done:
                start = self._start_values()
                t_bar = np.repeat([s.t_bar for s in scenarios], self.shape[1])
                goal_time = infos["goal_time"].reshape(-1)
                truncated = (step.truncations & ~step.terminations).reshape(-1)
                for i, info in enumerate(info_list):
                    info["terminal_observation"] = terminal[i]
                    info["TimeLimit.truncated"] = bool(truncated[i])
                    info["is_success"] = bool(goal_time[i] <= t_bar[i] + 1e-9)
                    info["next_V"] = float(start[i])
            dones = np.full(self.num_envs, done)
            return obs, fold.reward.reshape(-1).astype(np.float32), dones, info_list

        def _observe(self, raw: np.ndarray, x_hat: np.ndarray, scenarios) -> np.ndarray:
            """The policy's input (B N, obs + features) of the observations ``raw``."""
            if not self.features:
                return raw
            b, n = self.shape
            return np.concatenate([
                features_of(raw[k * n:(k + 1) * n], x_hat[k], scenarios[k].safety,
                            self.features) for k in range(b)])

        def _infos(self, fold: DecisionFold, infos: dict) -> list[dict]:
            """One info per entry: the decision's folded figures and the last step's true V,
            goal arrival and shield figures."""
            columns = {
                "h_max": fold.h_max, "unsafe_steps": fold.unsafe, "collision": fold.collision,
                "fov_violation": fold.fov, "intervention_sum": fold.intervention,
                "shield_intervention": fold.intervention / fold.steps,
                "fallback_steps": fold.fallback, "env_reward": fold.reward,
                "V": infos["V"], "goal_reached": infos["goal_reached"],
                "nearest_distance": infos["nearest_distance"]}
            if not self.shielded:
                del columns["shield_intervention"]
            flat = {key: value.reshape(-1).tolist() for key, value in columns.items()}
            if self.shielded:  # per entry: its agent-steps per safety status
                flat["safety_steps"] = fold.safety.reshape(len(SAFETY_STATUSES), -1).T.tolist()
            goal_time = infos["goal_time"].reshape(-1).tolist()
            keys = list(flat)
            out = [dict(zip(keys, row)) for row in zip(*flat.values())]
            for info, arrival in zip(out, goal_time):
                info["env_steps"] = fold.steps
                info["goal_time"] = None if arrival != arrival else arrival  # NaN: not yet
            return out

        def _start_values(self) -> np.ndarray:
            """``V`` at the true start of each scenario's new episode (B N,)."""
            states = self.batch.states
            return np.concatenate([clf_geometry(states[k], s.safety)[0]
                                   for k, s in enumerate(self.batch.scenarios)])

        def close(self) -> None:
            self.env.close()

        # -- attribute access (entry i reads its scenario's env) ---------------------------
        def _scenario_of(self, i: int):
            return self.batch.scenario_env(i // self.shape[1])

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            return [getattr(self._scenario_of(i), attr_name)
                    for i in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            raise AttributeError(f"BatchVecEnv.set_attr({attr_name!r}): the batched env's "
                                 "scenarios are read-only")

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
            return [getattr(self._scenario_of(i), method_name)(*method_args, **method_kwargs)
                    for i in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            wrapped = isinstance(self.env, wrapper_class)
            return [wrapped for _ in self._get_indices(indices)]

        def get_images(self):
            return [None] * self.num_envs

    return BatchVecEnv
