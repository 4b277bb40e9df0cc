"""Wall time per ``env.step`` of the unshielded env against N (to 1024), against PettingZoo's mpe2
``simple_spread_v3``, and the reset time of the large scenarios.

Ours: ``marine_env.parallel_env`` at N = 4, 16, 64, 256, 1024 (scenario ``paper`` at N = 4,
``random`` and ``circle_swap`` otherwise); the pair report's two paths (every pair, or the pairs
of ``marine_env.reach``; ``--pair-n``) side by side, which sets ``env.FULL_PAIRS_MAX_N``.
Reference: ``mpe2.simple_spread_v3.parallel_env(continuous_actions=True)`` at N = 3 and 8. All
step timings share the same interleaved rounds (``agents.bench.rounds``). Actions are drawn
beforehand (uniform in each agent's Box), each ``env.step`` is timed alone with
``time.perf_counter_ns``, and no episode ends during timing. Reset: ``env.reset(seed)`` of
``random`` and ``circle_swap`` over ``--reset-seeds`` seeds from 20000, timed alone.

Targets: ``median ours(N=4) <= 100 us``, ``median mpe2(N=3) / median ours(N=4) >= 2.5``,
``median step random N=1024 <= 20 ms``, ``slowest random reset N=1024 <= 2 s``.

Usage::

    python -m scripts.bench_env --out results/bench_env          # full run, a few minutes
    python -m scripts.bench_env --out results/smoke --quick      # smoke run (N = 2, 4; mpe2 N = 3)

Writes ``<out>/bench_env.json`` and ``<out>/bench_env.png`` (step and reset time vs N, log-log).
``--strict`` exits with status 1 when a target fails.
"""

from __future__ import annotations

import sys
import time
from itertools import islice

import numpy as np
from tqdm import tqdm

import marine_env
from agents.bench import cli, output, rounds, stats
from marine_env.env import FULL_PAIRS_MAX_N

DEFAULTS = {"n_agents": ((4, 16, 64, 256, 1024), (2, 4)), "steps": (3000, 30),
            "min_steps": (200, 30), "warmup": (100, 5), "rounds": (10, 2)}
MPE_N, QUICK_MPE_N = (3, 8), (3,)
PAIR_N, QUICK_PAIR_N = (64, 256, 512, 1024), ()
LARGE = ("random", "circle_swap")  # the scenarios timed for N > 4
RESET_SEEDS, QUICK_RESET_SEEDS = 20, 2
OURS_N, MPE_RATIO_N, SCALE_N = 4, 3, 1024
N4_TARGET_US = 100.0  # median ours(N=4), at most
RATIO_TARGET = 2.5  # median mpe2(N=3) / median ours(N=4), at least
STEP_1024_TARGET_MS = 20.0  # median step, random scenario, N = 1024, at most
RESET_1024_TARGET_S = 2.0  # slowest reset of the random scenario at N = 1024, at most


