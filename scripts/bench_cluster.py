"""``python -m scripts.bench_cluster``: what the decentralized shield's neighbourhood re-solve
(``ShieldConfig.cluster.resolve``, ``shields.strategies.cluster``) costs on the steps where it runs.

Dense cell: N vessels in the random scenario, random proposals, an adversarial current and
uniform noise; the decentralized shield with the re-solve on and off, episodes alternated on
the same seeds (``agents.bench.step_timings``), one setting per ``--hops`` (``cluster.hops``; a
value >= N takes each seed's whole connected component) and ``--cluster-solver``
(``cluster.solver``). Per setting: the filter time on every step, on the fallback steps and on
the re-solved steps, and the re-solve's own time there.

    python -m scripts.bench_cluster --out results/bench_cluster
    python -m scripts.bench_cluster --n-agents 16 --eps 0.2 --cluster-solver batch piqp

Writes ``<out>/bench_cluster.json`` and ``<out>/bench_cluster.png``.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

import marine_env
from agents import RandomPolicy, cli_args
from agents.bench import output, stats
from agents.bench.step_timings import episode_step_timings, split_summary
from shields import Shield

OFF = "re-solve off"


def settings(hops: list[int], solvers: tuple[str, ...] = ("auto",)) -> dict[str, dict]:
    """Shield options per setting name: the re-solve off, then on with each ``hops`` and each
    of the re-solve's ``solvers`` (``cluster.solver``; named in the setting unless only auto)."""
    def name(h, solver):
        return f"hops {h}" if tuple(solvers) == ("auto",) else f"hops {h} {solver}"
    return {OFF: {"cluster": {"resolve": False}},
            **{name(h, s): {"cluster": {"resolve": True, "hops": h, "solver": s}}
               for h in hops for s in solvers}}
ROWS = ("filter_all", "filter_fallback", "filter_clustered", "cluster_clustered")


def table(results: dict) -> str:
    head = (f"{'setting':>13} {'steps':>6} {'fallb.':>6} {'re-sol.':>7} "
            + " ".join(f"{k + ' med/p90':>24}" for k in ROWS))
    lines = ["times in us (median / p90): filter_*: report.solve_time on all / fallback / "
             "re-solved steps; cluster_clustered: the re-solve itself", head, "-" * len(head)]
    for name, r in results.items():
        cells = [f"{stats.fmt(r[k]['median'])} / {stats.fmt(r[k].get('p90'))}" for k in ROWS]
        lines.append(f"{name:>13} {r['steps']:>6} {r['fallback_steps']:>6} "
                     f"{r['clustered_steps']:>7} " + " ".join(f"{c:>24}" for c in cells))
    return "\n".join(lines)


def plot(records: dict):
    fig, (ax1, ax2) = output.figure(2, (12.0, 4.6))
    for name, recs in records.items():
        filt = np.concatenate([r["filter"] for r in recs]) * 1e3
        fallback = np.concatenate([r["fallback"] for r in recs]).astype(bool)
        ax1.hist(filt[fallback], bins=40, alpha=0.5, label=f"{name}: fallback steps")
        clustered = np.concatenate([r["clustered"] for r in recs]).astype(bool)
        if clustered.any():
            cluster = np.concatenate([r["cluster"] for r in recs])[clustered] * 1e3
            ax2.hist(cluster, bins=40, alpha=0.7, label=f"{name}: re-solve time")
    ax1.set(xlabel="filter time (ms)", ylabel="steps", title="filter time on fallback steps")
    ax2.set(xlabel="re-solve time (ms)", ylabel="steps", title="the re-solve on its steps")
    for ax in (ax1, ax2):
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = cli_args.parser("bench_cluster", __doc__)
    cli_args.add(parser, "n-agents", 64)
    cli_args.add(parser, "episodes", 6)
    cli_args.add(parser, "seed", 20000)
    cli_args.add(parser, "current", "adversarial")
    cli_args.add(parser, "gamma", 0.5)
    cli_args.add(parser, "eps", 0.0, note="uniform noise")
    cli_args.add(parser, "max-time", 20.0)
    parser.add_argument("--hops", type=int, nargs="+", default=[1],
                        help="ShieldConfig.cluster.hops of the settings with the re-solve on "
                             "(one or more)")
    parser.add_argument("--cluster-solver", nargs="+", default=["auto"],
                        help="ShieldConfig.cluster.solver of the settings with the re-solve on "
                             "(one or more; e.g. auto batch piqp: the block solver against piqp)")
    parser.set_defaults(strict=False)  # no targets to judge (agents.bench.output.finish)
    args = parser.parse_args(argv)
    head = output.header("bench_cluster", "the neighbourhood re-solve's cost", argv, args)

    envs = {name: Shield(marine_env.parallel_env(
        n_agents=args.n_agents, scenario="random", current=args.current, gamma=args.gamma,
        noise="uniform" if args.eps > 0 else "none", eps=args.eps, max_time=args.max_time),
        mode="decentralized", **options)
        for name, options in settings(args.hops, tuple(args.cluster_solver)).items()}
    records = {name: [] for name in envs}
    start = time.perf_counter()
    runs = [(seed, name) for seed in range(args.seed, args.seed + args.episodes)
            for name in envs]
    for seed, name in tqdm(runs, disable=args.no_progress, desc="episodes"):
        records[name].append(episode_step_timings(envs[name], RandomPolicy(seed), seed))
    results = {name: split_summary(recs, stats.summary) for name, recs in records.items()}
    result = {**head, "method": {"timer": "report.timings of every Shield.step",
                                 "total_wall_s": time.perf_counter() - start},
              "results": results, "targets": {},
              "versions": output.versions("numba", "piqp", "scipy")}
    print()
    print(table(results))
    print()
    return output.finish(args, result, lambda: plot(records))


if __name__ == "__main__":
    raise SystemExit(main())
