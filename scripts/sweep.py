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

import json

from agents import cli_args
from agents.sweep.cells import MODES, POLICY_NAMES, SHIELDS, SweepGrid
from agents.sweep.executors import EXECUTORS, compare_executors, run_sweep
from agents.sweep.report import markdown_table, plot_wall_times, table_rows, write_report


def main(argv: list[str] | None = None):
    parser = cli_args.parser("sweep", __doc__)
    cli_args.add(parser, "policy", ["random"], many=True, choices=POLICY_NAMES,
                 note="ppo: the shipped one, needs the rl extra")
    cli_args.add(parser, "shield", SHIELDS, many=True, choices=SHIELDS,
                 note="none: the bare env; filter: Shield(clf=False); full: Shield()")
    cli_args.add(parser, "mode", ["centralized"], many=True, choices=MODES)
    cli_args.add(parser, "current", ["adversarial"], many=True)
    cli_args.add(parser, "gamma", [0.5], many=True)
    cli_args.add(parser, "noise", ["adversarial"], many=True)
    cli_args.add(parser, "eps", [0.2], many=True)
    cli_args.add(parser, "n-agents", [4], many=True)
    cli_args.add(parser, "episodes", 20)
    cli_args.add(parser, "seed", 20000, note="held out: the tests use seeds below 200")
    parser.add_argument("--episodes-per-cell", type=int, default=5,
                        help="episodes per cell (the unit of work and of resuming)")
    cli_args.add(parser, "scenario", "random")
    cli_args.add(parser, "max-time", help="episode length, s (default: the env's, T_bar + 10)")
    parser.add_argument("--executor", default="ray", choices=EXECUTORS,
                        help="ray, pool (concurrent.futures processes) or serial")
    parser.add_argument("--num-cpus", type=int, default=2,
                        help="CPUs of the local Ray / processes of the pool")
    parser.add_argument("--address", default=None,
                        help="an existing Ray cluster, e.g. auto or ray://host:10001 (default: an "
                             "embedded local Ray)")
    parser.add_argument("--compare-pool", action="store_true",
                        help="run the grid from scratch on Ray (<out>/ray) and on a process "
                             "pool (<out>/pool) and compare their wall times")
    args = parser.parse_args(argv)
    try:
        grid = SweepGrid(policies=args.policy, shields=args.shield, modes=args.mode,
                         currents=args.current, gammas=args.gamma, noises=args.noise,
                         epss=args.eps, n_agents=args.n_agents, episodes=args.episodes,
                         seed=args.seed, seeds_per_cell=args.episodes_per_cell,
                         scenario=args.scenario, max_time=args.max_time)
    except ValueError as err:
        parser.error(str(err))
    out = args.out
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
