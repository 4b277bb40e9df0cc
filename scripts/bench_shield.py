"""Wall time of the shielded step (``shields.Shield``) against the unshielded env and a cvxpy
``Parameter`` formulation of the same QP.

At N = 2, 4, 8, 16, 32, 64 (scenario ``paper`` at N = 4, ``random`` otherwise) three cases per N
run in the same interleaved rounds (``agents.bench.rounds``; compilation and calibration happen
in the warm-up):

- ``shield``: ``Shield(parallel_env(...))`` stepped with the policy's proposals; per step the
  wall time of ``env.step``, the filter's ``report.solve_time`` and its split
  ``report.timings`` (rows, assembly, solve = solver call + residual check, certify, solver =
  the QP solver's own run time (daqp at small N under solver='auto', piqp above), info = the
  info dicts).
- ``plain``: ``parallel_env(...)`` stepped with the same kind of proposals.
- ``cvxpy``: the same QP as one ``cvxpy.Problem`` with ``Parameter``s (:class:`CvxpyCase`),
  solved by ``cp.PIQP`` with the shield's piqp settings, on QPs the shield met (rows recomputed
  untimed); only the parameter update and ``problem.solve`` are timed, and each solution is
  compared with the shield's.

Targets (medians): at N = 4, filter <= 200 us, shielded step <= 3x the unshielded step, cvxpy /
filter >= 20, filter / the solver's own time <= 3; at N = 64, shielded step <= 25 ms.

Usage::

    python -m scripts.bench_shield --out results/bench_shield        # full run, ~1-2 min
    python -m scripts.bench_shield --out results/smoke --quick       # smoke run (N = 2, 4)
    python -m scripts.bench_shield --mode centralized decentralized --n-agents 16 64 256 1024
        # time vs N per strategy (agents.bench.shield_modes)

Writes ``<out>/bench_shield.json`` and ``<out>/bench_shield.png``; ``--strict`` exits with
status 1 when a target fails.
"""

from __future__ import annotations

import sys

import numpy as np

from agents import cli_args
from agents.bench import cli, output, rounds, shield_modes, stats
from agents.bench.shield_cases import CHECKS, SPLIT_KEYS, CvxpyCase, StepCase

DEFAULTS = {"n_agents": ((2, 4, 8, 16, 32, 64), (2, 4)), "steps": (2000, 30),
            "min_steps": (100, 30), "warmup": (30, 5), "rounds": (10, 2)}
CVXPY_STEPS = ((8, 200), (16, 50), (10**9, 10))  # (largest N, timed cvxpy solves); quick 10
CVXPY_WARMUP = 2


def med(figures: dict | None, key: str) -> float | None:
    return figures[key]["median"] if figures and key in figures else None


def table(results: dict) -> str:
    cols = (("step", "shield", "step_us"), ("p99", "shield", "step_us"),
            ("plain", "plain", "step_us"), ("p99", "plain", "step_us"),
            ("filter", "shield", "filter_us"), ("p99", "shield", "filter_us"),
            *((name, "shield", f"{k}_us") for name, k in zip(
                ("rows", "assem", "solve", "cert", "solver", "info"), SPLIT_KEYS)),
            ("cvxpy", "cvxpy", "total_us"), ("p99", "cvxpy", "total_us"))
    head = (f"{'N':>3} {'steps':>5} " + " ".join(f"{c[0]:>7}" for c in cols)
            + f" {'(n)':>4} {'|da|':>6} {'sh/pl':>5} {'cv/fi':>5} {'fi/sv':>5}")
    lines = ["medians (p99 where named) in us; step/plain: env.step shielded/unshielded; "
             "filter = report.solve_time; cvxpy = parameter update + problem.solve",
             head, "-" * len(head)]
    for n, r in results.items():
        cells = [stats.fmt(r[who][key]["p99" if name == "p99" else "median"])
                 for name, who, key in cols]
        da = r["cvxpy"]["max_action_diff"]
        lines.append(f"{n:>3} {r['shield']['step_us']['n']:>5} "
                     + " ".join(f"{c:>7}" for c in cells)
                     + f" {r['cvxpy']['total_us']['n']:>4} {stats.fmt(da, '.0e'):>6}"
                     + "".join(f" {stats.fmt(v, '.1f'):>5}" for v in r["ratios"].values()))
    return "\n".join(lines)


