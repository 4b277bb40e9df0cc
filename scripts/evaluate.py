"""Evaluate saved models (and NominalPolicy as a reference) on held-out random scenarios, with
and without the shield, on true-state metrics. A thin CLI over :mod:`agents.rl.evaluation`.

Usage::

    python -m scripts.evaluate --model agents/pretrained/ppo_shielded.zip --out results/eval
    python -m scripts.evaluate --model results/rl/shielded/model.zip \\
        results/rl/lagrangian/model.zip --nominal --episodes 100 --train-dir results/rl
    python -m scripts.evaluate --model M.zip --current time_varying --gamma 0.5 \\
        --noise uniform --eps 0.2                                   # the paper's disturbances

Episode ``k`` is ``reset(seed=SEED + k)`` (seeds >= 10000 are never used in training).
The env and shield settings default to those in the model's sidecar. Writes under ``--out``:
``eval.json`` (setup, a summary per policy and shield variant, every episode),
``eval_reach.png`` (reach against violations), ``learning_curves.png`` and
``reach_vs_violations.png`` of the training runs under ``--train-dir``, and ``episode.gif``
(the first model, shielded, first seed); prints a table, one row per policy and variant.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from agents import NominalPolicy, cli_args
from agents.bench.output import json_safe, machine, versions
from agents.plots import eval_reach_vs_violations, learning_curves, reach_vs_violations
from agents.rl.evaluation import evaluate
from agents.rl.sb3 import load_metadata, load_policy, make_env
from agents.text_table import shares_text, table
from marine_env import compile_notice
from marine_env.render import record_episode

SHIELDS = ("shield", "none")
#: the printed table: one row per policy and shield variant ("—": the figure does not apply)
COLUMNS = [("policy", "name", ""), ("shield", "mode", ""), ("reach", "reach", ".3f"),
           ("all in", "all_in", ".2f"), ("violating agent-steps", "unsafe_agent_steps", "d"),
           ("episodes", "episodes_with_violation", "d"), ("worst h", "worst_h", "+.3f"),
           ("fallback", "fallback_frac", ".2%"),
           ("safety % (cert/robust/recov/relaxed/brake)", "safety", ""),
           ("intervention", "intervention_mean", ".3f"),
           ("agent-steps/CPU-s", "agent_steps_per_cpu_s", ".0f")]


def parse_args(argv=None) -> argparse.Namespace:
    p = cli_args.parser("evaluate", __doc__, out="results/eval")
    cli_args.add(p, "model", [], many=True)
    p.add_argument("--nominal", action="store_true", help="also evaluate NominalPolicy")
    cli_args.add(p, "episodes", 100)
    cli_args.add(p, "seed", 10_000, note="held out: >= 10000")
    cli_args.add(p, "shield", SHIELDS, many=True, choices=SHIELDS,
                 note="none: the bare env; shield: the model's own (its sidecar's options)")
    for name in ("current", "gamma", "noise", "eps"):
        cli_args.add(p, name, note="(default: the model's sidecar)")
    p.add_argument("--train-dir", nargs="+", default=[],
                   type=cli_args.existing("folder", "a train_rl --out folder"),
                   help="train_rl output folders to draw learning curves from (one or more)")
    p.add_argument("--no-gif", action="store_true", help="no episode.gif")
    args = p.parse_args(argv)
    if args.seed < 10_000:
        p.error(f"--seed {args.seed}: held-out seeds start at 10000")
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes}: expected at least 1")
    if not args.model and not args.nominal:
        p.error("nothing to evaluate: give --model and/or --nominal")
    for folder in args.train_dir:
        if not any(folder.glob("*/train.json")):
            p.error(f"--train-dir {folder}: no <variant>/train.json in it (expected a train_rl "
                    "--out folder)")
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


def summary_figures(row: dict) -> dict:
    """A row's summary, without the shield's figures (fallback, intervention) where it ran
    unshielded."""
    figures = dict(row["summary"])
    figures["safety"] = shares_text(figures.get("safety_shares"))
    if row["mode"] == "none":
        figures["fallback_frac"] = figures["intervention_mean"] = figures["safety"] = None
    return figures


def main(argv=None) -> dict:
    args = parse_args(argv)
    compile_notice()  # the first run compiles the numba kernels: say so
    import torch  # the rl extra

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed, args.seed + args.episodes))
    policies = [(str(m), load_policy(m), load_metadata(m)) for m in args.model]
    if args.nominal:
        meta = policies[0][2] if policies else {}
        policies.append(("nominal", NominalPolicy(), {"env": meta.get("env"),
                                                      "shield_options": meta.get(
                                                          "shield_options")}))
    rows = []
    for label, policy, meta in policies:
        env, shield_options = _env_settings(args, meta)
        for mode in args.shield:
            result = evaluate(policy, seeds, env, mode == "shield", shield_options,
                              progress=not args.no_progress, label=f"{label} [{mode}]")
            rows.append({"label": f"{Path(label).parent.name or label} [{mode}]",
                         "policy": label, "mode": mode, "env": env,
                         "shield_options": shield_options if mode == "shield" else None,
                         **result})
    print(table(COLUMNS, [{"name": row["policy"], "mode": row["mode"], **summary_figures(row)}
                          for row in rows]), flush=True)
    files = [eval_reach_vs_violations(rows, args.out / "eval_reach.png")]
    files += _training_figures(args.train_dir, args.out)
    if not args.no_gif and args.model:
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
