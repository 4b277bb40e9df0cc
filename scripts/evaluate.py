"""Evaluate saved models (and NominalPolicy as a reference) on held-out random scenarios, with
and without the shield, on true-state metrics. A thin CLI over :mod:`agents.rl.evaluation`.

Usage::

    python -m scripts.evaluate --models agents/pretrained/ppo_shielded.zip --out results/eval
    python -m scripts.evaluate --models results/rl/shielded/model.zip \\
        results/rl/lagrangian/model.zip --nominal --episodes 100 --train-dirs results/rl
    python -m scripts.evaluate --models M.zip --current time_varying --gamma 0.5 \\
        --noise uniform --eps 0.2                                   # the paper's disturbances

Episode ``k`` is ``reset(seed=first_seed + k)`` (seeds >= 10000 are never used in training).
The env and shield settings default to those in the model's sidecar. Writes under ``--out``:
``eval.json`` (setup, a summary per policy and mode, every episode), ``eval_reach.png`` (reach
against violations), ``learning_curves.png`` and ``reach_vs_violations.png`` of the training
runs under ``--train-dirs``, and ``episode.gif`` (the first model, shielded, first seed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from agents import NominalPolicy
from agents.bench.output import json_safe, machine, versions
from agents.plots import eval_reach_vs_violations, learning_curves, reach_vs_violations
from agents.rl.evaluation import evaluate
from agents.rl.sb3 import load_metadata, load_policy, make_env
from marine_env import compile_notice
from marine_env.render import record_episode

MODES = ("shield", "none")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--models", nargs="*", type=Path, default=[])
    p.add_argument("--nominal", action="store_true", help="also evaluate NominalPolicy")
    p.add_argument("--out", type=Path, default=Path("results/eval"))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--first-seed", type=int, default=10_000)
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--current", default=None)
    p.add_argument("--gamma", type=float, default=None, help="current bound")
    p.add_argument("--noise", default=None)
    p.add_argument("--eps", type=float, default=None, help="estimation error bound")
    p.add_argument("--train-dirs", nargs="*", type=Path, default=[],
                   help="train_rl output folders to draw learning curves from")
    p.add_argument("--no-gif", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.first_seed < 10_000:
        p.error(f"--first-seed {args.first_seed}: held-out seeds start at 10000")
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if not args.models and not args.nominal:
        p.error("nothing to evaluate: give --models and/or --nominal")
    return args


def _env_settings(args, meta: dict) -> tuple[dict, dict]:
    env = dict(meta.get("env") or {"n_agents": 4, "scenario": "random"})
    for key in ("current", "gamma", "noise", "eps"):
        if getattr(args, key) is not None:
            env[key] = getattr(args, key)
    return env, dict(meta.get("shield_options") or {"clf": False})


def _training_figures(train_dirs, out: Path) -> list[Path]:
    runs, dirs = {}, {}
    for folder in train_dirs:
        for path in sorted(Path(folder).glob("*/train.json")):
            name = f"{path.parent.parent.name}/{path.parent.name}"
            runs[name], dirs[name] = json.loads(path.read_text()), path.parent
    if not runs:
        return []
    return [learning_curves(runs, out / "learning_curves.png", dirs),
            reach_vs_violations(runs, out / "reach_vs_violations.png")]


def main(argv=None) -> dict:
    args = parse_args(argv)
    compile_notice()  # the first run compiles the numba kernels: say so
    import torch  # the rl extra

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    policies = [(str(m), load_policy(m), load_metadata(m)) for m in args.models]
    if args.nominal:
        meta = policies[0][2] if policies else {}
        policies.append(("nominal", NominalPolicy(), {"env": meta.get("env"),
                                                      "shield_options": meta.get(
                                                          "shield_options")}))
    rows = []
    for label, policy, meta in policies:
        env, shield_options = _env_settings(args, meta)
        for mode in args.modes:
            result = evaluate(policy, seeds, env, mode == "shield", shield_options,
                              progress=not args.no_progress, label=f"{label} [{mode}]")
            rows.append({"label": f"{Path(label).parent.name or label} [{mode}]",
                         "policy": label, "mode": mode, "env": env,
                         "shield_options": shield_options if mode == "shield" else None,
                         **result})
            s = result["summary"]
            print(f"{label} [{mode}]: reach {s['reach']:.3f}, all in {s['all_in']:.2f}, "
                  f"violating agent-steps {s['unsafe_agent_steps']} "
                  f"({s['episodes_with_violation']} episodes), fallback "
                  f"{s['fallback_frac']:.2e}, {s['agent_steps_per_cpu_s']:.0f} agent-steps/CPU-s",
                  flush=True)
    files = [eval_reach_vs_violations(rows, args.out / "eval_reach.png")]
    files += _training_figures(args.train_dirs, args.out)
    if not args.no_gif and args.models:
        env_kwargs, shield_options = _env_settings(args, policies[0][2])
        env = make_env(shield=True, shield_options=shield_options, render_mode="rgb_array",
                       **env_kwargs)
        policies[0][1].reset()
        files.append(record_episode(env, policies[0][1], args.out / "episode.gif", seed=seeds[0],
                                    every=4))
        env.close()
    report = args.out / "eval.json"
    report.write_text(json.dumps(json_safe({
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "argv": sys.argv[1:] if argv is None else list(argv), "seeds": seeds, "rows": rows,
        "versions": versions("stable_baselines3", "torch"), "machine": machine()}), indent=2))
    files.append(report)
    print("wrote:")
    for path in files:
        print(f"  {path}")
    return {"files": [str(f) for f in files], "rows": rows}


if __name__ == "__main__":
    main()
