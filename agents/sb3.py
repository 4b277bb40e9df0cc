"""Stable-Baselines3 glue: one shared policy over all agents of a marine_env parallel env.

* :func:`make_vec_env` / :class:`MarineVecEnv` — an SB3 ``VecEnv`` view of one PettingZoo
  parallel env (optionally wrapped in :class:`shields.Shield`): entry ``i`` of the vector env is
  agent ``i`` (parameter sharing). All agents end together (marine_env truncates them all at
  ``max_time``); the env is then reset at once, the last observation of each agent under
  ``info["terminal_observation"]``, as SB3 expects of a VecEnv that auto-resets.
* :class:`SB3Policy` — ``predict(observations, env) -> {agent: action}`` of a trained model
  (deterministic), for the benchmarks and the shield.
* :func:`save_model`, :func:`load_model`, :func:`load_policy` — a model zip plus a JSON sidecar
  with the algorithm and the training setup.

stable-baselines3 and torch are an optional extra: they are imported only when needed, with an
error that says how to install them::

    pip install torch==2.13.0 && pip install 'marine-shield[rl]'
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

INSTALL_HINT = ("stable-baselines3 is not installed; install the RL extra with "
                "`pip install torch==2.13.0` then `pip install 'marine-shield[rl]'`")


def require_sb3():
    """The ``stable_baselines3`` module, or an ImportError that names the extra to install."""
    try:
        import stable_baselines3
    except ImportError as err:  # torch missing also lands here
        raise ImportError(f"{INSTALL_HINT} ({err})") from err
    return stable_baselines3


def _algorithms() -> dict:
    sb3 = require_sb3()
    return {"PPO": sb3.PPO, "A2C": sb3.A2C, "SAC": sb3.SAC, "TD3": sb3.TD3, "DDPG": sb3.DDPG}


# -- the VecEnv adapter ---------------------------------------------------------------------
@cache
def _vec_env_class():
    require_sb3()
    from stable_baselines3.common.vec_env import VecEnv

    class _MarineVecEnv(VecEnv):
        """SB3 ``VecEnv`` over the agents of one PettingZoo parallel env (parameter sharing).

        ``num_envs`` is the number of agents; observations ``(N, obs)`` float32, rewards ``(N,)``
        float32, dones ``(N,)`` bool, one info dict per agent (the env's, plus
        ``terminal_observation`` and ``TimeLimit.truncated`` at episode end). ``seed(s)`` seeds
        the next reset only; later resets go on drawing from the env's own seeded generator,
        so a random scenario is a fresh draw every episode and the whole run is reproducible.
        """

        def __init__(self, env) -> None:
            self.env = env
            agents = list(env.possible_agents)
            if not agents:
                raise ValueError("MarineVecEnv: the env has no possible agents")
            space, act = env.observation_space(agents[0]), env.action_space(agents[0])
            for agent in agents[1:]:
                if env.observation_space(agent) != space or env.action_space(agent) != act:
                    raise ValueError("MarineVecEnv shares one policy over all agents: every "
                                     f"agent needs the same spaces ({agent} differs)")
            self.agents = agents
            self._actions: np.ndarray | None = None
            self._seed: int | None = None
            self.render_mode = getattr(env, "render_mode", None)
            super().__init__(len(agents), space, act)

        # -- core API --------------------------------------------------------------------
        def seed(self, seed: int | None = None):
            self._seed = None if seed is None else int(seed)
            return [self._seed] * self.num_envs

        def reset(self) -> np.ndarray:
            options = self._options[0] or None
            observations, infos = self.env.reset(seed=self._seed, options=options)
            self._seed = None
            self._reset_seeds()
            self._reset_options()
            self.reset_infos = [dict(infos.get(a, {})) for a in self.agents]
            return self._stack(observations)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions)

        def step_wait(self):
            actions = self._actions
            if actions is None:
                raise RuntimeError("step_wait() without step_async()")
            self._actions = None
            if actions.shape[0] != self.num_envs:
                raise ValueError(f"MarineVecEnv: {actions.shape[0]} actions for "
                                 f"{self.num_envs} agents")
            joint = {a: actions[i] for i, a in enumerate(self.agents)}
            observations, rewards, terminations, truncations, infos = self.env.step(joint)
            obs = self._stack(observations)
            reward = np.array([rewards[a] for a in self.agents], dtype=np.float32)
            term = np.array([bool(terminations[a]) for a in self.agents])
            trunc = np.array([bool(truncations[a]) for a in self.agents])
            dones = term | trunc
            info_list = [dict(infos.get(a, {})) for a in self.agents]
            if dones.any():
                if not dones.all():
                    raise NotImplementedError(
                        "MarineVecEnv: some agents ended and others did not; parameter sharing "
                        "over a fixed set of agents needs them to end together")
                for i, info in enumerate(info_list):
                    info["terminal_observation"] = obs[i]
                    info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                obs = self.reset()
            return obs, reward, dones, info_list

        def _stack(self, observations: dict) -> np.ndarray:
            return np.stack([np.asarray(observations[a], dtype=self.observation_space.dtype)
                             for a in self.agents])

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

    _MarineVecEnv.__name__ = _MarineVecEnv.__qualname__ = "MarineVecEnv"
    return _MarineVecEnv


def __getattr__(name: str):
    if name == "MarineVecEnv":  # built on first use: SB3 is an optional dependency
        return _vec_env_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(n_agents: int = 4, scenario: str = "random", shield: bool = False,
             shield_options: dict | None = None, **env_kwargs):
    """A marine_env parallel env, wrapped in ``Shield(env, **shield_options)`` when ``shield``
    (``shield_options`` default ``{"clf": False}``: a pure safety filter, the RL setting)."""
    import marine_env

    env = marine_env.parallel_env(n_agents=n_agents, scenario=scenario, **env_kwargs)
    if shield:
        from shields import Shield

        env = Shield(env, **({"clf": False} if shield_options is None else shield_options))
    return env


def make_vec_env(env=None, *, seed: int | None = None, monitor: bool = True,
                 info_keywords: tuple[str, ...] = (), **make_env_kwargs):
    """The SB3 VecEnv of ``env`` (built by :func:`make_env` from ``make_env_kwargs`` if None),
    seeded for its first reset, inside SB3's ``VecMonitor`` when ``monitor`` (episode returns
    per agent, as ``info["episode"]``, for SB3's ``rollout/ep_rew_mean``)."""
    require_sb3()
    from stable_baselines3.common.vec_env import VecMonitor

    if env is None:
        env = make_env(**make_env_kwargs)
    elif make_env_kwargs:
        raise TypeError("make_vec_env: pass either env or make_env keyword arguments")
    venv = _vec_env_class()(env)
    venv.seed(seed)
    return VecMonitor(venv, info_keywords=tuple(info_keywords)) if monitor else venv