def plot(results: dict, judged: dict):
    fig, (ax1, ax2) = output.figure(2, (13.0, 5.4))
    ns, x = list(results), np.arange(len(results))
    parts = (("rows", "rows", "tab:blue"), ("assembly", "assembly", "tab:cyan"),
             ("solver", "solver (piqp own)", "tab:red"),
             ("solve_overhead", "solve overhead (session call, residual check)", "tab:orange"),
             ("certify", "certify", "tab:purple"), ("info", "info dicts", "tab:olive"),
             ("env_wrapper", "env physics + wrapper", "tab:gray"))
    share = np.array([[med(results[n]["shield"], f"{k}_us") or 0.0 for n in ns]
                      for k, _, _ in parts])
    share = 100.0 * share / np.maximum(share.sum(axis=0), 1e-12)
    for (_, name, color), values, bottom in zip(parts, share, np.cumsum(share, 0) - share):
        ax1.bar(x, values, bottom=bottom, color=color, label=name, width=0.7)
    ax1.set_xticks(x, [str(n) for n in ns])
    ax1.set(xlabel="number of agents N", ylabel="share of the median shielded step (%)",
            ylim=(0, 100))
    ax1.set_title("split of the shielded env.step (medians)", fontsize=10)
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
               frameon=False)
    lines = (("shielded env.step", "shield", "step", "k", "o-"),
             ("unshielded env.step", "plain", "step", "tab:gray", "s-"),
             ("shield filter (report.solve_time)", "shield", "filter", "tab:blue", "o-"),
             ("  rows", "shield", "rows", "tab:blue", ".:"),
             ("  solve (session call + residual check)", "shield", "solve", "tab:orange", ".:"),
             ("  piqp own time", "shield", "solver", "tab:red", ".:"),
             ("  info dicts", "shield", "info", "tab:olive", ".:"),
             ("cvxpy Parameters: update + solve", "cvxpy", "total", "tab:green", "D-"))
    for name, who, key, color, style in lines:
        pts = [(n, med(results[n][who], f"{key}_us")) for n in ns]
        pts = [(n, v) for n, v in pts if v]
        if pts:
            ax2.plot(*zip(*pts), style, color=color, label=name, lw=1.2, ms=4)
    for n, value, style, what in ((4, 200.0, "b*", "filter"), (64, 25e3, "k*", "step")):
        if n in results:
            ax2.plot([n], [value], style, ms=11, label=f"target: {what} <= {value:g} us at N={n}")
    verdicts = [t["pass"] for t in judged.values() if t["pass"] is not None]
    output.log_axes_vs_n(ax2, ns, "median wall time (us)",
                         f"time vs N   (targets passed: {sum(verdicts)}/{len(verdicts)})")
    return fig


def targets(results: dict) -> dict:
    """The five targets, judged where their N was run."""
    r4, r64, t = results.get(4, {}), results.get(64, {}), stats.target
    ratios = r4.get("ratios", {})
    return {
        "n4_filter_median_us": t("N=4 shield filter median", med(r4.get("shield"), "filter_us"),
                                 200.0, "max", "us"),
        "n4_shielded_over_unshielded_step": t("N=4 shielded / unshielded step",
                                              ratios.get("shield_over_plain_step"), 3.0, "max"),
        "n4_cvxpy_over_shield_filter": t("N=4 cvxpy (update+solve) / shield filter",
                                         ratios.get("cvxpy_over_filter"), 20.0, "min"),
        "n4_shield_filter_over_solver": t("N=4 shield filter / the solver's own time",
                                          ratios.get("filter_over_piqp"), 3.0, "max"),
        "n64_shielded_step_median_ms": t("N=64 shielded step median", stats.ratio(
            med(r64.get("shield"), "step_us"), 1e3), 25.0, "max", "ms")}


