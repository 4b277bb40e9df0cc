"""SB3 ``VecEnv`` view of one marine_env parallel env: entry ``i`` is agent ``i`` (one shared
policy over the agents), with a decision interval and a residual-on-nominal option.

* **Decision interval** ``k``: one VecEnv step holds the policy's decision for ``k`` env steps.
  The env passed in may be ``Shield(env)``: the shield then still filters every env step
  (``dt``), only the policy decides every ``k dt`` (through ``Shield.step_joint``: one
  check of the joint action, and only the flat ``shield_*`` info keys on the steps before the
  decision's last, which has the full info; an episode that ends earlier has its last step's
  made whole, ``Shield.complete_infos``). The per-step infos are folded into one per
  decision (:func:`fold_infos`): worst barrier, any violation, counts of violating and
  fallback agent-steps, mean intervention, the env's own reward summed.
* **Residual**: the proposal is ``clip(nominal + scale * a, -1, 1)``, the nominal
  (:class:`agents.NominalPolicy`) recomputed at every env step from the current observation,
  the residual ``a`` held over the interval.
* **Velocity set-points** (``setpoint``, :mod:`agents.rl.setpoint`): the action is a surge-speed /
  yaw-rate set-point held over the interval; the fixed inner loop turns it into the tau proposal
  at every env step from the current observation (no nominal policy inside).
* **Features** (:func:`policy_features`): the env's observation, optionally extended by
  ``sqrt(2 V_hat)`` (the paper's goal CLF at the estimate ``x_hat``; the env observation does not
  carry it) and by the goal's bearing from the bow as ``sin, cos`` (the observation has the goal
  only as a body-frame vector, whose direction fades into its scale within a metre of the goal).

All agents end together (marine_env truncates them all at ``max_time``); the env is then reset at
once, the last observation under ``info["terminal_observation"]`` with ``TimeLimit.truncated`` so
that SB3 bootstraps the value of the truncated state, and ``info["is_success"]`` (goal reached
within T_bar) for SB3's ``EvalCallback``.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from agents.rl.extra import require_sb3
from agents.rl.setpoint import SetpointLoop
from agents.simple import NominalPolicy
from marine_env.safety import clf_geometry

#: optional observation features appended to the env's observation, and their widths
FEATURE_SIZES = {"clf": 1, "bearing": 2}
FEATURES = tuple(FEATURE_SIZES)


def _check_features(features) -> tuple[str, ...]:
    features = tuple(features)
    unknown = [f for f in features if f not in FEATURES]
    if unknown:
        raise ValueError(f"features={list(features)}: unknown {unknown}, expected some of "
                         f"{list(FEATURES)}")
    return features


def policy_features(obs: np.ndarray, env, features: tuple[str, ...]) -> np.ndarray:
    """The policy's input (N, obs + extra) from the env's stacked observations ``obs`` (N, obs)
    (:func:`features_of` at the env's estimate and scenario)."""
    if not features:
        return obs
    base = env.unwrapped
    return features_of(obs, base.x_hat, base.scenario.safety, features)


def features_of(obs: np.ndarray, x_hat: np.ndarray, safety, features: tuple[str, ...]
                ) -> np.ndarray:
    """``obs`` (N, obs) with the ``features`` appended, for one scenario (its ``SafetySpec``).

    ``"clf"`` appends ``sqrt(2 V(x_hat))`` (paper's case-study V, ``marine_env.safety``), the
    distance-like goal value the reward shaping uses, computed from the estimate only;
    ``"bearing"`` appends ``sin e, cos e`` of the goal's bearing ``e`` from the bow, from the
    observation's body-frame goal vector (``marine_env.observations``, columns 0:2)."""
    if not features:
        return obs
    extra = []
    for name in features:
        if name == "clf":
            value, _ = clf_geometry(x_hat, safety)
            extra.append(np.sqrt(2.0 * np.maximum(value, 0.0))[:, None])
        else:
            bearing = np.arctan2(obs[:, 1], obs[:, 0])
            extra.append(np.stack([np.sin(bearing), np.cos(bearing)], axis=1))
    return np.concatenate([obs, *(e.astype(np.float32) for e in extra)], axis=1)


def features_size(features: tuple[str, ...]) -> int:
    """Columns the ``features`` add to the env's observation."""
    return sum(FEATURE_SIZES[name] for name in features)


def decision_options(decision_interval, residual_scale, features, setpoint, vessel):
    """The checked ``(decision_interval, residual_scale, features, setpoint loop or None)`` of
    a VecEnv over marine_env agents (this module's and ``agents.rl.batch_vec_env``'s)."""
    if isinstance(decision_interval, bool) or not isinstance(
            decision_interval, (int, np.integer)) or decision_interval < 1:
        raise ValueError(f"decision_interval={decision_interval!r}: expected an integer >= 1")
    if residual_scale is not None and not residual_scale > 0:
        raise ValueError(f"residual_scale={residual_scale!r}: expected None or > 0")
    if residual_scale is not None and setpoint is not None:
        raise ValueError(f"residual_scale={residual_scale!r} with setpoint={setpoint!r}: a "
                         "residual acts on tau, not on set-points")
    loop = None if setpoint is None else SetpointLoop(setpoint, vessel)
    return int(decision_interval), residual_scale, _check_features(features), loop


def pending_actions(venv) -> np.ndarray:
    """The actions ``venv.step_async`` left (taken, so that a second ``step_wait`` raises),
    checked against its ``(num_envs, *action_space.shape)``."""
    actions = venv._actions
    if actions is None:
        raise RuntimeError("step_wait() without step_async()")
    venv._actions = None
    expected = (venv.num_envs, *venv.action_space.shape)
    if actions.shape != expected:
        raise ValueError(f"{type(venv).__name__}: actions of shape {actions.shape}, expected "
                         f"{expected}")
    return actions


def combine(actions: np.ndarray, obs: np.ndarray, residual_scale: float | None,
            nominal: NominalPolicy, setpoint=None) -> np.ndarray:
    """The proposal (N, 2): the policy's action, or ``clip(nominal(obs) + scale a, -1, 1)``, or
    with ``setpoint`` (an :class:`agents.rl.setpoint.SetpointLoop`) the inner loop's tau for the
    set-point ``a`` at the observed speeds."""
    actions = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    if setpoint is not None:
        return setpoint(actions, obs)
    if residual_scale is None:
        return actions
    base = nominal.predict({i: obs[i] for i in range(obs.shape[0])})
    base = np.stack([base[i] for i in range(obs.shape[0])])
    return np.clip(base + residual_scale * actions, -1.0, 1.0)


#: per-decision info keys added by :func:`fold_infos`
FOLDED = ("env_steps", "env_reward", "unsafe_steps", "fallback_steps", "intervention_sum")


def fold_infos(steps: list[list[dict]], rewards: np.ndarray) -> list[dict]:
    """One info per agent for a decision held over ``len(steps)`` env steps.

    The last step's info, with ``h_max`` (max), ``collision``/``fov_violation`` (any) over the
    steps, and the counts ``unsafe_steps`` (agent-steps with true ``h_max > 0``),
    ``fallback_steps`` (``shield_fallback``), ``intervention_sum`` and mean
    ``shield_intervention``, ``env_steps`` and ``env_reward`` (the env's reward summed)."""
    out = [dict(info) for info in steps[-1]]
    k = len(steps)
    for i, info in enumerate(out):
        per = [step[i] for step in steps]
        h = [s.get("h_max", -np.inf) for s in per]
        info["h_max"] = max(h)
        info["unsafe_steps"] = sum(v > 0.0 for v in h)
        info["collision"] = any(s.get("collision", False) for s in per)
        info["fov_violation"] = any(s.get("fov_violation", False) for s in per)
        if "shield_intervention" in info:
            total = sum(s["shield_intervention"] for s in per)
            info["intervention_sum"] = total
            info["shield_intervention"] = total / k
            info["fallback_steps"] = sum(s["shield_fallback"] > 0 for s in per)
        else:
            info["intervention_sum"], info["fallback_steps"] = 0.0, 0
        info["env_steps"] = k
        info["env_reward"] = float(rewards[i])
    return out


@cache
def vec_env_class():
    """The :class:`MarineVecEnv` class (SB3 is an optional dependency: built on first use)."""
    require_sb3()
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnv

    class MarineVecEnv(VecEnv):
        """SB3 ``VecEnv`` over the agents of one PettingZoo parallel env (module docstring).

        ``num_envs`` is the number of agents; observations ``(N, obs)`` float32, rewards
        ``(N,)`` float32 (the env's reward summed over the decision), dones ``(N,)`` bool, one
        info per agent. ``seed(s)`` seeds the next reset only; later resets draw from the env's
        own generator.
        """

        def __init__(self, env, decision_interval: int = 1, residual_scale: float | None = None,
                     features=(), setpoint=None) -> None:
            self.env = env
            agents = list(env.possible_agents)
            if not agents:
                raise ValueError("MarineVecEnv: the env has no possible agents")
            space, act = env.observation_space(agents[0]), env.action_space(agents[0])
            for agent in agents[1:]:
                if env.observation_space(agent) != space or env.action_space(agent) != act:
                    raise ValueError("MarineVecEnv shares one policy over all agents: every "
                                     f"agent needs the same spaces ({agent} differs)")
            (self.decision_interval, self.residual_scale, self.features,
             self.setpoint) = decision_options(decision_interval, residual_scale, features,
                                               setpoint, env.unwrapped.vessel)
            self.nominal = NominalPolicy()
            self.agents = agents
            self._actions: np.ndarray | None = None
            self._seed: int | None = None
            self._raw: np.ndarray | None = None  # the env's last observations (N, obs)
            self.render_mode = getattr(env, "render_mode", None)
            # the outermost env is a Shield (its class defines step_joint; an attribute
            # forwarded from a Shield further in would skip the wrappers outside it)
            self._joint_step = callable(getattr(type(env), "step_joint", None))
            size = space.shape[0] + features_size(self.features)
            obs_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
            super().__init__(len(agents), obs_space, act)

        # -- core API --------------------------------------------------------------------
        def seed(self, seed: int | None = None):
            self._seed = None if seed is None else int(seed)
            return [self._seed] * self.num_envs

        def reset(self) -> np.ndarray:
            options = self._options[0] or None
            seed = self._seed
            observations, infos = self.env.reset(seed=seed, options=options)
            self._seed = None
            self._reset_seeds()
            self._reset_options()
            self.reset_infos = [dict(infos.get(a, {})) for a in self.agents]
            return self._observe(observations)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions)

        def step_wait(self):
            actions = pending_actions(self)
            reward = np.zeros(self.num_envs, dtype=np.float64)
            steps, done = [], False
            joint_step, last = self._joint_step, self.decision_interval - 1
            for j in range(self.decision_interval):
                proposal = combine(actions, self._raw, self.residual_scale, self.nominal,
                                   self.setpoint)
                if joint_step:  # Shield.step_joint: the array checked at once, flat info keys
                    observations, rewards, terms, truncs, infos = self.env.step_joint(
                        proposal, flat_info=j < last)  # the decision's last: the full info
                else:
                    joint = {a: proposal[i] for i, a in enumerate(self.agents)}
                    observations, rewards, terms, truncs, infos = self.env.step(joint)
                reward += [rewards[a] for a in self.agents]
                steps.append([infos[a] for a in self.agents])
                self._raw = self._stack(observations)
                ended = [bool(terms[a]) or bool(truncs[a]) for a in self.agents]
                if any(ended):
                    if not all(ended):
                        raise NotImplementedError(
                            "MarineVecEnv: some agents ended and others did not; parameter "
                            "sharing over a fixed set of agents needs them to end together")
                    done = True
                    break
            if joint_step and j < last:  # ended early: that step's shield info made whole
                self.env.complete_infos(infos)
            info_list = fold_infos(steps, reward)
            obs = policy_features(self._raw, self.env, self.features)  # the decision's last
            if done:
                t_bar = self.env.unwrapped.t_bar
                for i, info in enumerate(info_list):
                    a = self.agents[i]
                    info["terminal_observation"] = obs[i]
                    info["TimeLimit.truncated"] = bool(truncs[a] and not terms[a])
                    goal_time = info.get("goal_time")
                    info["is_success"] = goal_time is not None and goal_time <= t_bar + 1e-9
                obs = self.reset()
                for info, start in zip(info_list, self.reset_infos):
                    info["next_V"] = start.get("V")  # the next episode's start (shaping)
            dones = np.full(self.num_envs, done)
            return obs, reward.astype(np.float32), dones, info_list

        def _stack(self, observations: dict) -> np.ndarray:
            return np.stack([np.asarray(observations[a], dtype=np.float32) for a in self.agents])

        def _observe(self, observations: dict) -> np.ndarray:
            self._raw = self._stack(observations)
            return policy_features(self._raw, self.env, self.features)

        def close(self) -> None:
            self.env.close()

        # -- attribute access (one env behind every entry) -------------------------------
        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            value = getattr(self.env, attr_name)
            return [value for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            setattr(self.env, attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
            result = getattr(self.env, method_name)(*method_args, **method_kwargs)
            return [result for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            wrapped, env = False, self.env
            while env is not None:
                if isinstance(env, wrapper_class):
                    wrapped = True
                    break
                env = getattr(env, "env", None)
            return [wrapped for _ in self._get_indices(indices)]

        def get_images(self):
            frame = self.env.render() if self.render_mode == "rgb_array" else None
            return [frame for _ in range(self.num_envs)]

    return MarineVecEnv
