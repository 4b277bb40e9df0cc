"""Throughput of the training route: simulated agent-steps per CPU-second (process time, torch
on one thread) of PPO learning, shielded and unshielded, per decision interval and env layout.

Usage::

    python -m scripts.rl_throughput --out results/rl_throughput --sim-steps 100000

Before the timed cases, an untimed warm-up (``--warmup-resets``, 0 to skip) resets a shielded
env of each shield setting over seeds ``0..resets-1`` and runs one short learn: the numba
kernels are loaded (compiled on a fresh checkout) and the shield's calibrations are done (one per
scenario radius bin, ~1.5 s each, cached per process), so that every case is timed in steady
state whatever its order; the warm-up's seconds are printed and saved.

``--repeats R`` runs every case ``R`` times in alternating order and reports the medians (on a
shared machine the load moves between cases; a ratio of medians is steadier).

Writes ``<out>/throughput.json`` (the median rows and every run) and ``<out>/throughput.csv``
(every run); prints the table and the shielded/unshielded CPU ratio at equal simulated steps.
"""

from __future__ import annotations

import csv
import json
import time

import numpy as np
from tqdm.auto import tqdm

from agents import cli_args
from agents.bench.output import json_safe, machine, versions
from agents.rl.sb3 import make_env
from agents.rl.train_config import TrainConfig
from agents.rl.training import measure_throughput

#: simulated agent-steps of the warm-up's short learn
WARMUP_SIM_STEPS = 2048


def warm_up(configs: list, resets: int) -> float:
    """The untimed warm-up of the module docstring; its wall seconds."""
    start = time.perf_counter()
    settings = {repr(sorted(c.shield_config.as_options().items())): c
                for c in configs if c.shield}
    for config in settings.values():
        env = make_env(shield=True, shield_options=config.shield_config, env_config=config.env)
        for seed in range(resets):
            env.reset(seed=seed)
    for config in {c.shield: c for c in configs}.values():  # kernels, torch: one short learn
        measure_throughput(config, WARMUP_SIM_STEPS)
    return time.perf_counter() - start


def main(argv=None) -> dict:
    p = cli_args.parser("rl_throughput", __doc__)
    p.add_argument("--sim-steps", type=int, default=100_000,
                   help="simulated agent-steps per timed case")
    p.add_argument("--decision-interval", type=int, nargs="+", default=[1, 5],
                   help="env steps a decision is held (one or more)")
    p.add_argument("--layout", nargs="+", default=["4", "16", "16/2"],
                   help="scenarios per rollout (one or more): B (one batched env in this "
                        "process) or B/W (split over W worker processes)")
    p.add_argument("--warmup-resets", type=int, default=100,
                   help="resets of the untimed warm-up (module docstring; 0: no warm-up)")
    p.add_argument("--repeats", type=int, default=1,
                   help="run every case this many times, in alternating order (forward, "
                        "backward, ...), and report the median per case (a shared machine)")
    args = p.parse_args(argv)
    if args.warmup_resets < 0:
        p.error(f"--warmup-resets={args.warmup_resets}: expected an integer >= 0")
    if args.repeats < 1:
        p.error(f"--repeats={args.repeats}: expected an integer >= 1")
    layouts = []
    for layout in args.layout:
        n, _, w = layout.partition("/")
        if not n.isdigit() or not (w or "1").isdigit() or not 1 <= int(w or 1) <= int(n or 0):
            p.error(f"--layout {layout}: expected B or B/W, 1 <= W <= B")
        layouts.append((int(n), int(w or 1)))
    configs = [TrainConfig(shield=shield, decision_interval=k, n_envs=n, workers=w, eval_every=0)
               for shield in (True, False) for k in args.decision_interval for n, w in layouts]
    warm = warm_up(configs, args.warmup_resets) if args.warmup_resets else 0.0
    print(f"warm-up ({args.warmup_resets} resets per shield setting, one short learn): "
          f"{warm:.1f} s")
    runs = []  # every timed run, with its repeat
    order = [(r, i) for r in range(args.repeats)
             for i in (range(len(configs)) if r % 2 == 0 else reversed(range(len(configs))))]
    for repeat, i in tqdm(order, desc="throughput", disable=args.no_progress):
        runs.append({**measure_throughput(configs[i], args.sim_steps), "repeat": repeat,
                     "case": i})
    rows = [median_row([run for run in runs if run["case"] == i]) for i in range(len(configs))]
    ratios = cpu_ratios(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    table = args.out / "throughput.csv"
    with table.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(runs[0]))
        writer.writeheader()
        writer.writerows(runs)
    report = args.out / "throughput.json"
    report.write_text(json.dumps(json_safe({"rows": rows, "runs": runs,
                                            "shielded_over_unshielded_cpu": ratios,
                                            "warmup_s": warm,
                                            "warmup_resets": args.warmup_resets,
                                            "machine": machine(),
                                            "versions": versions("stable_baselines3", "torch")}),
                                 indent=2))
    for row in rows:
        per_cpu = "       — " if row["per_cpu_s"] is None else f"{row['per_cpu_s']:8.0f} "
        print(f"{row['variant']:<16} k={row['decision_interval']} envs={row['n_envs']}"
              f"{'/' + str(row['workers']) if row['workers'] > 1 else ''}: {per_cpu}/CPU-s "
              f"{row['per_wall_s']:8.0f} /wall-s"
              + (f"  (runs /CPU-s: {', '.join(f'{v:.0f}' for v in row['per_cpu_s_runs'])})"
                 if row["repeats"] > 1 and row["per_cpu_s"] is not None else ""))
    for case, ratio in ratios.items():
        print(f"shielded/unshielded CPU at equal simulated steps, {case}: {ratio:.2f}x")
    print(f"wrote:\n  {table}\n  {report}")
    return {"rows": rows, "files": [str(table), str(report)]}


CASE_KEYS = ("variant", "decision_interval", "n_envs", "workers")


def median_row(runs: list[dict]) -> dict:
    """One case's runs as one row: the median rates (the per-run values under ``*_runs``)."""
    row = {key: runs[0][key] for key in CASE_KEYS}
    for key in ("per_cpu_s", "per_wall_s", "cpu_s", "wall_s"):
        values = [run[key] for run in runs]
        row[key] = None if None in values else float(np.median(values))
        row[f"{key}_runs"] = values
    row["sim_agent_steps"], row["repeats"] = runs[0]["sim_agent_steps"], len(runs)
    return row


def cpu_ratios(rows: list[dict]) -> dict:
    """Shielded over unshielded CPU time at equal simulated steps (their per-CPU-s rates
    inverted), per decision interval and layout measured both ways."""
    rate = {(r["variant"].endswith("_shielded"), r["decision_interval"], r["n_envs"],
             r["workers"]): r["per_cpu_s"] for r in rows}
    out = {}
    for (shielded, k, n, w), value in rate.items():
        other = rate.get((False, k, n, w))
        if shielded and value and other:
            out[f"k={k} envs={n}{f'/{w}' if w > 1 else ''}"] = other / value
    return out


if __name__ == "__main__":
    main()