# -- the policy -----------------------------------------------------------------------------
class SB3Policy:
    """A trained SB3 model as ``predict(observations, env) -> {agent: action}``: one shared
    network applied to every agent's observation, deterministic, actions clipped to the box.

    ``obs_normalization`` (``{"mean", "var", "clip", "epsilon"}``, as :func:`save_model` stores
    from a ``VecNormalize`` the model was trained under) is applied to the observations first,
    exactly as ``VecNormalize`` does: ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``.
    """

    def __init__(self, model, deterministic: bool = True,
                 obs_normalization: dict | None = None) -> None:
        self.model = model
        self.deterministic = deterministic
        self.obs_normalization = obs_normalization
        if obs_normalization is not None:
            self._mean = np.asarray(obs_normalization["mean"], dtype=np.float64)
            self._scale = np.sqrt(np.asarray(obs_normalization["var"], dtype=np.float64)
                                  + float(obs_normalization.get("epsilon", 1e-8)))
            self._clip = float(obs_normalization.get("clip", 10.0))
        space = model.action_space
        self.low = np.broadcast_to(space.low, space.shape).astype(np.float32)
        self.high = np.broadcast_to(space.high, space.shape).astype(np.float32)
        self.obs_shape = model.observation_space.shape

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        agents = list(observations)
        obs = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if obs.shape[1:] != self.obs_shape:
            raise ValueError(f"SB3Policy: observations of shape {obs.shape[1:]}, the model "
                             f"expects {self.obs_shape}")
        if self.obs_normalization is not None:
            obs = np.clip((obs - self._mean) / self._scale, -self._clip, self._clip)
            obs = obs.astype(np.float32)
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        actions = np.clip(np.asarray(actions, dtype=np.float32), self.low, self.high)
        return {a: actions[i] for i, a in enumerate(agents)}


