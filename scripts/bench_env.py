"""Wall time per ``env.step`` of the unshielded env, against PettingZoo's mpe2 ``simple_spread_v3``.

Ours: ``marine_env.parallel_env`` at N = 2, 4, 8, 16, 32, 64 (scenario ``paper`` at N = 4,
``random`` otherwise). Reference: ``mpe2.simple_spread_v3.parallel_env(continuous_actions=True)``
at N = 3 and 8. All environments are built and warmed up first (numba compilation excluded), then
timed in interleaved rounds: each round runs one block of steps of every environment, in a seeded
random order, so that machine noise lands on all of them alike. Actions are drawn beforehand, each
``env.step`` is timed alone with ``time.perf_counter_ns``, and no episode ends during timing
(``max_time`` / ``max_cycles`` are set past the number of steps run).

Targets: ``median mpe2(N=3) / median ours(N=4) >= 2.5`` and ``median ours(N=4) <= 100 us``.

Usage::

    python -m scripts.bench_env --out results/bench_env          # full run, ~10-20 s
    python -m scripts.bench_env --out /tmp/bench --quick         # smoke run (N = 2, 4; few steps)

Writes ``<out>/bench_env.json`` (figures, targets, pass/fail, versions, machine) and
``<out>/bench_env.png`` (step time vs N). ``--strict`` exits with status 1 when a target fails.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import json
import math
import os
import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

OURS_N = (2, 4, 8, 16, 32, 64)
MPE_N = (3, 8)
QUICK_OURS_N = (2, 4)
QUICK_MPE_N = (3,)
RATIO_TARGET = 2.5  # median mpe2(N=3) / median ours(N=4) must be at least this
N4_TARGET_US = 100.0  # median ours(N=4) must be at most this
RATIO_OURS_N, RATIO_MPE_N = 4, 3


@dataclass
class Case:
    """One environment under test."""

    kind: str  # "ours" or "mpe2"
    n: int
    scenario: str
    steps: int
    warmup: int
    env: object = None
    actions: list = field(default_factory=list)
    times_ns: list = field(default_factory=list)
    block_medians_ns: list = field(default_factory=list)
    first_step_ms: float = float("nan")
    setup_s: float = float("nan")

    @property
    def label(self) -> str:
        return f"marine_env N={self.n}" if self.kind == "ours" else f"mpe2 N={self.n}"


# -- environments ----------------------------------------------------------------------------
def _draw_actions(env, count: int, rng: np.random.Generator) -> list[dict]:
    """``count`` joint actions, uniform in each agent's Box, as the dicts ``step`` takes."""
    agents = list(env.agents)
    space = env.action_space(agents[0])
    low = np.broadcast_to(space.low, space.shape)
    high = np.broadcast_to(space.high, space.shape)
    draws = rng.uniform(low, high, size=(count, len(agents), *space.shape)).astype(space.dtype)
    return [{a: draws[k, i] for i, a in enumerate(agents)} for k in range(count)]


def _build(case: Case, seed: int) -> None:
    start = time.perf_counter()
    total = case.warmup + case.steps
    if case.kind == "ours":
        import marine_env

        dt = 0.05  # EnvConfig default; checked below
        max_time = float(math.ceil(2.0 * (total + 100) * dt))
        env = marine_env.parallel_env(n_agents=case.n, scenario=case.scenario, max_time=max_time)
        if (total + 100) * env.dt > env.max_time:
            raise RuntimeError(f"{case.label}: max_time={env.max_time} too short")
        kind_id = 0
    else:
        from mpe2 import simple_spread_v3

        env = simple_spread_v3.parallel_env(N=case.n, continuous_actions=True,
                                            max_cycles=2 * (total + 100))
        kind_id = 1
    env.reset(seed=seed)
    case.env = env
    case.actions = _draw_actions(env, total, np.random.default_rng([seed, kind_id, case.n]))
    case.setup_s = time.perf_counter() - start


def _check_alive(case: Case) -> None:
    if len(case.env.agents) != case.n:
        raise RuntimeError(f"{case.label}: the episode ended during timing "
                           f"({len(case.env.agents)} agents left); raise max_time / max_cycles")


