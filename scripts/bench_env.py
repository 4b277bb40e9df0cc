"""Wall time per ``env.step`` of the unshielded env, against PettingZoo's mpe2 ``simple_spread_v3``.

Ours: ``marine_env.parallel_env`` at N = 2, 4, 8, 16, 32, 64 (scenario ``paper`` at N = 4,
``random`` otherwise). Reference: ``mpe2.simple_spread_v3.parallel_env(continuous_actions=True)``
at N = 3 and 8. All are timed in the same interleaved rounds (``scripts.timing``). Actions are
drawn beforehand (uniform in each agent's Box), each ``env.step`` is timed alone with
``time.perf_counter_ns``, and no episode ends during timing.

Targets: ``median ours(N=4) <= 100 us`` and ``median mpe2(N=3) / median ours(N=4) >= 2.5``.

Usage::

    python -m scripts.bench_env --out results/bench_env          # full run, ~10-20 s
    python -m scripts.bench_env --out /tmp/bench --quick         # smoke run (N = 2, 4; mpe2 N = 3)

Writes ``<out>/bench_env.json`` and ``<out>/bench_env.png`` (step time vs N). ``--strict`` exits
with status 1 when a target fails.
"""

from __future__ import annotations

import sys
import time
from itertools import islice

import numpy as np

from scripts import timing

DEFAULTS = {"n_agents": ((2, 4, 8, 16, 32, 64), (2, 4)), "steps": (3000, 30),
            "min_steps": (200, 30), "warmup": (100, 5), "rounds": (10, 2)}
MPE_N, QUICK_MPE_N = (3, 8), (3,)
OURS_N, MPE_RATIO_N = 4, 3
N4_TARGET_US = 100.0  # median ours(N=4), at most
RATIO_TARGET = 2.5  # median mpe2(N=3) / median ours(N=4), at least


class EnvCase(timing.Case):
    """``env.step`` of our env (``kind="ours"``) or of mpe2's simple_spread (``"mpe2"``)."""

    def __init__(self, kind: str, n: int, steps: int, warmup: int, seed: int) -> None:
        super().__init__(f"{'marine_env' if kind == 'ours' else 'mpe2'} N={n}", steps, warmup)
        self.kind, self.n, self.seed = kind, n, seed
        self.scenario = timing.scenario_for(n) if kind == "ours" else "-"

    def build(self) -> None:
        total = self.warmup + self.steps
        if self.kind == "ours":
            self.env = timing.make_env(self.n, total)
        else:
            simple_spread_v3 = timing.require_bench("mpe2.simple_spread_v3")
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
        timing.check_alive(self.env, self.n, self.label)
        if timed:
            self.add("step", times)

    def stats(self) -> dict:
        return {"n_agents": self.n, "scenario": self.scenario, "step_us": self.summary("step"),
                **self.meta()}


def table(rows: list[dict]) -> str:
    head = (f"{'env':<22}{'N':>4}  {'scenario':<9}{'steps':>6}{'median us':>11}{'p99 us':>10}"
            f"{'round medians us':>22}")
    lines = [head, "-" * len(head)]
    for r in rows:
        s = r["step_us"]
        name = "marine_env (ours)" if r["kind"] == "ours" else "mpe2 simple_spread_v3"
        spread = f"{min(s['round_medians']):.1f}-{max(s['round_medians']):.1f}"
        lines.append(f"{name:<22}{r['n_agents']:>4}  {r['scenario']:<9}{s['n']:>6}"
                     f"{s['median']:>11.1f}{s['p99']:>10.1f}{spread:>22}")
    return "\n".join(lines)


