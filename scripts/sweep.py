"""Benchmark sweep over policy x shield x strategy x current x noise x N x seeds, on Ray.

    python -m scripts.sweep --out results/sweep --policy random redteam --n-agents 4 8 16
    python -m scripts.sweep --address auto          # an existing Ray cluster
    python -m scripts.sweep --compare-pool          # also time a process pool on the same grid

Runs as Ray tasks on an embedded local Ray (``--num-cpus``) unless ``--address`` names a cluster
(whose nodes need this package installed); resumable: finished cells (``<out>/cells``) are
skipped. Writes ``sweep.csv`` (a row per episode), ``summary.md``, ``sweep.png`` and
``sweep.json`` (library: ``agents.sweep.cells``, ``agents.sweep.executors``,
``agents.sweep.report``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.sweep.cells import MODES, POLICY_NAMES, SHIELDS, SweepGrid
from agents.sweep.executors import EXECUTORS, compare_executors, run_sweep
from agents.sweep.report import markdown_table, plot_wall_times, table_rows, write_report
from marine_env.disturbances import CURRENTS, NOISES


def main(argv: list[str] | None = None):
    parser = argparse.ArgumentParser(description="Benchmark sweep of the shield on Ray (true "
                                     "state, every sub-step); resumable.")
    parser.add_argument("--out", default="results/sweep", help="output folder")
    parser.add_argument("--policy", nargs="+", default=["random"], choices=POLICY_NAMES,
                        help="proposal policies (ppo: the shipped one, needs the rl extra)")
    parser.add_argument("--shield", nargs="+", default=list(SHIELDS), choices=SHIELDS,
                        help="none: bare env; filter: Shield(clf=False); full: Shield()")
    parser.add_argument("--mode", nargs="+", default=["centralized"], choices=MODES,
                        help="shield strategies (Shield(mode=...))")
    parser.add_argument("--current", nargs="+", default=["adversarial"], choices=CURRENTS,
                        help="current models")
    parser.add_argument("--gamma", nargs="+", type=float, default=[0.5],
                        help="current bounds (m/s; 0: no current)")
    parser.add_argument("--noise", nargs="+", default=["adversarial"], choices=NOISES,
                        help="estimation-noise models")
    parser.add_argument("--eps", nargs="+", type=float, default=[0.2],
                        help="estimation error bounds (0: no noise)")
    parser.add_argument("--n-agents", nargs="+", type=int, default=[4], help="agents N")
    parser.add_argument("--episodes", type=int, default=20, help="seeds per configuration")
    parser.add_argument("--seed", type=int, default=20000, help="first seed (tests use < 200)")
    parser.add_argument("--seeds-per-cell", type=int, default=5,
                        help="episodes per cell (the unit of work and of resuming)")
    parser.add_argument("--scenario", default="random", help="scenario (random: one per seed)")
    parser.add_argument("--max-time", type=float, default=None, help="episode length (s)")
    parser.add_argument("--executor", default="ray", choices=EXECUTORS,
                        help="ray (default), pool (concurrent.futures processes) or serial")
    parser.add_argument("--num-cpus", type=int, default=2,
                        help="CPUs of the local Ray / processes of the pool")
    parser.add_argument("--address", default=None,
                        help="an existing Ray cluster (e.g. auto, ray://host:10001)")
    parser.add_argument("--compare-pool", action="store_true",
                        help="run the grid from scratch on Ray (<out>/ray) and on a process "
                             "pool (<out>/pool) and compare their wall times")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        grid = SweepGrid(policies=args.policy, shields=args.shield, modes=args.mode,
                         currents=args.current, gammas=args.gamma, noises=args.noise,
                         epss=args.eps, n_agents=args.n_agents, episodes=args.episodes,
                         seed=args.seed, seeds_per_cell=args.seeds_per_cell,
                         scenario=args.scenario, max_time=args.max_time)
    except ValueError as err:
        parser.error(str(err))
    out = Path(args.out)
    if args.compare_pool:
        runs = compare_executors(grid, out, args.num_cpus, args.address, not args.no_progress)
    else:
        runs = [run_sweep(grid, out, args.executor, args.num_cpus, args.address,
                          not args.no_progress)]
    written = []
    for run in runs:
        written += write_report(run.results, run.as_dict(), run.out)
    print(markdown_table(table_rows(runs[0].results)))
    print(f"\n{'executor':8s} {'CPUs':>4s} {'cells run':>10s} {'episodes':>8s} {'wall s':>7s} "
          f"{'start-up s':>10s} {'cells own s':>11s} {'overhead s':>10s} {'load':>9s}")
    for run in runs:
        print(f"{run.executor:8s} {run.workers:4d} {run.cells_run:4d}/{run.cells:<5d} "
              f"{run.episodes_run:8d} {run.wall_s:7.1f} {run.startup_s:10.1f} "
              f"{run.cells_wall_s:11.1f} {run.overhead_s:10.1f} "
              f"{run.load_average[0]:4.1f},{run.load_average[1]:4.1f}")
    if args.compare_pool:
        timing = [run.as_dict() for run in runs]
        ratio = runs[0].wall_s / max(runs[1].wall_s, 1e-9)
        print(f"ray / pool wall time: {ratio:.2f}; overhead ray {runs[0].overhead_s:.1f} s, "
              f"pool {runs[1].overhead_s:.1f} s")
        (out / "executors.json").write_text(json.dumps(
            {"runs": timing, "ray_over_pool": ratio}, indent=1))
        written += [out / "executors.json", plot_wall_times(timing, out / "executors.png")]
    print("wrote:\n  " + "\n  ".join(str(p) for p in written))
    return runs


if __name__ == "__main__":
    main()
