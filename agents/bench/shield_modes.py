"""The shielded step against N for each shield strategy (``ShieldConfig.mode``), with the
unshielded env beside it: ``python -m scripts.bench_shield --mode ...`` runs :func:`run`.

Per N and mode, :class:`agents.bench.shield_cases.StepCase` times ``env.step`` of
``Shield(env, mode=...)`` (and of the bare env), interleaved in rounds; the filter's split comes
from ``report.timings``. The env's own step is measured separately (``plain``), so the shield's
own cost per step is ``filter + info``. Centralized runs up to ``--max-centralized`` agents (its
joint QP grows with the N^2 pairs).

Targets (medians, decentralized): shielded step N = 64 <= 3 ms, N = 256 <= 12 ms, N = 1024 <=
50 ms; filter per agent at the largest N within 2x of N = 16.

    python -m scripts.bench_shield --mode centralized decentralized \\
        --n-agents 16 64 256 1024 --out results/bench_shield

Writes ``<out>/bench_shield_modes.json`` and ``<out>/bench_shield_modes.png``.
"""

from __future__ import annotations

from agents.bench import output, rounds, stats
from agents.bench.shield_cases import StepCase

KEYS = ("step", "filter", "rows", "solve", "solver", "info")
STEP_TARGETS = {64: 3.0, 256: 12.0, 1024: 50.0}  # ms, decentralized shielded step


def med(figures: dict, key: str) -> float | None:
    return figures[f"{key}_us"]["median"] if f"{key}_us" in figures else None


def table(results: dict) -> str:
    head = (f"{'N':>5} {'mode':>13} {'steps':>5} {'pairs':>6} "
            + " ".join(f"{k:>8}" for k in (*KEYS, "plain", "fi/agent")))
    lines = ["medians in us; step: shielded env.step; plain: unshielded env.step; filter = "
             "report.solve_time (rows + solve + certify); info: the info dicts", head,
             "-" * len(head)]
    for (n, mode), r in results.items():
        cells = [stats.fmt(med(r["shield"], k)) for k in KEYS]
        per_agent = stats.ratio(med(r["shield"], "filter"), n)
        lines.append(f"{n:>5} {mode:>13} {r['shield']['step_us']['n']:>5} "
                     f"{r['pairs']:>6} " + " ".join(f"{c:>8}" for c in cells)
                     + f" {stats.fmt(med(r['plain'], 'step')):>8}"
                     + f" {stats.fmt(per_agent, '.1f'):>8}")
    return "\n".join(lines)


def targets(results: dict) -> dict:
    t, out = stats.target, {}
    dec = {n: r for (n, mode), r in results.items() if mode == "decentralized"}
    for n, bound in STEP_TARGETS.items():
        step = med(dec[n]["shield"], "step") if n in dec else None
        shield_part = (med(dec[n]["shield"], "filter") + med(dec[n]["shield"], "info")
                       if n in dec else None)
        out[f"n{n}_decentralized_step_ms"] = t(f"N={n} decentralized shielded step median",
                                              stats.ratio(step, 1e3), bound, "max", "ms")
        out[f"n{n}_decentralized_filter_info_ms"] = t(
            f"N={n} decentralized filter + info median", stats.ratio(shield_part, 1e3),
            bound, "max", "ms")
    if dec and 16 in dec:
        top = max(dec)
        per = {n: med(dec[n]["shield"], "filter") / n for n in (16, top)}
        out["filter_per_agent_ratio"] = t(f"decentralized filter per agent, N={top} / N=16",
                                          stats.ratio(per[top], per[16]), 2.0, "max")
    return out


def plot(results: dict, judged: dict):
    fig, (ax1, ax2) = output.figure(2, (13.0, 5.4))
    ns = sorted({n for n, _ in results})
    styles = {"centralized": "o-", "decentralized": "s-"}
    for mode in ("centralized", "decentralized"):
        for key, color in (("step", "k"), ("filter", "tab:blue"), ("solver", "tab:red"),
                           ("info", "tab:olive")):
            pts = [(n, med(r["shield"], key)) for (n, m), r in results.items() if m == mode]
            pts = [(n, v) for n, v in sorted(pts) if v]
            if pts:
                ax1.plot(*zip(*pts), styles[mode], color=color, label=f"{mode}: {key}",
                         lw=1.2, ms=4, alpha=1.0 if mode == "decentralized" else 0.5)
        pts = sorted((n, med(r["shield"], "filter") / n) for (n, m), r in results.items()
                     if m == mode)
        if pts:
            ax2.plot(*zip(*pts), styles[mode], label=f"{mode}: filter per agent", lw=1.2)
    pts = sorted({n: med(r["plain"], "step") for (n, _), r in results.items()}.items())
    ax1.plot(*zip(*pts), "^--", color="tab:gray", label="unshielded env.step", lw=1.0)
    for n, bound in STEP_TARGETS.items():
        if n in ns:
            ax1.plot([n], [bound * 1e3], "k*", ms=10)
    verdicts = [v["pass"] for v in judged.values() if v["pass"] is not None]
    output.log_axes_vs_n(ax1, ns, "median wall time (us)",
                         f"time vs N (stars: decentralized step targets; passed "
                         f"{sum(verdicts)}/{len(verdicts)})")
    output.log_axes_vs_n(ax2, ns, "filter time per agent (us)", "cost per agent vs N")
    return fig


def run(args, argv: list[str] | None) -> int:
    """The sweep of ``args`` (``scripts.bench_shield``'s, with ``--mode``); the exit status."""
    head = output.header("bench_shield", "shielded step vs N per shield strategy", argv, args)
    head["benchmark"] = "bench_shield_modes"
    cases = []
    for n in args.n_agents:
        steps = max(args.rounds, rounds.steps_for(n, args.steps, args.min_steps))
        plain = StepCase("plain", n, steps, args.warmup, args)
        for mode in args.mode:
            if mode == "centralized" and n > args.max_centralized:
                continue
            cases.append(((n, mode), StepCase("shield", n, steps, args.warmup, args,
                                              mode=mode), plain))
    unique = list({id(c): c for _, s, p in cases for c in (s, p)}.values())
    wall = rounds.run_interleaved(unique, args.rounds, args.seed, not args.no_progress)
    results = {key: {"shield": s.stats(), "plain": p.stats(),
                     "pairs": int(s.env.core.layout.n_pairs)} for key, s, p in cases}
    judged = targets(results)
    result = {**head, "method": {"timer": "time.perf_counter_ns around each env.step",
                                 "env": rounds.ENV_NOTE, "total_wall_s": wall,
                                 "clf_row": args.clf_row},
              "results": {f"{n} {mode}": r for (n, mode), r in results.items()},
              "targets": judged,
              "versions": output.versions("numba", "pettingzoo", "piqp", "daqp", "scipy")}
    print()
    print(table(results))
    print()
    return output.finish(args, result, lambda: plot(results, judged))