def plot(rows: list[dict], ratio: float | None):
    fig, ax = timing.figure(1, (7.0, 5.2))
    for kind, name, color in (("ours", "marine_env (ours)", "tab:blue"),
                              ("mpe2", "mpe2 simple_spread_v3 (continuous)", "tab:orange")):
        mine = [r for r in rows if r["kind"] == kind]
        if mine:
            n = [r["n_agents"] for r in mine]
            ax.plot(n, [r["step_us"]["median"] for r in mine], "o-", color=color,
                    label=f"{name}: median")
            ax.plot(n, [r["step_us"]["p99"] for r in mine], "v--", color=color, alpha=0.6, lw=1,
                    label=f"{name}: p99")
    ax.axhline(N4_TARGET_US, color="tab:green", ls=":", lw=1.2,
               label=f"target: ours N={OURS_N} median <= {N4_TARGET_US:g} us")
    title = "env.step wall time vs N"
    if ratio is not None:
        title += f"   (mpe2 N={MPE_RATIO_N} / ours N={OURS_N} = {ratio:.2f}x)"
    timing.log_axes_vs_n(ax, sorted({r["n_agents"] for r in rows}),
                         "wall time per env.step (us)", title)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = timing.parser("bench_env", __doc__, DEFAULTS)
    p.add_argument("--mpe-n", type=int, nargs="*",
                   help=f"mpe2 simple_spread N (default {' '.join(map(str, MPE_N))}; quick "
                        f"{' '.join(map(str, QUICK_MPE_N))}; none given: skip mpe2)")
    args = timing.parse(p, argv, min_n=1)
    if args.mpe_n is None:
        args.mpe_n = list(QUICK_MPE_N if args.quick else MPE_N)
    head = timing.header("bench_env", "wall time per env.step, unshielded marine_env vs mpe2 "
                         "simple_spread_v3", argv, args)

    def case(kind: str, n: int) -> EnvCase:
        steps = max(args.rounds, timing.steps_for(n, args.steps, args.min_steps))
        return EnvCase(kind, n, steps, args.warmup, args.seed)

    cases = ([case("ours", n) for n in args.n_agents]
             + [case("mpe2", n) for n in dict.fromkeys(args.mpe_n)])
    wall = timing.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    rows = [{"kind": c.kind, **c.stats()} for c in cases]

    by = {(c.kind, c.n): c for c in cases}
    ours, mpe = by.get(("ours", OURS_N)), by.get(("mpe2", MPE_RATIO_N))
    n4 = ours.summary("step")["median"] if ours else None
    ratio = per_round = None
    if ours and mpe:
        ratio = timing.ratio(mpe.summary("step")["median"], n4)
        per_round = [a / b for a, b in zip(mpe.round_medians["step"],
                                           ours.round_medians["step"])]
    targets = {
        "ours_n4_median_us": timing.target(f"ours N={OURS_N} median", n4, N4_TARGET_US, "max",
                                           "us"),
        "ratio_mpe2_n3_over_ours_n4": timing.target(f"mpe2(N={MPE_RATIO_N}) / ours(N={OURS_N})",
                                                    ratio, RATIO_TARGET, "min"),
    }
    targets["ratio_mpe2_n3_over_ours_n4"]["per_round"] = per_round

    result = {
        **head,
        "method": {
            "timer": "time.perf_counter_ns around each env.step",
            "actions": "uniform in each agent's action Box, drawn before timing",
            "ours": timing.ENV_NOTE,
            "mpe2": "mpe2.simple_spread_v3.parallel_env(N=N, continuous_actions=True, "
                    "max_cycles past the steps run), reset(seed=seed)",
            "total_wall_s": wall},
        "results": rows,
        "targets": targets,
        "versions": timing.versions("numba", "pettingzoo", "gymnasium", "mpe2"),
    }
    print()
    print(table(rows))
    if per_round:
        print(f"mpe2(N={MPE_RATIO_N}) / ours(N={OURS_N}) per round: "
              f"{min(per_round):.2f}-{max(per_round):.2f}")
    print()
    return timing.finish(args, result, lambda: plot(rows, ratio))


if __name__ == "__main__":
    sys.exit(main())
