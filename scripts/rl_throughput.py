"""Throughput of the training route: simulated agent-steps per CPU-second (process time, torch
on one thread) of PPO learning, shielded and unshielded, per decision interval and env layout.

Usage::

    python -m scripts.rl_throughput --out results/rl_throughput --sim-steps 100000

Writes ``<out>/throughput.json`` and ``<out>/throughput.csv``; prints the table and the
shielded/unshielded CPU ratio at equal simulated steps.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from scripts.timing import json_safe, machine, versions


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/rl_throughput"))
    p.add_argument("--sim-steps", type=int, default=100_000)
    p.add_argument("--intervals", type=int, nargs="+", default=[1, 5])
    p.add_argument("--layouts", nargs="+", default=["1", "2", "2-subproc"],
                   help="envs per rollout: N (in process) or N-subproc (worker processes)")
    args = p.parse_args(argv)
    from tqdm.auto import tqdm

    from agents.training import TrainConfig, measure_throughput

    cases = [(shield, k, layout) for shield in (True, False) for k in args.intervals
             for layout in args.layouts]
    rows = []
    for shield, k, layout in tqdm(cases, desc="throughput"):
        n, _, sub = layout.partition("-")
        config = TrainConfig(shield=shield, decision_interval=k, n_envs=int(n),
                             subproc=sub == "subproc", eval_every=0)
        rows.append(measure_throughput(config, args.sim_steps))
    args.out.mkdir(parents=True, exist_ok=True)
    table = args.out / "throughput.csv"
    with table.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    report = args.out / "throughput.json"
    report.write_text(json.dumps(json_safe({"rows": rows, "machine": machine(),
                                            "versions": versions("stable_baselines3", "torch")}),
                                 indent=2))
    for row in rows:
        per_cpu = "       — " if row["per_cpu_s"] is None else f"{row['per_cpu_s']:8.0f} "
        print(f"{row['variant']:<16} k={row['decision_interval']} envs={row['n_envs']}"
              f"{' subproc' if row['subproc'] else ''}: {per_cpu}/CPU-s "
              f"{row['per_wall_s']:8.0f} /wall-s")
    print(f"wrote:\n  {table}\n  {report}")
    return {"rows": rows, "files": [str(table), str(report)]}


if __name__ == "__main__":
    main()