def _warm_up(case: Case) -> None:
    step, clock = case.env.step, time.perf_counter_ns
    actions = case.actions[:case.warmup]
    for k, act in enumerate(actions):
        t0 = clock()
        step(act)
        if k == 0:
            case.first_step_ms = (clock() - t0) / 1e6
    _check_alive(case)


def _time_block(case: Case, start: int, stop: int) -> None:
    step, clock = case.env.step, time.perf_counter_ns
    out = []
    append = out.append
    for act in case.actions[case.warmup + start:case.warmup + stop]:
        t0 = clock()
        step(act)
        append(clock() - t0)
    _check_alive(case)
    case.times_ns.extend(out)
    case.block_medians_ns.append(float(np.median(out)))


# -- statistics ------------------------------------------------------------------------------
def _stats(case: Case) -> dict:
    t = np.asarray(case.times_ns, dtype=np.float64) / 1e3
    blocks = np.asarray(case.block_medians_ns) / 1e3
    return {
        "n_agents": case.n, "scenario": case.scenario, "steps": int(t.size),
        "median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
        "p90_us": float(np.percentile(t, 90)), "mean_us": float(t.mean()),
        "min_us": float(t.min()), "max_us": float(t.max()),
        "round_median_us": [round(float(b), 3) for b in blocks],
        "round_median_min_us": float(blocks.min()), "round_median_max_us": float(blocks.max()),
        "warmup_steps": case.warmup, "first_warmup_step_ms": case.first_step_ms,
        "setup_s": case.setup_s,
    }


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _machine() -> dict:
    uname = platform.uname()
    return {"platform": platform.platform(), "system": uname.system, "release": uname.release,
            "machine": uname.machine, "processor": uname.processor or platform.processor(),
            "cpu_count": os.cpu_count(), "python_implementation": platform.python_implementation(),
            "python_compiler": platform.python_compiler()}


def _steps_for(n: int, base: int, floor: int) -> int:
    """``base`` steps up to N = 4, then fewer in proportion to N, never under ``floor``."""
    return max(min(floor, base), int(round(base * 4 / max(n, 4))))


# -- output ----------------------------------------------------------------------------------
def _table(ours: list[dict], mpe: list[dict]) -> str:
    head = (f"{'env':<22}{'N':>4}  {'scenario':<9}{'steps':>6}{'median us':>11}{'p99 us':>10}"
            f"{'round medians us':>22}")
    lines = [head, "-" * len(head)]
    for name, rows in (("marine_env (ours)", ours), ("mpe2 simple_spread_v3", mpe)):
        for r in rows:
            spread = f"{r['round_median_min_us']:.1f}-{r['round_median_max_us']:.1f}"
            lines.append(f"{name:<22}{r['n_agents']:>4}  {r['scenario']:<9}{r['steps']:>6}"
                         f"{r['median_us']:>11.1f}{r['p99_us']:>10.1f}{spread:>22}")
    return "\n".join(lines)


