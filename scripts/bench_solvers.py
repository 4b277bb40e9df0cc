"""Which solver ``solver="auto"`` should take by QP size: the shield filter's wall time with daqp
(a warm-started ``daqp.Model``, ``shields.solve.sessions.DaqpSession``) against piqp (its own sparse
API, ``shields.solve.sessions.PiqpSession``), the centralized QP, per N.

Two shield settings: ``clf`` (the paper's CLF row, as ``scripts.bench_shield``) and ``rl`` (the
training route's pure filter, ``agents.rl.train_config.RL_SHIELD``). Every (setting, N, solver)
case is a ``Shield`` stepped with random proposals in the same interleaved rounds
(``agents.bench.rounds``); the figures are the medians of ``report.solve_time`` (the filter) and
of the solver's own time.

Usage::

    python -m scripts.bench_solvers --out results/bench_solvers --n-agents 2 4 6 8 10

Writes ``<out>/bench_solvers.json`` and ``<out>/bench_solvers.png``; prints the table, the QP
size (variables) of each N and which solver is faster there.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import agents
import shields
from agents.bench import cli, output, rounds, stats
from agents.rl.train_config import RL_SHIELD

DEFAULTS = {"n_agents": ((2, 4, 6, 8, 10), (2, 4)), "steps": (1000, 30), "min_steps": (200, 30),
            "warmup": (30, 5), "rounds": (5, 2)}
SOLVERS = ("daqp", "piqp")
SETTINGS = ("clf", "rl")


class FilterCase(rounds.Case):
    """``Shield.step`` with ``solver`` forced, timed by the report's own clock."""

    def __init__(self, setting: str, n: int, solver: str, steps: int, warmup: int, seed: int):
        super().__init__(f"{setting} N={n} {solver}", steps, warmup)
        self.setting, self.n, self.solver, self.seed = setting, n, solver, seed

    def build(self) -> None:
        options = {"goal.row": "paper"} if self.setting == "clf" else dict(RL_SHIELD)
        self.env = shields.Shield(rounds.make_env(self.n, self.warmup + self.steps),
                                  shields.ShieldConfig.from_options(
                                      {**options, "solver": self.solver}))
        self.obs, _ = self.env.reset(seed=self.seed)
        self.policy = agents.RandomPolicy(self.seed)

    def run(self, count: int, timed: bool) -> None:
        env, filt, own = self.env, [], []
        for _ in range(count):
            self.obs, *_ = env.step(self.policy.predict(self.obs, env))
            filt.append(env.last_report.solve_time)
            own.append(env.last_report.solver_time)
        rounds.check_alive(env, self.n, self.label)
        if timed:
            self.add("filter", filt)
            self.add("solver", own)

    def stats(self) -> dict:
        return {"n_vars": self.env.structure.n_vars, "filter_us": self.summary("filter"),
                "solver_us": self.summary("solver"), **self.meta()}


def table(results: dict) -> str:
    lines = ["medians in us: filter = report.solve_time, own = the solver's reported time",
             f"{'setting':>7} {'N':>3} {'vars':>5} {'daqp':>7} {'own':>6} {'piqp':>7} {'own':>6}"
             f" {'piqp/daqp':>9} faster"]
    for setting, by_n in results.items():
        for n, r in by_n.items():
            d, p = r["daqp"], r["piqp"]
            ratio = stats.ratio(p["filter_us"]["median"], d["filter_us"]["median"])
            lines.append(
                f"{setting:>7} {n:>3} {d['n_vars']:>5} {stats.fmt(d['filter_us']['median']):>7}"
                f" {stats.fmt(d['solver_us']['median']):>6}"
                f" {stats.fmt(p['filter_us']['median']):>7}"
                f" {stats.fmt(p['solver_us']['median']):>6} {stats.fmt(ratio, '.2f'):>9} "
                f"{'daqp' if ratio and ratio > 1 else 'piqp'}")
    return "\n".join(lines)


def plot(results: dict):
    fig, axes = output.figure(len(results), (6.0 * len(results), 4.6))
    for ax, (setting, by_n) in zip(np.atleast_1d(axes), results.items()):
        ns = list(by_n)
        for solver, style in zip(SOLVERS, ("o-", "s-")):
            ax.plot(ns, [by_n[n][solver]["filter_us"]["median"] for n in ns], style,
                    label=f"filter, {solver}")
            ax.plot(ns, [by_n[n][solver]["solver_us"]["median"] for n in ns], style[0] + ":",
                    label=f"{solver} own time")
        output.log_axes_vs_n(ax, ns, "median wall time (us)", f"{setting}: filter by solver")
    return fig


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_solvers", __doc__, DEFAULTS)
    p.add_argument("--setting", nargs="+", choices=SETTINGS, default=list(SETTINGS),
                   help="shield settings (one or more): clf, the paper's CLF row; rl, the "
                        "training route's pure filter")
    args = cli.parse(p, argv, min_n=2)
    head = output.header("bench_solvers", "shield filter time by solver (daqp session vs piqp "
                         "session) and N", argv, args)
    cases = [FilterCase(setting, n, solver,
                        max(args.rounds, rounds.steps_for(n, args.steps, args.min_steps)),
                        args.warmup, args.seed)
             for setting in args.setting for n in args.n_agents for solver in SOLVERS]
    start = time.perf_counter()
    rounds.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    results: dict = {}
    for case in cases:
        results.setdefault(case.setting, {}).setdefault(case.n, {})[case.solver] = case.stats()
    print()
    print(table(results))
    print()
    result = {**head, "results": {s: {str(n): r for n, r in by_n.items()}
                                  for s, by_n in results.items()},
              "targets": {}, "method": {
                  "timer": "report.timings['filter'] and ['solver'] of each Shield.step",
                  "env": rounds.ENV_NOTE, "total_wall_s": time.perf_counter() - start},
              "versions": output.versions("daqp", "piqp", "numba")}
    return output.finish(args, result, lambda: plot(results))


if __name__ == "__main__":
    sys.exit(main())
