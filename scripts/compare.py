"""Benchmark: every policy unshielded against the same policy through the shield, on true-state
metrics, over the same seeded episodes.

Policies: ``random`` (uniform in the box, reseeded per episode), ``nominal`` (go-to-goal from
the observation) and, with ``--model PATH``, a trained SB3 model (``agents.rl.sb3``). Modes:
``none`` (the bare env), ``shield`` (``Shield(env)``, the default robust CBF-FxT-CLF QP) and with
``--safety-filter`` also ``filter`` (``Shield(env, clf=False)``, the pure safety filter RL
trains under). Every (policy, mode) runs the same episodes: episode ``k`` is ``reset(seed=seed
+ k)``, so every cell sees the same scenarios, currents and noise draws.

Per episode (true state, from the env's info): any collision, any FOV violation (any agent, any
step), the worst barrier value ``max_t max_i h_max`` (``<= 0`` is safe; minus it is the
smallest margin), the fraction of agents whose first arrival ``goal_time <= T_bar``, their mean
arrival time, the mean per-agent return; and from ``info[agent]['shield']`` the mean
intervention ``|a_applied - a_proposed|``, the fraction of agent-steps with ``delta_clf > 0``
(the CLF row relaxed), the steps with a fallback, the fraction of agent-steps certified, the
shield's solve time per step; plus env steps per second (policy + shield + physics).

Usage::

    python -m scripts.compare --out results/compare                       # 20 episodes
    python -m scripts.compare --model results/rl/ppo_shielded.zip --safety-filter
    python -m scripts.compare --current adversarial --gamma 0.5 --noise uniform --eps 0.2
    python -m scripts.compare --quick --out results/smoke               # smoke run

Writes ``<out>/compare.json`` (setup, aggregates, per-episode records), ``<out>/compare.csv``
(one row per policy and mode) and ``<out>/compare.png`` (bar chart).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import marine_env
from agents import NominalPolicy, RandomPolicy, cli_args
from agents.bench.output import json_safe, machine, versions
from agents.comparison import COLUMNS, Episode, aggregate, run_episode
from agents.rl.sb3 import load_policy
from agents.text_table import table
from shields import Shield

MODES = {"none": None, "shield": {}, "filter": {"clf": False}}
MODE_LABELS = {"none": "unshielded", "shield": "Shield(env)", "filter": "Shield(env, clf=False)"}


# -- policies and envs ----------------------------------------------------------------------
class _Reseeded:
    """A policy factory: ``make(seed)`` gives the policy for the episode of that seed."""

    def __init__(self, factory) -> None:
        self.factory = factory

    def make(self, seed: int):
        return self.factory(seed)


def build_policies(names: list[str], model: str | None) -> dict[str, _Reseeded]:
    out = {}
    for name in names:
        if name == "random":
            out[name] = _Reseeded(lambda seed: RandomPolicy(seed=10_000 + seed))
        elif name == "nominal":
            nominal = NominalPolicy()
            out[name] = _Reseeded(lambda seed, p=nominal: p)
        else:
            raise ValueError(f"unknown policy {name!r}")
    if model is not None:
        sb3 = load_policy(model)
        out["sb3"] = _Reseeded(lambda seed, p=sb3: p)
    return out


def build_env(args, mode: str):
    kwargs = {"n_agents": args.n_agents, "scenario": args.scenario, "current": args.current,
              "gamma": args.gamma, "noise": args.noise, "eps": args.eps}
    if args.max_time is not None:
        kwargs["max_time"] = args.max_time
    env = marine_env.parallel_env(**kwargs)
    options = MODES[mode]
    return env if options is None else Shield(env, **options)


#: the printed table: one row per policy and mode ("—": the figure does not apply)
TABLE = [("policy", "policy", ""), ("mode", "mode", ""), ("coll", "collision_rate", ".2f"),
         ("fov", "fov_violation_rate", ".2f"), ("worst h", "worst_h_max", ".3f"),
         ("reach", "reach_rate", ".2f"), ("t_reach", "reach_time_mean", ".1f"),
         ("return", "return_mean", ".1f"), ("interv", "intervention_mean", ".3f"),
         ("clf>0", "delta_clf_active_frac", ".2f"), ("fallbk", "fallback_steps", "d"),
         ("cert", "certified_frac", ".2f"), ("robust", "safety_robust", ".2f"),
         ("recov", "safety_recovering", ".2f"), ("relax", "safety_relaxed", ".2f"),
         ("brake", "safety_braking", ".2f"), ("p50 ms", "solve_ms_p50", ".2f"),
         ("p99 ms", "solve_ms_p99", ".2f"), ("step/s", "steps_per_s", ".0f")]


# -- output ---------------------------------------------------------------------------------


def write_csv(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row[k] is None else row[k]) for k in COLUMNS})


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    policies = list(dict.fromkeys(r["policy"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    cell = {(r["policy"], r["mode"]): r for r in rows}
    panels = [("collision_rate", "collision rate (episodes)", (0, 1.05)),
              ("fov_violation_rate", "FOV-violation rate (episodes)", (0, 1.05)),
              ("reach_rate", "goal reached within T_bar (agents)", (0, 1.05)),
              ("return_mean", "mean return per agent", None),
              ("intervention_mean", "mean intervention |a - a_prop|", None),
              ("steps_per_s", "env steps / s", None)]
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5))
    width = 0.8 / max(len(modes), 1)
    colors = {"none": "tab:red", "shield": "tab:blue", "filter": "tab:green"}
    x = np.arange(len(policies))
    for ax, (key, label, ylim) in zip(axes.flat, panels, strict=True):
        for j, mode in enumerate(modes):
            values = [cell.get((p, mode), {}).get(key) for p in policies]
            values = [np.nan if v is None else v for v in values]
            bars = ax.bar(x + (j - (len(modes) - 1) / 2) * width, values, width,
                          label=MODE_LABELS.get(mode, mode), color=colors.get(mode))
            ax.bar_label(bars, fmt=lambda v: f"{v:.0f}" if abs(v) >= 100 else f"{v:.2g}",
                         fontsize=7, padding=1)
        ax.set_xticks(x, policies)
        ax.set_title(label, fontsize=10)
        if ylim is not None:
            ax.set_ylim(*ylim)
        if key == "return_mean" and min((r["return_mean"] for r in rows), default=0) < -100:
            ax.set_yscale("symlog", linthresh=10.0)
        ax.grid(axis="y", alpha=0.3)
    axes.flat[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)




def parse_args(argv=None) -> argparse.Namespace:
    p = cli_args.parser("compare", __doc__)
    cli_args.add(p, "episodes", 20)
    cli_args.add(p, "seed", 0)
    cli_args.add(p, "policy", ["random", "nominal"], many=True, choices=("random", "nominal"))
    cli_args.add(p, "model", note="run as the policy sb3 (default: none)")
    p.add_argument("--safety-filter", action="store_true",
                   help="also run Shield(env, clf=False)")
    cli_args.add_env(p)
    cli_args.add(p, "quick", help="smoke run: 2 episodes of 2 s (unless given explicitly)")
    args = p.parse_args(argv)
    if args.quick:
        if "--episodes" not in (argv if argv is not None else sys.argv[1:]):
            args.episodes = 2
        if args.max_time is None:
            args.max_time = 2.0
    if args.episodes < 1:
        p.error(f"--episodes {args.episodes}: expected at least 1")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    marine_env.compile_notice()  # the first run compiles the numba kernels: say so
    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.model is not None:
        import torch

        torch.set_num_threads(1)  # small MLP: a second thread only adds latency here
    policies = build_policies(args.policy, args.model)
    modes = ["none", "shield"] + (["filter"] if args.safety_filter else [])
    seeds = [args.seed + k for k in range(args.episodes)]
    episodes: list[Episode] = []
    bar = tqdm(total=len(policies) * len(modes) * len(seeds), desc="episodes",
               disable=args.no_progress, mininterval=1.0, dynamic_ncols=True)
    start = time.perf_counter()
    for mode in modes:
        env = build_env(args, mode)
        for name, factory in policies.items():
            for seed in seeds:
                bar.set_postfix(policy=name, mode=mode, refresh=False)
                episodes.append(run_episode(env, factory.make(seed), name, mode, seed))
                bar.update()
        env.close()
    bar.close()
    wall = time.perf_counter() - start
    order = {name: i for i, name in enumerate(policies)}
    rows = [aggregate([e for e in episodes if e.policy == p and e.mode == m])
            for p in sorted(order, key=order.get) for m in modes]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    setup = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    report = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "setup": setup, "modes": {
            m: MODE_LABELS[m] for m in modes}, "seeds": seeds, "wall_s": wall, "rows": rows,
        "episodes": [{**asdict(e), "violation": e.violation,
                      "solve_times": None, "solve_ms_p50": (
                          float(np.median(e.solve_times) * 1e3) if e.solve_times else None)}
                     for e in episodes],
        "versions": versions("pettingzoo", "gymnasium", "qpsolvers", "piqp",
                             "stable_baselines3", "torch"),
        "machine": machine(),
    }
    json_path, csv_path, png_path = out / "compare.json", out / "compare.csv", out / "compare.png"
    json_path.write_text(json.dumps(json_safe(report), indent=2))
    write_csv(rows, csv_path)
    env_desc = (f"scenario {args.scenario}, N={args.n_agents}, current {args.current} "
                f"(gamma={args.gamma}), noise {args.noise} (eps={args.eps}), "
                f"{args.episodes} episodes")
    plot(rows, png_path, f"shielded vs unshielded: {env_desc}")
    print(table(TABLE, rows))
    print(f"{env_desc}; {wall:.1f} s")
    print("wrote:")
    for path in (json_path, csv_path, png_path):
        print(f"  {path}")
    return {"rows": rows, "files": [str(json_path), str(csv_path), str(png_path)],
            "wall_s": wall}


if __name__ == "__main__":
    main()
