"""Stable-Baselines3 glue: one shared policy over all agents of a marine_env parallel env.

* :func:`make_vec_env` — the SB3 ``VecEnv`` view (:mod:`agents.rl.vec_env`) of one PettingZoo
  parallel env (optionally wrapped in :class:`shields.Shield`): entry ``i`` of the vector env is
  agent ``i`` (parameter sharing); the training route is :mod:`agents.rl.training`.
* :class:`SB3Policy` — ``predict(observations, env) -> {agent: action}`` of a trained model
  (deterministic), called every env step, acting as it was trained (decision interval,
  normalization, residual).
* :func:`save_model`, :func:`load_model`, :func:`load_policy` — a model zip plus a JSON sidecar
  with the algorithm and the training setup.

stable-baselines3 and torch are an optional extra (:mod:`agents.rl.extra`): they are imported
only when needed, with an error that says how to install them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import marine_env
from agents.rl.extra import INSTALL_HINT, require_sb3
from agents.rl.setpoint import SetpointConfig, SetpointLoop, check_action
from agents.rl.vec_env import _check_features, combine, policy_features, vec_env_class
from agents.simple import NominalPolicy
from marine_env.vessel import DEFAULT_VESSEL
from shields import Shield, ShieldConfig

#: The trained default policy shipped with the package (shielded PPO, ``agents.load_policy``).
PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained" / "ppo_shielded.zip"
#: a learned attacker: PPO trained through the pure filter to drive its own true barriers up
#: (``TrainConfig(objective="violate")``, raw tau at full authority, adversarial current 0.5,
#: uniform noise 0.2; its sidecar has the rest)
ATTACKER = PRETRAINED.with_name("attacker.zip")

def _algorithms() -> dict:
    sb3 = require_sb3()
    return {"PPO": sb3.PPO, "A2C": sb3.A2C, "SAC": sb3.SAC, "TD3": sb3.TD3, "DDPG": sb3.DDPG}


def __getattr__(name: str):
    if name == "MarineVecEnv":  # built on first use: SB3 is an optional dependency
        return vec_env_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(n_agents: int = 4, scenario: str = "random", shield: bool = False,
             shield_options=None, env_config=None, **env_kwargs):
    """A marine_env parallel env (``env_config``, a ``marine_env.EnvConfig``, or its keyword
    arguments), wrapped in a ``Shield`` when ``shield``: ``shield_options`` a
    ``shields.ShieldConfig`` or its options (``ShieldConfig.from_options``), default
    ``{"clf": False}``: a pure safety filter, the RL setting."""
    if env_config is not None:
        if env_kwargs:
            raise TypeError(f"make_env: pass either env_config or env keyword arguments "
                            f"({sorted(env_kwargs)}), not both")
        env = marine_env.parallel_env(config=env_config)
    else:
        env = marine_env.parallel_env(n_agents=n_agents, scenario=scenario, **env_kwargs)
    if shield:
        config = shield_options if isinstance(shield_options, ShieldConfig) else \
            ShieldConfig.from_options({"clf": False} if shield_options is None else shield_options)
        env = Shield(env, config)
    return env


def make_vec_env(env=None, *, seed: int | None = None, monitor: bool = True,
                 info_keywords: tuple[str, ...] = (), decision_interval: int = 1,
                 residual_scale: float | None = None, features=(), **make_env_kwargs):
    """The SB3 VecEnv (:class:`agents.rl.vec_env.MarineVecEnv`) of ``env`` (built by
    :func:`make_env` from ``make_env_kwargs`` if None), seeded for its first reset, inside SB3's
    ``VecMonitor`` when ``monitor`` (episode returns per agent, as ``info["episode"]``, for
    SB3's ``rollout/ep_rew_mean``). The training route is :mod:`agents.rl.training`."""
    require_sb3()
    from stable_baselines3.common.vec_env import VecMonitor

    if env is None:
        env = make_env(**make_env_kwargs)
    elif make_env_kwargs:
        raise TypeError("make_vec_env: pass either env or make_env keyword arguments")
    venv = vec_env_class()(env, decision_interval, residual_scale, features)
    venv.seed(seed)
    return VecMonitor(venv, info_keywords=tuple(info_keywords)) if monitor else venv


# -- the policy -----------------------------------------------------------------------------
class SB3Policy:
    """A trained SB3 model as ``predict(observations, env) -> {agent: action}``, called every
    env step: one shared network applied to every agent's observation, deterministic.

    It acts as it was trained (:class:`agents.rl.vec_env.MarineVecEnv`): ``features`` appended
    (they need ``env``), ``obs_normalization`` (``{"mean", "var", "clip", "epsilon"}`` of the
    ``VecNormalize`` it was trained under) applied as ``VecNormalize`` does,
    ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``, a new decision every
    ``decision_interval`` calls (held in between; the count restarts when ``env`` is at time 0),
    with ``residual_scale`` the proposal ``clip(nominal + scale * a, -1, 1)``, with ``setpoint``
    (an :class:`agents.rl.setpoint.SetpointConfig` or its dict: ``action = "velocity"``) ``a`` a
    speed set-point turned into tau by the inner loop at every call, on the vessel of ``env``
    (``vessel`` when ``env`` is None).
    """

    def __init__(self, model, deterministic: bool = True, obs_normalization: dict | None = None,
                 decision_interval: int = 1, residual_scale: float | None = None,
                 features=(), setpoint=None, vessel=None) -> None:
        if isinstance(decision_interval, bool) or int(decision_interval) != decision_interval \
                or decision_interval < 1:
            raise ValueError(f"decision_interval={decision_interval!r}: expected an integer >= 1")
        self.model = model
        self.deterministic = deterministic
        self.obs_normalization = obs_normalization
        self.decision_interval = int(decision_interval)
        self.residual_scale = residual_scale
        self.features = _check_features(features)
        self.nominal = NominalPolicy()
        if isinstance(setpoint, dict):
            setpoint = SetpointConfig(**setpoint)
        if setpoint is not None and residual_scale is not None:
            raise ValueError(f"residual_scale={residual_scale!r} with setpoint={setpoint!r}: "
                             "a residual acts on tau, not on set-points")
        self.setpoint = setpoint
        self.vessel = DEFAULT_VESSEL if vessel is None else vessel
        self._loops: dict = {}  # SetpointLoop per vessel model
        if obs_normalization is not None:
            self._mean = np.asarray(obs_normalization["mean"], dtype=np.float64)
            self._scale = np.sqrt(np.asarray(obs_normalization["var"], dtype=np.float64)
                                  + float(obs_normalization.get("epsilon", 1e-8)))
            self._clip = float(obs_normalization.get("clip", 10.0))
        space = model.action_space
        self.low = np.broadcast_to(space.low, space.shape).astype(np.float32)
        self.high = np.broadcast_to(space.high, space.shape).astype(np.float32)
        self.obs_shape = model.observation_space.shape
        self.reset()

    def reset(self) -> None:
        """Forget the held decision (the next call decides anew)."""
        self._calls, self._held = 0, None

    def decide(self, obs: np.ndarray, env=None) -> np.ndarray:
        """The network's actions (N, 2) for the env's stacked observations (N, obs)."""
        if self.features and env is None:
            raise ValueError(f"SB3Policy: features {list(self.features)} need the env; call "
                             "predict(observations, env)")
        obs = policy_features(obs, env, self.features)
        if obs.shape[1:] != self.obs_shape:
            raise ValueError(f"SB3Policy: observations of shape {obs.shape[1:]}, the model "
                             f"expects {self.obs_shape}")
        if self.obs_normalization is not None:
            obs = np.clip((obs - self._mean) / self._scale, -self._clip, self._clip)
            obs = obs.astype(np.float32)
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.clip(np.asarray(actions, dtype=np.float32), self.low, self.high)

    def predict(self, observations: dict, env=None) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        agents = list(observations)
        obs = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if env is not None and env.unwrapped.time == 0.0:
            self.reset()  # a new episode
        if self._held is None or self._calls % self.decision_interval == 0 \
                or self._held.shape[0] != obs.shape[0]:
            self._held = self.decide(obs, env)
            self._calls = 0
        self._calls += 1
        actions = combine(self._held, obs, self.residual_scale, self.nominal,
                          self._loop(env))
        actions = actions.astype(np.float32)
        return {a: actions[i] for i, a in enumerate(agents)}

    def _loop(self, env):
        """The set-point inner loop on the vessel of ``env`` (None for torque actions)."""
        if self.setpoint is None:
            return None
        vessel = self.vessel if env is None else env.unwrapped.vessel
        if vessel not in self._loops:
            self._loops[vessel] = SetpointLoop(self.setpoint, vessel)
        return self._loops[vessel]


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
    """:class:`SB3Policy` of a saved model, acting as it was trained: the observation
    normalization, decision interval, residual, action parameterization (velocity set-points)
    and features named in its sidecar."""
    meta = load_metadata(path)
    velocity = check_action(meta.get("action", "torque")) == "velocity"
    return SB3Policy(load_model(path, algorithm), deterministic=deterministic,
                     obs_normalization=meta.get("obs_normalization"),
                     decision_interval=meta.get("decision_interval", 1),
                     residual_scale=meta.get("residual_scale"),
                     features=meta.get("features", ()),
                     setpoint=meta.get("setpoint") if velocity else None)


__all__ = ["ATTACKER", "INSTALL_HINT", "PRETRAINED", "MarineVecEnv", "SB3Policy", "load_metadata",  # noqa: F822
           "load_model", "load_policy", "make_env", "make_vec_env", "obs_normalization_of",
           "require_sb3", "save_model"]