def _plot(path: Path, ours: list[dict], mpe: list[dict], ratio: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 5.2), dpi=120)
    for rows, name, color in ((ours, "marine_env (ours)", "tab:blue"),
                              (mpe, "mpe2 simple_spread_v3 (continuous)", "tab:orange")):
        if not rows:
            continue
        n = [r["n_agents"] for r in rows]
        ax.plot(n, [r["median_us"] for r in rows], "o-", color=color, label=f"{name}: median")
        ax.plot(n, [r["p99_us"] for r in rows], "v--", color=color, alpha=0.6, lw=1,
                label=f"{name}: p99")
    ax.axhline(N4_TARGET_US, color="tab:green", ls=":", lw=1.2,
               label=f"target: ours N={RATIO_OURS_N} median <= {N4_TARGET_US:g} us")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ticks = sorted({r["n_agents"] for r in ours + mpe})
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.set_xlabel("number of agents N")
    ax.set_ylabel("wall time per env.step (us)")
    title = "env.step wall time vs N"
    if ratio is not None:
        title += f"   (mpe2 N={RATIO_MPE_N} / ours N={RATIO_OURS_N} = {ratio:.2f}x)"
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# -- main ------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m scripts.bench_env", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/bench_env"),
                   help="output folder (default: results/bench_env)")
    p.add_argument("--quick", action="store_true",
                   help="tiny smoke run: N = 2, 4 (mpe2 N = 3), few steps, 2 rounds")
    p.add_argument("--n-agents", type=int, nargs="+", default=None,
                   help=f"our env's N (default: {' '.join(map(str, OURS_N))})")
    p.add_argument("--mpe-n", type=int, nargs="*", default=None,
                   help=f"mpe2 simple_spread N (default: {' '.join(map(str, MPE_N))}; "
                        "none given: skip mpe2)")
    p.add_argument("--steps", type=int, default=None,
                   help="timed steps for N <= 4, scaled by 4/N above (default 3000; quick 30)")
    p.add_argument("--min-steps", type=int, default=None,
                   help="fewest timed steps at large N (default 200; quick 30)")
    p.add_argument("--warmup", type=int, default=None,
                   help="untimed steps per env before timing (default 100; quick 5)")
    p.add_argument("--rounds", type=int, default=None,
                   help="interleaved rounds the timed steps are split into (default 10; quick 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of scenarios and actions")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--strict", action="store_true", help="exit with status 1 if a target fails")
    args = p.parse_args(argv)
    q = args.quick
    if args.n_agents is None:
        args.n_agents = list(QUICK_OURS_N if q else OURS_N)
    if args.mpe_n is None:
        args.mpe_n = list(QUICK_MPE_N if q else MPE_N)
    for name, full, quick in (("steps", 3000, 30), ("min_steps", 200, 30), ("warmup", 100, 5),
                              ("rounds", 10, 2)):
        if getattr(args, name) is None:
            setattr(args, name, quick if q else full)
    if min(args.n_agents) < 1 or (args.mpe_n and min(args.mpe_n) < 1):
        p.error("N must be >= 1")
    if args.steps < 1 or args.min_steps < 1 or args.warmup < 1 or args.rounds < 1:
        p.error("--steps, --min-steps, --warmup and --rounds must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from tqdm import tqdm

    mpe_ns = list(dict.fromkeys(args.mpe_n))
    mpe_error = None
    if mpe_ns:
        try:
            import mpe2  # noqa: F401
        except ImportError as err:  # optional dependency (extra "bench")
            mpe_error = f"mpe2 not importable ({err}); install the 'bench' extra"
            warnings.warn(mpe_error, stacklevel=1)
            mpe_ns = []

    cases = [Case("ours", n, "paper" if n == 4 else "random",
                  max(args.rounds, _steps_for(n, args.steps, args.min_steps)), args.warmup)
             for n in dict.fromkeys(args.n_agents)]
    cases += [Case("mpe2", n, "-", max(args.rounds, _steps_for(n, args.steps, args.min_steps)),
                   args.warmup) for n in mpe_ns]

    total = sum(c.warmup + c.steps for c in cases)
    wall0 = time.perf_counter()
    with tqdm(total=total, unit="step", disable=args.no_progress, file=sys.stderr,
              dynamic_ncols=True) as bar:
        # build and warm up everything first (numba compilation happens here)
        for case in cases:
            bar.set_postfix_str(f"warm-up {case.label}")
            _build(case, args.seed)
            _warm_up(case)
            bar.update(case.warmup)
        # timed, interleaved rounds: a block of every env per round, in a seeded order
        order_rng = np.random.default_rng([args.seed, 12345])
        bounds = {id(c): np.linspace(0, c.steps, args.rounds + 1).round().astype(int)
                  for c in cases}
        for r in range(args.rounds):
            for idx in order_rng.permutation(len(cases)):
                case = cases[idx]
                lo, hi = bounds[id(case)][r], bounds[id(case)][r + 1]
                bar.set_postfix_str(f"round {r + 1}/{args.rounds} {case.label}")
                gc.collect()
                _time_block(case, int(lo), int(hi))
                bar.update(int(hi - lo))
    wall = time.perf_counter() - wall0
    for case in cases:
        case.env.close()

    ours = [_stats(c) for c in cases if c.kind == "ours"]
    mpe = [_stats(c) for c in cases if c.kind == "mpe2"]
    by_ours = {c.n: c for c in cases if c.kind == "ours"}
    by_mpe = {c.n: c for c in cases if c.kind == "mpe2"}

    ratio = ratio_rounds = None
    if RATIO_OURS_N in by_ours and RATIO_MPE_N in by_mpe:
        a, b = by_mpe[RATIO_MPE_N], by_ours[RATIO_OURS_N]
        ratio = float(np.median(a.times_ns) / np.median(b.times_ns))
        ratio_rounds = [float(x / y) for x, y in zip(a.block_medians_ns, b.block_medians_ns,
                                                         strict=True)]
    n4 = float(np.median(by_ours[RATIO_OURS_N].times_ns) / 1e3) if RATIO_OURS_N in by_ours \
        else None
    ratio_pass = None if ratio is None else bool(ratio >= RATIO_TARGET)
    n4_pass = None if n4 is None else bool(n4 <= N4_TARGET_US)
    checks = [v for v in (ratio_pass, n4_pass) if v is not None]
    all_pass = bool(all(checks)) if len(checks) == 2 else None

    result = {
        "benchmark": "bench_env",
        "description": "wall time per env.step, unshielded marine_env vs mpe2 simple_spread_v3",
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": ["python", "-m", "scripts.bench_env",
                    *(sys.argv[1:] if argv is None else argv)],
        "settings": {
            "quick": args.quick, "seed": args.seed, "rounds": args.rounds,
            "warmup_steps": args.warmup, "steps_base": args.steps, "min_steps": args.min_steps,
            "timer": "time.perf_counter_ns around each env.step",
            "actions": "uniform in each agent's action Box, drawn before timing",
            "interleaving": "each round times one block of every env, in a seeded random order",
            "gc": "enabled; gc.collect() before each block",
            "ours": "marine_env.parallel_env(n_agents=N, scenario='paper' if N == 4 else "
                    "'random', max_time past the steps run), defaults otherwise (no current, "
                    "no noise, dt=0.05, substeps=2), reset(seed=seed)",
            "mpe2": "mpe2.simple_spread_v3.parallel_env(N=N, continuous_actions=True, "
                    "max_cycles past the steps run), reset(seed=seed)",
            "total_wall_s": wall,
        },
        "results": {"ours": ours, "mpe2": mpe, "mpe2_error": mpe_error},
        "targets": {
            "ratio_mpe2_n3_over_ours_n4": {
                "value": ratio, "target_min": RATIO_TARGET, "pass": ratio_pass,
                "per_round": ratio_rounds,
                "per_round_min": min(ratio_rounds) if ratio_rounds else None,
                "per_round_max": max(ratio_rounds) if ratio_rounds else None},
            "ours_n4_median_us": {"value": n4, "target_max_us": N4_TARGET_US, "pass": n4_pass},
            "all_pass": all_pass,
        },
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "numba": _version("numba"), "pettingzoo": _version("pettingzoo"),
                     "gymnasium": _version("gymnasium"), "mpe2": _version("mpe2"),
                     "marine-shield": _version("marine-shield")},
        "machine": _machine(),
    }

    print()
    print(_table(ours, mpe))
    print()
    fmt = {True: "PASS", False: "FAIL", None: "n/a"}
    if ratio is not None:
        print(f"ratio mpe2(N={RATIO_MPE_N}) / ours(N={RATIO_OURS_N}) = {ratio:.2f}x "
              f"(target >= {RATIO_TARGET:g}): {fmt[ratio_pass]}   "
              f"[per round {min(ratio_rounds):.2f}-{max(ratio_rounds):.2f}]")
    else:
        print(f"ratio mpe2(N={RATIO_MPE_N}) / ours(N={RATIO_OURS_N}): n/a (needs both)")
    if n4 is not None:
        print(f"ours N={RATIO_OURS_N} median = {n4:.1f} us (target <= {N4_TARGET_US:g} us): "
              f"{fmt[n4_pass]}")
    print(f"timed in {wall:.1f} s on {platform.platform()} ({os.cpu_count()} CPUs), "
          f"python {platform.python_version()}, numpy {np.__version__}")

    args.out.mkdir(parents=True, exist_ok=True)
    json_path, png_path = args.out / "bench_env.json", args.out / "bench_env.png"
    json_path.write_text(json.dumps(result, indent=2) + "\n")
    _plot(png_path, ours, mpe, ratio)
    print(f"wrote {json_path}")
    print(f"wrote {png_path}")
    return 1 if args.strict and all_pass is False else 0


if __name__ == "__main__":
    sys.exit(main())
