"""The training route: the VecEnv stack, PPO, SB3's loggers, checkpoints, held-out evaluation,
the saved model with its sidecar, for a :class:`agents.rl.train_config.TrainConfig`.

The VecEnv stack, bottom to top (:func:`build_vec_env`)::

    marine_env.vector_env (in VectorShield(venv, clf=False) if shielded): B scenarios
      -> BatchVecEnv    one entry per agent of every scenario, decision held k env steps,
                        residual, features (the B scenarios split over ``workers`` processes)
      -> VecMonitor     episode returns of the env's own reward
      -> TrainingReward potential shaping on V, intervention penalty, Lagrangian cost
      -> VecNormalize   observations (saved with the model) and reward scale

Budgets are counted in *simulated agent-steps* (env steps x agents); PPO's ``total_timesteps``
counts agent-decisions, ``decision_interval`` times fewer.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

import marine_env
from agents.rl.batch_vec_env import batch_vec_env_class
from agents.rl.callbacks import callback_classes
from agents.rl.lagrangian import lagrangian_callback
from agents.rl.parallel import subproc_vec_env
from agents.rl.redteam_reward import violation_reward_class
from agents.rl.sb3 import require_sb3, save_model
from agents.rl.shaping import training_reward_class
from agents.rl.train_config import (  # the config, importable from here too
    HELD_OUT_SEED,
    RL_SHIELD,
    TRAIN_EVAL_SEED,
    PPOConfig,
    TrainConfig,
    velocity_setpoint,
    with_overrides,
)
from shields import VectorShield
from shields.filter import FilterModel
from shields.resolved import resolve_for


def batch_vec_env(config: TrainConfig, num_envs: int, seed: int, episode_seeds=None):
    """The :class:`agents.rl.batch_vec_env.BatchVecEnv` of ``config`` over ``num_envs``
    scenarios seeded ``seed + b`` (``episode_seeds``: these scenarios at every reset); a
    picklable factory for worker processes with ``partial``."""
    env = marine_env.vector_env(num_envs, seed=seed, config=config.env)
    if config.shield:
        env = VectorShield(env, config.shield_config)
    return batch_vec_env_class()(env, config.decision_interval, config.residual_scale,
                                 config.features, episode_seeds=episode_seeds,
                                 setpoint=velocity_setpoint(config))


def worker_shares(n_envs: int, workers: int) -> list[int]:
    """How many of ``n_envs`` scenarios each of ``workers`` processes steps (as even as can
    be)."""
    return [n_envs // workers + (j < n_envs % workers) for j in range(workers)]


def build_vec_env(config: TrainConfig, episode_seeds=None, training: bool = True):
    """The VecEnv stack of the module docstring over ``config.n_envs`` scenarios seeded
    ``config.seed + b`` (``episode_seeds``: those scenarios, started again at every reset,
    for held-out evaluation)."""
    from functools import partial
    require_sb3()
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if episode_seeds is not None:
        seeds = [int(s) for s in episode_seeds]
        venv = batch_vec_env(config, len(seeds), seeds[0], seeds)
    elif config.workers == 1:
        venv = batch_vec_env(config, config.n_envs, config.seed)
    else:
        shares = worker_shares(config.n_envs, config.workers)
        firsts = config.seed + np.cumsum([0, *shares[:-1]])
        venv = subproc_vec_env([partial(batch_vec_env, config, share, int(first))
                                for share, first in zip(shares, firsts)])
    lam = config.lagrangian.lambda_init if config.lagrangian is not None else 0.0
    goal_level = venv.get_attr("scenario", [0])[0].goal_level
    if config.objective == "violate":
        venv = violation_reward_class()(VecMonitor(venv))
    else:
        venv = training_reward_class()(VecMonitor(venv), config.ppo.gamma, config.shaping,
                                       config.intervention, lam, config.goal_shaping,
                                       goal_level)
    return VecNormalize(venv, training=training, norm_obs=config.norm_obs,
                        norm_reward=config.norm_reward and training, gamma=config.ppo.gamma)


def build_model(config: TrainConfig, venv):
    """A fresh PPO on ``venv`` (one shared MlpPolicy over the agents, CPU)."""
    sb3 = require_sb3()
    p = config.ppo
    hyper = {k: v for k, v in asdict(p).items()
             if k not in ("log_std_init", "net_arch", "lr_schedule")}
    if p.lr_schedule == "linear":
        from stable_baselines3.common.utils import LinearSchedule

        hyper["learning_rate"] = LinearSchedule(p.learning_rate, 0.0, 1.0)
    policy_kwargs = {"log_std_init": p.log_std_init, "net_arch": list(p.net_arch)}
    return sb3.PPO("MlpPolicy", venv, seed=config.seed, device="cpu", verbose=0,
                   policy_kwargs=policy_kwargs, **hyper)


def _decisions(config: TrainConfig, sim_steps: int) -> int:
    """PPO timesteps (agent-decisions) for ``sim_steps`` simulated agent-steps."""
    return max(1, -(-sim_steps // config.decision_interval))


def train(config: TrainConfig, out, resume=None, progress: bool = True,
          formats=("stdout", "csv", "tensorboard")) -> dict:
    """Train under ``config``, writing into ``out``: ``config.json``, SB3's logs (``progress.csv``,
    TensorBoard events), ``checkpoints/``, ``eval/evaluations.npz``, ``model.zip`` with its
    ``model.json`` sidecar and ``model_vecnormalize.pkl``, ``train.json`` (per-rollout safety
    and reach history, timings). ``resume``: a model zip (its ``_vecnormalize.pkl`` beside it)
    to continue from. Returns the contents of ``train.json``."""
    require_sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    formats = _available_formats(formats)
    torch.set_num_threads(config.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config.to_json(), indent=2))
    venv = build_vec_env(config)
    if resume is not None:
        resume = Path(resume)
        stats = resume.with_name(resume.stem + "_vecnormalize.pkl")
        venv = VecNormalize.load(str(stats), venv.venv)
        model = PPO.load(resume, env=venv, device="cpu")
    else:
        model = build_model(config, venv)
    model.set_logger(configure(str(out), list(formats)))
    safety_cls, bar_cls = callback_classes()
    safety = safety_cls()
    callbacks = [safety]
    if config.lagrangian is not None:
        max_time, dt = venv.get_attr("max_time")[0], venv.get_attr("dt")[0]
        per_episode = max_time / dt / config.decision_interval
        callbacks.append(lagrangian_callback(venv.venv, config.lagrangian, per_episode))
    eval_env = None
    if config.eval_every and config.eval_seeds:
        eval_env = build_vec_env(config, episode_seeds=config.eval_seeds, training=False)
        callbacks.append(EvalCallback(  # the same held-out scenarios at every evaluation
            eval_env, n_eval_episodes=eval_env.num_envs,
            eval_freq=max(1, _decisions(config, config.eval_every) // venv.num_envs),
            log_path=str(out / "eval"), best_model_save_path=None, deterministic=True,
            verbose=0))
    if config.checkpoint_every:
        callbacks.append(CheckpointCallback(
            max(1, _decisions(config, config.checkpoint_every) // venv.num_envs),
            str(out / "checkpoints"), name_prefix="model", save_vecnormalize=True))
    if progress:  # the budget left, in simulated agent-steps
        done = model.num_timesteps * config.decision_interval if resume is not None else 0
        callbacks.append(bar_cls(max(config.sim_steps - done, 0), config.variant))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    model.learn(total_timesteps=_decisions(config, config.sim_steps), callback=callbacks,
                reset_num_timesteps=resume is None)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    meta = policy_metadata(config)
    zip_path, sidecar = save_model(model, out / "model", meta)
    venv.save(str(out / "model_vecnormalize.pkl"))
    result = {
        "variant": config.variant, "config": config.to_json(),
        "timesteps": int(model.num_timesteps), "sim_agent_steps": safety.sim_steps,
        "cpu_s": cpu, "wall_s": wall, "sim_agent_steps_per_cpu_s": safety.sim_steps / cpu,
        "cum_unsafe_agent_steps": safety.cum_unsafe, "cum_fallback_steps": safety.cum_fallback,
        "episodes": safety.episodes, "history": safety.history,
        "lagrangian": callbacks[1].history if config.lagrangian is not None else None,
        "files": [str(zip_path), str(sidecar), str(out / "model_vecnormalize.pkl"),
                  str(out / "config.json"), str(out / "train.json")],
    }
    (out / "train.json").write_text(json.dumps(result, indent=2, default=str))
    venv.close()
    if eval_env is not None:
        eval_env.close()
    return result


def policy_metadata(config: TrainConfig) -> dict:
    """What a loaded policy needs to act as it was trained (``agents.rl.sb3.load_policy``) and the
    env and shield settings it was trained with."""
    setpoint = velocity_setpoint(config)
    return {"variant": config.variant, "decision_interval": config.decision_interval,
            "residual_scale": config.residual_scale, "action": config.action,
            "setpoint": None if setpoint is None else asdict(setpoint),
            "features": list(config.features),
            "env": config.env.to_options(), "shield": config.shield,
            "shield_options": config.shield_config.as_options() if config.shield else None,
            "shield_resolved": (resolve_for(config.shield_config, FilterModel.from_env(
                marine_env.parallel_env(config=config.env).unwrapped)).as_dict()
                if config.shield else None),
            "train_config": config.to_json()}


def _available_formats(formats) -> tuple[str, ...]:
    """``formats`` without ``tensorboard`` when the tensorboard package is missing."""
    import importlib.util

    if "tensorboard" in formats and importlib.util.find_spec("tensorboard") is None:
        import logging

        logging.getLogger(__name__).warning(
            "tensorboard is not installed (pip install 'marine-shield[rl]'); logging without it")
        return tuple(f for f in formats if f != "tensorboard")
    return tuple(formats)


def measure_throughput(config: TrainConfig, sim_steps: int) -> dict:
    """Simulated agent-steps per CPU-second (this process's time) and per wall-second of PPO
    learning ``sim_steps`` under ``config`` (no evaluation, no logs). With ``workers`` > 1 the
    workers are children of multiprocessing's forkserver, not of this process, so their CPU time
    is not measurable here: ``per_cpu_s`` is None then."""
    import torch

    torch.set_num_threads(config.threads)
    venv = build_vec_env(config)
    model = build_model(config, venv)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    model.learn(total_timesteps=_decisions(config, sim_steps))
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    venv.close()
    steps = model.num_timesteps * config.decision_interval
    cpu = None if config.workers > 1 else cpu
    return {"variant": config.variant, "decision_interval": config.decision_interval,
            "n_envs": config.n_envs, "workers": config.workers, "sim_agent_steps": steps,
            "cpu_s": cpu, "wall_s": wall, "per_cpu_s": None if cpu is None else steps / cpu,
            "per_wall_s": steps / wall}


__all__ = ["HELD_OUT_SEED", "RL_SHIELD", "TRAIN_EVAL_SEED", "PPOConfig", "TrainConfig",
           "batch_vec_env", "build_model", "build_vec_env", "measure_throughput",
           "policy_metadata", "train", "velocity_setpoint", "with_overrides", "worker_shares"]