# -- save / load ----------------------------------------------------------------------------
def _zip_path(path) -> Path:
    path = Path(path)
    return path if path.suffix == ".zip" else path.with_name(path.name + ".zip")


def _sidecar(path) -> Path:
    return _zip_path(path).with_suffix(".json")


def obs_normalization_of(venv) -> dict | None:
    """The observation statistics of the first ``VecNormalize`` (with ``norm_obs``) in a VecEnv
    stack, as :class:`SB3Policy` takes them; None if there is none."""
    require_sb3()
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    while venv is not None:
        if isinstance(venv, VecNormalize) and venv.norm_obs:
            rms = venv.obs_rms
            return {"mean": np.asarray(rms.mean).tolist(), "var": np.asarray(rms.var).tolist(),
                    "clip": float(venv.clip_obs), "epsilon": float(venv.epsilon)}
        venv = venv.venv if isinstance(venv, VecEnvWrapper) else None
    return None


def save_model(model, path, metadata: dict | None = None) -> tuple[Path, Path]:
    """Write ``<path>.zip`` (SB3's format) and ``<path>.json`` (algorithm, the observation
    normalization of the model's env if any, and ``metadata``); returns both paths."""
    zip_path = _zip_path(path)
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(zip_path)
    meta = {"algorithm": type(model).__name__, "policy": type(model.policy).__name__,
            "num_timesteps": int(model.num_timesteps),
            "observation_shape": list(model.observation_space.shape),
            "action_shape": list(model.action_space.shape),
            "obs_normalization": obs_normalization_of(model.get_env()), **(metadata or {})}
    sidecar = _sidecar(zip_path)
    sidecar.write_text(json.dumps(meta, indent=2, default=str))
    return zip_path, sidecar


def load_metadata(path) -> dict:
    """The JSON sidecar of a saved model ({} if there is none)."""
    sidecar = _sidecar(path)
    return json.loads(sidecar.read_text()) if sidecar.exists() else {}


def load_model(path, algorithm: str | None = None, device: str = "cpu"):
    """Load a model saved by :func:`save_model` (or any SB3 zip; ``algorithm`` defaults to the
    sidecar's, else PPO)."""
    algorithms = _algorithms()
    zip_path = _zip_path(path)
    if not zip_path.exists():
        raise FileNotFoundError(f"no model at {zip_path}")
    name = algorithm or load_metadata(zip_path).get("algorithm", "PPO")
    if name not in algorithms:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {sorted(algorithms)}")
    return algorithms[name].load(zip_path, device=device)


def load_policy(path, algorithm: str | None = None, deterministic: bool = True) -> SB3Policy:
    """:class:`SB3Policy` of a saved model (with the observation normalization it was trained
    under, from the sidecar)."""
    return SB3Policy(load_model(path, algorithm), deterministic=deterministic,
                     obs_normalization=load_metadata(path).get("obs_normalization"))


__all__ = ["INSTALL_HINT", "MarineVecEnv", "SB3Policy", "load_metadata",  # noqa: F822
           "load_model", "load_policy", "make_env", "make_vec_env", "obs_normalization_of",
           "require_sb3", "save_model"]