def row(shield: StepCase, plain: StepCase, cvxpy: CvxpyCase) -> dict:
    """The figures of one N."""
    s, u, c = shield.stats(), plain.stats(), cvxpy.stats()
    return {"shield": s, "plain": u, "cvxpy": c, "ratios": {
        "shield_over_plain_step": stats.ratio(med(s, "step_us"), med(u, "step_us")),
        "cvxpy_over_filter": stats.ratio(med(c, "total_us"), med(s, "filter_us")),
        "filter_over_piqp": stats.ratio(med(s, "filter_us"), med(s, "solver_us"))}}


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_shield", __doc__, DEFAULTS)
    cli_args.add(p, "policy", "random", choices=("random", "nominal"),
                 note="agents.RandomPolicy(seed) or agents.NominalPolicy()")
    cli_args.add(p, "mode", many=True, note="sweep N for these strategies instead "
                 "(agents.bench.shield_modes) (default: none, the cvxpy comparison)")
    cli_args.add(p, "clf-row", "paper", choices=("paper", "sampled", "default"),
                 note="paper: the cvxpy mirror writes the paper's row; sampled or default "
                      "only with --mode")
    p.add_argument("--max-centralized", type=int, default=64,
                   help="with --mode: largest N run centralized")
    args = cli.parse(p, argv, min_n=2)
    if args.clf_row != "paper" and not args.mode:
        p.error(f"--clf-row {args.clf_row}: only with --mode (the cvxpy mirror writes the "
                "paper's row)")
    if args.mode:
        return shield_modes.run(args, argv)
    head = output.header("bench_shield", "wall time of the shielded step (split), the "
                         "unshielded step and a cvxpy Parameter formulation of the same QP",
                         argv, args)

    trios = []
    for n in args.n_agents:
        steps = max(args.rounds, rounds.steps_for(n, args.steps, args.min_steps))
        cv_steps = max(args.rounds, 10 if args.quick else
                       next(cap for top, cap in CVXPY_STEPS if n <= top))
        shield = StepCase("shield", n, steps, args.warmup, args, keep=args.warmup + cv_steps)
        trios.append((shield, StepCase("plain", n, steps, args.warmup, args),
                      CvxpyCase(shield, cv_steps, CVXPY_WARMUP)))
    wall = rounds.run_interleaved([c for trio in trios for c in trio], args.rounds, args.seed,
                                  not args.no_progress)
    results = {trio[0].n: row(*trio) for trio in trios}
    result = {
        **head,
        "method": {
            "timer": "time.perf_counter_ns around each env.step / each cvxpy update and solve",
            "env": rounds.ENV_NOTE,
            "shield": "shields.Shield(env, goal={'row': 'paper'}), otherwise default ShieldConfig",
            "shield_config": trios[0][0].env.config.as_options(),
            "cvxpy": CvxpyCase.__doc__.strip(),
            "total_wall_s": wall},
        "results": {str(n): r for n, r in results.items()},
        "targets": targets(results),
        "versions": output.versions("numba", "pettingzoo", "qpsolvers", "piqp", "cvxpy", "scipy"),
    }
    print()
    print(table(results))
    print()
    for n, r in results.items():
        cv = r["cvxpy"]
        diffs = ", ".join(f"{k} {stats.fmt(cv[f'max_{k}'], '.1e')}" for k in CHECKS)
        print(f"N={n:>2}: cvxpy vs shield over {cv['solves_compared']} solves "
              f"({cv['distinct_qps']} distinct QPs, {cv['failed']} failed), max {diffs}; "
              f"shield steps {r['shield']['status_counts']}")
    print()
    return output.finish(args, result, lambda: plot(results, result["targets"]))


if __name__ == "__main__":
    sys.exit(main())