class EnvCase(rounds.Case):
    """``env.step`` of our env (``kind="ours"``) or of mpe2's simple_spread (``"mpe2"``)."""

    def __init__(self, kind: str, n: int, steps: int, warmup: int, seed: int,
                 scenario: str | None = None, pairs: str = "auto") -> None:
        ours = kind == "ours"
        self.scenario = (scenario or rounds.scenario_for(n)) if ours else "-"
        label = f"marine_env {self.scenario} N={n}" if ours else f"mpe2 N={n}"
        super().__init__(label + ("" if pairs == "auto" else f" pairs={pairs}"), steps, warmup)
        self.kind, self.n, self.seed, self.pairs = kind, n, seed, pairs

    def build(self) -> None:
        total = self.warmup + self.steps
        if self.kind == "ours":
            self.env = marine_env.parallel_env(n_agents=self.n, scenario=self.scenario,
                                               max_time=0.1 * (total + 100))
            if self.pairs != "auto":
                self.env.unwrapped.limit_pairs = self.pairs == "reach"
        else:
            simple_spread_v3 = rounds.require_bench("mpe2.simple_spread_v3")
            self.env = simple_spread_v3.parallel_env(N=self.n, continuous_actions=True,
                                                     max_cycles=2 * (total + 100))
        self.env.reset(seed=self.seed)
        agents = list(self.env.agents)
        space = self.env.action_space(agents[0])
        rng = np.random.default_rng([self.seed, self.kind == "mpe2", self.n])
        draws = rng.uniform(np.broadcast_to(space.low, space.shape),
                            np.broadcast_to(space.high, space.shape),
                            size=(total, len(agents), *space.shape)).astype(space.dtype)
        self.actions = iter([dict(zip(agents, d)) for d in draws])

    def run(self, count: int, timed: bool) -> None:
        step, clock, times = self.env.step, time.perf_counter_ns, []
        for action in islice(self.actions, count):
            t0 = clock()
            step(action)
            times.append((clock() - t0) / 1e9)
        rounds.check_alive(self.env, self.n, self.label)
        if timed:
            self.add("step", times)

    def stats(self) -> dict:
        return {"n_agents": self.n, "scenario": self.scenario, "pairs": self.pairs,
                "step_us": self.summary("step"), **self.meta()}


def table(rows: list[dict]) -> str:
    head = (f"{'env':<22}{'N':>5}  {'scenario':<12}{'pairs':<6}{'steps':>6}{'median us':>11}"
            f"{'p99 us':>10}{'round medians us':>22}")
    lines = [head, "-" * len(head)]
    for r in rows:
        s = r["step_us"]
        name = "marine_env (ours)" if r["kind"] == "ours" else "mpe2 simple_spread_v3"
        spread = f"{min(s['round_medians']):.1f}-{max(s['round_medians']):.1f}"
        lines.append(f"{name:<22}{r['n_agents']:>5}  {r['scenario']:<12}{r['pairs']:<6}"
                     f"{s['n']:>6}{s['median']:>11.1f}{s['p99']:>10.1f}{spread:>22}")
    return "\n".join(lines)


def time_resets(ns: list[int], seeds: int, progress: bool) -> list[dict]:
    """``env.reset(seed)`` of each large scenario at each N over ``seeds`` seeds from 20000."""
    rows = []
    cells = [(sc, n) for sc in LARGE for n in ns if n > 4]
    with tqdm(total=len(cells) * seeds, unit="reset", disable=not progress,
              file=sys.stderr) as bar:
        for sc, n in cells:
            env = marine_env.parallel_env(n_agents=n, scenario=sc)
            times = []
            for seed in range(20000, 20000 + seeds):
                t0 = time.perf_counter()
                env.reset(seed=seed)
                times.append(time.perf_counter() - t0)
                bar.update(1)
            env.close()
            rows.append({"scenario": sc, "n_agents": n, "seeds": seeds,
                         "median_s": float(np.median(times)), "max_s": float(max(times))})
    return rows


def reset_table(rows: list[dict]) -> str:
    head = f"{'reset':<14}{'N':>5}{'seeds':>7}{'median s':>11}{'max s':>9}"
    lines = [head, "-" * len(head)]
    lines += [f"{r['scenario']:<14}{r['n_agents']:>5}{r['seeds']:>7}{r['median_s']:>11.3f}"
              f"{r['max_s']:>9.3f}" for r in rows]
    return "\n".join(lines)


