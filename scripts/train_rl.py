"""Train PPO (one shared MlpPolicy over all agents, CPU) on marine_env, with or without the shield.

The env is scenario ``random`` with N = 4 agents (a fresh random scenario every episode, drawn
from the env's generator seeded once by ``--seed``). With ``--shield`` (the default) the policy
acts through ``Shield(env, clf=False)``: the robust CBF QP as a pure safety filter, so the
policy has to learn to reach its goal while the shield keeps it safe. ``--no-shield`` trains on
the bare env; ``--both`` trains both variants, one after the other, from the same seed.

Usage::

    python -m scripts.train_rl --out results/rl                      # shielded, default budget
    python -m scripts.train_rl --out results/rl --both               # shielded and unshielded
    python -m scripts.train_rl --out /tmp/rl --timesteps 4096 --no-shield

Timesteps count agent transitions (one env step of N agents is N timesteps). Writes, under
``--out``: ``ppo_<variant>.zip`` with its ``ppo_<variant>.json`` sidecar (``agents.sb3``
format), ``train_stats.json`` (per-variant episode records, endpoints, timings, setup;
variants of earlier runs in the same folder are kept unless retrained) and
``learning_curve.png``.

Torch runs on one thread by default (``--threads``): on the 2-core machines of this project a
second intra-op thread makes each small-MLP call of torch orders of magnitude slower.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from scripts.timing import json_safe, machine, versions

VARIANTS = {"shielded": True, "unshielded": False}
DEFAULT_TIMESTEPS = 300_000  # ~4 min shielded, ~1.5 min unshielded on 2 CPU cores (idle)


# -- callbacks ------------------------------------------------------------------------------
def _nanmean(values) -> float:
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def make_callbacks(flat_keys: tuple[str, ...], progress: bool = True):
    """``(TrainingLogger, progress callback or None)``; SB3 imported here, not at module load.

    The progress bar is a plain tqdm callback (SB3's own ``progress_bar=True`` needs rich)."""
    from agents.sb3 import require_sb3

    require_sb3()
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainingLogger(BaseCallback):
        """Per-episode records from the infos of every step: the mean per-agent return (from
        ``VecMonitor``'s ``info["episode"]``, i.e. the raw reward even under reward
        normalization), length, any collision / FOV violation (true state), the worst true
        barrier value ``max h_max`` and the number of steps with one above 0, the fraction of
        agents that reached their goal within T_bar and the episode means of the shield's flat
        keys (``shields.FLAT_KEYS``). Rollout means of the same go to SB3's logger."""

        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.episodes: list[dict] = []
            self._flat = {k: [] for k in flat_keys}
            self._rollout = {k: [] for k in flat_keys}
            self._violation = {"collision": False, "fov_violation": False}
            self._t_bar = float("nan")
            self._steps = 0
            self._worst_h, self._unsafe_steps = -np.inf, 0

        def _read_t_bar(self) -> float:
            try:
                return float(self.training_env.get_attr("unwrapped")[0].t_bar)
            except Exception:  # pragma: no cover - a non-marine env
                return float("nan")

        def _on_training_start(self) -> None:
            self._t_bar = self._read_t_bar()

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            self._steps += 1
            for key in flat_keys:
                values = [info[key] for info in infos if key in info]
                if values:
                    value = _nanmean(values)
                    self._flat[key].append(value)
                    self._rollout[key].append(value)
            for key in self._violation:
                self._violation[key] |= any(bool(info.get(key, False)) for info in infos)
            worst = max((float(info.get("h_max", -np.inf)) for info in infos), default=-np.inf)
            self._worst_h = max(self._worst_h, worst)
            self._unsafe_steps += worst > 0.0
            if np.any(dones):
                self._end_episode(infos)
            return True

        def _end_episode(self, infos: list[dict]) -> None:
            returns = [info["episode"]["r"] for info in infos if "episode" in info]
            goal_times = [info.get("goal_time") for info in infos]
            reached = [t is not None and t <= self._t_bar + 1e-9 for t in goal_times]
            record = {
                "episode": len(self.episodes), "timesteps": int(self.num_timesteps),
                "return": float(np.mean(returns)) if returns else float("nan"),
                "return_min": float(np.min(returns)) if returns else float("nan"),
                "length": self._steps, "t_bar": self._t_bar,
                "collision": self._violation["collision"],
                "fov_violation": self._violation["fov_violation"],
                "worst_h": self._worst_h, "unsafe_steps": self._unsafe_steps,
                "goal_reach_rate": float(np.mean(reached)),
                **{key.removeprefix("shield_"): _nanmean(vals) for key, vals in self._flat.items()
                   if vals},
            }
            self.episodes.append(record)
            self._flat = {k: [] for k in flat_keys}
            self._violation = {k: False for k in self._violation}
            self._steps = 0
            self._worst_h, self._unsafe_steps = -np.inf, 0
            self._t_bar = self._read_t_bar()  # the env has already reset to the next episode
            self.logger.record("episode/collision", float(record["collision"]))
            self.logger.record("episode/fov_violation", float(record["fov_violation"]))
            self.logger.record("episode/goal_reach_rate", record["goal_reach_rate"])

        def _on_rollout_end(self) -> None:
            for key, values in self._rollout.items():
                if values:
                    self.logger.record(f"shield/{key.removeprefix('shield_')}", _nanmean(values))
            self._rollout = {k: [] for k in flat_keys}

    class TqdmProgress(BaseCallback):
        """A plain tqdm bar over the timesteps (SB3's own needs ``rich`` as well)."""

        def __init__(self, label: str, episodes_source=None) -> None:
            super().__init__(verbose=0)
            self.label, self.bar, self.episodes_source = label, None, episodes_source

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            total = self.locals["total_timesteps"] - self.model.num_timesteps
            chunk = getattr(self.model, "n_steps", 1) * self.training_env.num_envs
            total = -(-total // chunk) * chunk  # on-policy learning runs whole rollouts
            self.bar = tqdm(total=total, desc=self.label, unit="step", mininterval=1.0,
                            dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            if self.episodes_source is not None and self.episodes_source.episodes:
                last = self.episodes_source.episodes[-10:]
                self.bar.set_postfix(ret=f"{np.mean([e['return'] for e in last]):.1f}",
                                     eps=len(self.episodes_source.episodes), refresh=False)
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    logger = TrainingLogger()
    return logger, (TqdmProgress("train", logger) if progress else None)


# -- training -------------------------------------------------------------------------------


def _endpoints(episodes: list[dict], k: int = 10) -> dict:
    """Means over the first and the last ``k`` episodes of the curve."""
    out = {}
    for name, part in (("first", episodes[:k]), ("last", episodes[-k:])):
        if not part:
            continue
        out[name] = {
            "episodes": len(part),
            "return": float(np.mean([e["return"] for e in part])),
            "violation_rate": float(np.mean([e["collision"] or e["fov_violation"]
                                             for e in part])),
            "collision_rate": float(np.mean([e["collision"] for e in part])),
            "fov_violation_rate": float(np.mean([e["fov_violation"] for e in part])),
            "goal_reach_rate": float(np.mean([e["goal_reach_rate"] for e in part])),
        }
        if "intervention" in part[0]:
            out[name]["intervention"] = _nanmean([e["intervention"] for e in part])
    return out


def train_variant(name: str, shield: bool, args, out: Path) -> dict:
    """Train one variant; returns its stats (model saved under ``out``)."""
    from agents.sb3 import make_env, make_vec_env, require_sb3, save_model
    from shields import FLAT_KEYS

    sb3 = require_sb3()
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(args.threads)
    env_kwargs = {"n_agents": args.n_agents, "scenario": args.scenario, "current": args.current,
                  "gamma": args.gamma, "noise": args.noise, "eps": args.eps}
    if args.max_time is not None:
        env_kwargs["max_time"] = args.max_time
    shield_options = {"clf": False}
    env = make_env(shield=shield, shield_options=shield_options, **env_kwargs)
    venv = make_vec_env(env, seed=args.seed)
    if args.norm_reward or args.norm_obs:  # observation statistics go to the model's sidecar
        venv = VecNormalize(venv, norm_obs=args.norm_obs, norm_reward=args.norm_reward,
                            gamma=args.discount)
    hyper = {"n_steps": args.n_steps, "batch_size": args.batch_size, "n_epochs": args.n_epochs,
             "learning_rate": args.lr, "gamma": args.discount, "gae_lambda": 0.95,
             "ent_coef": args.ent_coef, "clip_range": 0.2}
    policy_kwargs = {"log_std_init": args.log_std_init}
    model = sb3.PPO("MlpPolicy", venv, seed=args.seed, device="cpu", verbose=0,
                    policy_kwargs=policy_kwargs, **hyper)
    logger, bar = make_callbacks(FLAT_KEYS if shield else (), progress=not args.no_progress)
    if bar is not None:
        bar.label = name
    callbacks = [logger] + ([bar] if bar is not None else [])
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callbacks)
    wall = time.perf_counter() - start
    setup = {"env": env_kwargs, "shield": shield_options if shield else None,
             "seed": args.seed, "ppo": hyper, "policy": "MlpPolicy",
             "policy_kwargs": policy_kwargs, "norm_obs": args.norm_obs,
             "norm_reward": args.norm_reward, "threads": args.threads}
    zip_path, sidecar = save_model(model, out / f"ppo_{name}", {"variant": name, **setup})
    venv.close()
    return {
        "variant": name, "shielded": shield, "timesteps": int(model.num_timesteps),
        "wall_s": wall, "timesteps_per_s": model.num_timesteps / wall,
        "n_episodes": len(logger.episodes), "endpoints": _endpoints(logger.episodes),
        "model": str(zip_path), "sidecar": str(sidecar), "setup": setup,
        "episodes": logger.episodes,
    }


# -- output ---------------------------------------------------------------------------------
def _rolling(values: np.ndarray, window: int, stat=np.mean) -> np.ndarray:
    """Trailing rolling statistic (the first points over the episodes so far)."""
    return np.array([stat(values[max(0, i + 1 - window):i + 1]) for i in range(values.size)])


def plot_curves(stats: dict, path: Path, window: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    colors = {"shielded": "tab:blue", "unshielded": "tab:red"}
    for name, variant in stats.items():
        episodes = variant["episodes"]
        if not episodes:
            continue
        x = np.array([e["timesteps"] for e in episodes])
        ret = np.array([e["return"] for e in episodes])
        viol = np.array([float(e["collision"] or e["fov_violation"]) for e in episodes])
        reach = np.array([e["goal_reach_rate"] for e in episodes])
        color = colors.get(name)
        axes[0].plot(x, ret, ".", alpha=0.25, color=color)
        axes[0].plot(x, _rolling(ret, window, np.median), color=color, label=name)
        axes[1].plot(x, _rolling(viol, window), color=color, label=name)
        axes[2].plot(x, _rolling(reach, window), color=color, label=name)
    axes[0].set(title=f"episode return, mean per agent (dots; rolling median {window})",
                xlabel="timesteps", ylabel="return")
    if any(v["episodes"] and min(e["return"] for e in v["episodes"]) < -100
           for v in stats.values()):
        axes[0].set_yscale("symlog", linthresh=10.0)
    axes[1].set(title=f"episodes with a true violation (rolling {window})", xlabel="timesteps",
                ylim=(-0.05, 1.05))
    axes[2].set(title=f"agents at goal within T_bar (rolling {window})", xlabel="timesteps",
                ylim=(-0.05, 1.05))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    fig.suptitle("PPO on marine_env (scenario random, parameter sharing)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)




def _summary_line(variant: dict) -> str:
    ends, nan = variant["endpoints"], float("nan")
    first, last = ends.get("first", {}), ends.get("last", {})

    def span(key: str, spec: str) -> str:
        return f"{format(first.get(key, nan), spec)} -> {format(last.get(key, nan), spec)}"

    return (f"{variant['variant']:<11} {variant['timesteps']:>8} steps in "
            f"{variant['wall_s']:6.1f} s ({variant['timesteps_per_s']:6.0f}/s), "
            f"{variant['n_episodes']:>4} episodes | first10 -> last10: return "
            f"{span('return', '.2f')} | violation {span('violation_rate', '.2f')} | reach "
            f"{span('goal_reach_rate', '.2f')}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/rl"))
    p.add_argument("--timesteps", type=int, default=DEFAULT_TIMESTEPS,
                   help="agent transitions per variant (N per env step)")
    p.add_argument("--shield", action=argparse.BooleanOptionalAction, default=True,
                   help="train through Shield(env, clf=False)")
    p.add_argument("--both", action="store_true", help="train the shielded and the unshielded "
                   "variant (overrides --shield)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-agents", type=int, default=4)
    p.add_argument("--scenario", default="random")
    p.add_argument("--current", default="none")
    p.add_argument("--gamma", type=float, default=0.0, help="current bound |w| <= gamma")
    p.add_argument("--noise", default="none")
    p.add_argument("--eps", type=float, default=0.0, help="estimation error bound")
    p.add_argument("--max-time", type=float, default=None, help="episode length, s "
                   "(default: the env's, T_bar + 10 s)")
    p.add_argument("--n-steps", type=int, default=512, help="PPO rollout steps per agent")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--discount", type=float, default=0.99)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--norm-reward", action=argparse.BooleanOptionalAction, default=True,
                   help="VecNormalize the reward (training signal only)")
    p.add_argument("--norm-obs", action=argparse.BooleanOptionalAction, default=False,
                   help="VecNormalize the observations (statistics saved with the model and "
                   "applied by agents.sb3.SB3Policy)")
    p.add_argument("--log-std-init", type=float, default=0.0,
                   help="initial log std of the Gaussian policy")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument("--plot-only", action="store_true",
                   help="only redraw learning_curve.png from <out>/train_stats.json")
    args = p.parse_args(argv)
    if args.timesteps < 1:
        p.error("--timesteps must be >= 1")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.plot_only:
        curve = args.out / "learning_curve.png"
        plot_curves(json.loads((args.out / "train_stats.json").read_text())["variants"], curve)
        print(f"wrote:\n  {curve}")
        return {"files": [str(curve)], "variants": {}}
    from agents.sb3 import require_sb3

    try:
        require_sb3()
    except ImportError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    os.environ.setdefault("MPLBACKEND", "Agg")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    names = list(VARIANTS) if args.both else ["shielded" if args.shield else "unshielded"]
    stats_path = out / "train_stats.json"
    previous = {}
    if stats_path.exists():
        try:
            previous = json.loads(stats_path.read_text()).get("variants", {})
        except (json.JSONDecodeError, AttributeError):
            previous = {}
    trained = {}
    for name in names:
        trained[name] = train_variant(name, VARIANTS[name], args, out)
        print(_summary_line(trained[name]), flush=True)
    variants = {**{k: v for k, v in previous.items() if k not in trained}, **trained}
    curve = out / "learning_curve.png"
    plot_curves(variants, curve)
    report = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv[1:] if argv is None
        else list(argv), "trained_now": names, "variants": variants,
        "versions": versions("stable_baselines3", "torch", "gymnasium", "pettingzoo"),
        "machine": machine(),
    }
    stats_path.write_text(json.dumps(json_safe(report), indent=2))
    files = [Path(trained[n]["model"]) for n in names] + [Path(trained[n]["sidecar"])
                                                         for n in names] + [stats_path, curve]
    print("wrote:")
    for path in files:
        print(f"  {path}")
    return {"files": [str(p) for p in files], "variants": trained}


if __name__ == "__main__":
    main()