def plot(rows: list[dict], resets: list[dict], ratio: float | None):
    fig, (ax, ax_reset) = output.figure(2, (12.0, 5.4))
    series = [("ours", sc, "auto", f"marine_env {sc}", color) for sc, color in
              (("paper", "tab:green"), ("random", "tab:blue"), ("circle_swap", "tab:purple"))]
    series += [("ours", "random", p, f"random, pairs={p}", c) for p, c in
               (("all", "tab:gray"), ("reach", "tab:red"))]
    series.append(("mpe2", "-", "auto", "mpe2 simple_spread_v3 (continuous)", "tab:orange"))
    for kind, sc, pairs, name, color in series:
        mine = [r for r in rows if (r["kind"], r["scenario"], r["pairs"]) == (kind, sc, pairs)]
        if sc == "random" and pairs == "auto":  # the N = 4 point of the sweep is 'paper'
            mine = [r for r in rows if r["kind"] == "ours" and r["pairs"] == "auto"
                    and r["scenario"] in ("paper", "random")]
        if mine:
            n = [r["n_agents"] for r in mine]
            ax.plot(n, [r["step_us"]["median"] for r in mine], "o-", color=color,
                    label=f"{name}: median", lw=1 if pairs != "auto" else 1.6)
            ax.plot(n, [r["step_us"]["p99"] for r in mine], "v--", color=color, alpha=0.5, lw=1,
                    label=f"{name}: p99")
    ax.axhline(N4_TARGET_US, color="tab:green", ls=":", lw=1.2,
               label=f"target: ours N={OURS_N} median <= {N4_TARGET_US:g} us")
    ax.axhline(STEP_1024_TARGET_MS * 1e3, color="tab:blue", ls=":", lw=1.2,
               label=f"target: random N={SCALE_N} median <= {STEP_1024_TARGET_MS:g} ms")
    title = "env.step wall time vs N"
    if ratio is not None:
        title += f"   (mpe2 N={MPE_RATIO_N} / ours N={OURS_N} = {ratio:.2f}x)"
    output.log_axes_vs_n(ax, sorted({r["n_agents"] for r in rows}),
                         "wall time per env.step (us)", title)
    for sc, color in (("random", "tab:blue"), ("circle_swap", "tab:purple")):
        mine = [r for r in resets if r["scenario"] == sc]
        if mine:
            n = [r["n_agents"] for r in mine]
            ax_reset.plot(n, [r["median_s"] for r in mine], "o-", color=color,
                          label=f"{sc}: median")
            ax_reset.plot(n, [r["max_s"] for r in mine], "v--", color=color, alpha=0.5,
                          label=f"{sc}: max")
    ax_reset.axhline(RESET_1024_TARGET_S, color="tab:blue", ls=":", lw=1.2,
                     label=f"target: random N={SCALE_N} max <= {RESET_1024_TARGET_S:g} s")
    output.log_axes_vs_n(ax_reset, sorted({r["n_agents"] for r in resets}) or [SCALE_N],
                         "env.reset(seed) wall time (s)", "reset time vs N")
    return fig


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_env", __doc__, DEFAULTS)
    p.add_argument("--mpe-n", type=int, nargs="*",
                   help="mpe2 simple_spread N (none given: skip mpe2) (default: "
                        f"{' '.join(map(str, MPE_N))}; quick: {' '.join(map(str, QUICK_MPE_N))})")
    p.add_argument("--pair-n", type=int, nargs="*",
                   help="N at which both pair-report paths are timed (default: "
                        f"{' '.join(map(str, PAIR_N))}; quick: none)")
    p.add_argument("--reset-seeds", type=int,
                   help=f"seeds per reset timing (default: {RESET_SEEDS}; quick: "
                        f"{QUICK_RESET_SEEDS})")
    args = cli.parse(p, argv, min_n=1)
    if args.mpe_n is None:
        args.mpe_n = list(QUICK_MPE_N if args.quick else MPE_N)
    if args.pair_n is None:
        args.pair_n = list(QUICK_PAIR_N if args.quick else PAIR_N)
    if args.reset_seeds is None:
        args.reset_seeds = QUICK_RESET_SEEDS if args.quick else RESET_SEEDS
    head = output.header("bench_env", "wall time per env.step, unshielded marine_env vs mpe2 "
                         "simple_spread_v3", argv, args)

    def case(kind: str, n: int, scenario: str | None = None, pairs: str = "auto") -> EnvCase:
        steps = max(args.rounds, rounds.steps_for(n, args.steps, args.min_steps))
        return EnvCase(kind, n, steps, args.warmup, args.seed, scenario, pairs)

    ours = [case("ours", n) if n == OURS_N else case("ours", n, sc)
            for n in args.n_agents for sc in (LARGE if n != OURS_N else ("paper",))]
    cases = (ours + [case("ours", n, "random", p) for n in args.pair_n for p in ("all", "reach")]
             + [case("mpe2", n) for n in dict.fromkeys(args.mpe_n)])
    wall = rounds.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    rows = [{"kind": c.kind, **c.stats()} for c in cases]
    resets = time_resets(args.n_agents, args.reset_seeds, not args.no_progress)

    by = {(c.kind, c.n): c for c in cases if c.pairs == "auto" and c.scenario != "circle_swap"}
    ours, mpe = by.get(("ours", OURS_N)), by.get(("mpe2", MPE_RATIO_N))
    n4 = ours.summary("step")["median"] if ours else None
    ratio = per_round = None
    if ours and mpe:
        ratio = stats.ratio(mpe.summary("step")["median"], n4)
        per_round = [a / b for a, b in zip(mpe.round_medians["step"],
                                           ours.round_medians["step"])]
    targets = {
        "ours_n4_median_us": stats.target(f"ours N={OURS_N} median", n4, N4_TARGET_US, "max",
                                           "us"),
        "ratio_mpe2_n3_over_ours_n4": stats.target(f"mpe2(N={MPE_RATIO_N}) / ours(N={OURS_N})",
                                                    ratio, RATIO_TARGET, "min"),
    }
    targets["ratio_mpe2_n3_over_ours_n4"]["per_round"] = per_round
    big = by.get(("ours", SCALE_N))
    reset_big = [r["max_s"] for r in resets if (r["scenario"], r["n_agents"]) == ("random",
                                                                                 SCALE_N)]
    targets["step_random_n1024_median_ms"] = stats.target(
        f"random N={SCALE_N} step median", big.summary("step")["median"] / 1e3 if big else None,
        STEP_1024_TARGET_MS, "max", "ms")
    targets["reset_random_n1024_max_s"] = stats.target(
        f"random N={SCALE_N} reset, slowest of {args.reset_seeds}",
        reset_big[0] if reset_big else None, RESET_1024_TARGET_S, "max", "s")
    crossover = [{"n_agents": n, **{p: next(c.summary("step")["median"] for c in cases
                                            if (c.n, c.pairs) == (n, p))
                                    for p in ("all", "reach")}} for n in args.pair_n]

    result = {
        **head,
        "method": {
            "timer": "time.perf_counter_ns around each env.step",
            "actions": "uniform in each agent's action Box, drawn before timing",
            "ours": rounds.ENV_NOTE,
            "mpe2": "mpe2.simple_spread_v3.parallel_env(N=N, continuous_actions=True, "
                    "max_cycles past the steps run), reset(seed=seed)",
            "resets": "env.reset(seed) for seeds 20000.., env built once per (scenario, N)",
            "total_wall_s": wall},
        "results": rows,
        "resets": resets,
        "pair_paths_median_us": crossover,
        "full_pairs_max_n": FULL_PAIRS_MAX_N,
        "targets": targets,
        "versions": output.versions("numba", "pettingzoo", "gymnasium", "mpe2"),
    }
    print()
    print(table(rows))
    if per_round:
        print(f"mpe2(N={MPE_RATIO_N}) / ours(N={OURS_N}) per round: "
              f"{min(per_round):.2f}-{max(per_round):.2f}")
    print()
    print(reset_table(resets))
    if crossover:
        print("\npair report paths (random scenario), median us: every pair / reach-limited")
        for c in crossover:
            print(f"  N={c['n_agents']:>5}: {c['all']:>10.1f} / {c['reach']:>10.1f}  "
                  f"({c['all'] / c['reach']:.2f}x)")
        print(f"  env.FULL_PAIRS_MAX_N = {FULL_PAIRS_MAX_N} (every pair at N <= it)")
    print()
    return output.finish(args, result, lambda: plot(rows, resets, ratio))


if __name__ == "__main__":
    sys.exit(main())
