"""Raw rollout throughput, unshielded and shielded: agent-steps per CPU-second of
``marine_env.vector_env`` (B scenarios in one compiled call per step) against a loop over B
``marine_env.parallel_env`` (one ``env.step`` each), and of ``shields.VectorShield`` over it
against a loop over B ``shields.Shield`` (the RL shield, ``clf=False``), side by side in one run.

Cells: B in ``--num-envs`` (1, 8, 64, 256) x N in ``--n-agents`` (4, 16), both kinds per cell, in
the interleaved rounds of ``agents.bench.rounds``; the env flags (``--scenario`` random,
``--current``, ``--noise``, ...) apply to both. Each timed block is measured with
``time.process_time`` (the CPU time of the whole process) and gives one CPU time per step;
throughput = ``B N / median``. Actions are uniform in the box, drawn before timing (64 sets,
cycled; the loop's as dicts built beforehand), episodes are long enough that none ends during
timing (so no reset is timed), and scenario ``b`` is seeded ``SEED + b`` in both. The vector
case runs ``--steps`` steps at B N = 256, as many agent-steps at the other cells (within 1/4 to
4 times the steps); the loop case a tenth of that. With ``vmas`` importable (not a dependency),
VMAS's ``navigation`` scenario on the CPU is timed in the same cells.

Targets at B = 64, N = 4: ``vector_env >= 1e6`` agent-steps per CPU-s; shielded
(``VectorShield``) ``>= 2e5``, and the shielded over the unshielded CPU time ``<= 3``.

Usage::

    python -m scripts.bench_vector --out results/bench_vector          # full run, ~1 minute
    python -m scripts.bench_vector --out results/smoke --quick          # smoke run

Writes ``<out>/bench_vector.json`` and ``<out>/bench_vector.png``; ``--strict`` exits with
status 1 when the target fails.
"""

from __future__ import annotations

import importlib.util
import sys

from agents import cli_args
from agents.bench import cli, output, rounds, stats
from agents.bench.vector_cases import (
    ACTION_SETS,
    KINDS,
    TARGET,
    TARGET_CELL,
    RolloutCase,
    plot,
    steps_for,
    table,
)

DEFAULTS = {"n_agents": ((4, 16), (4,)), "steps": (2000, 40), "min_steps": (10, 5),
            "warmup": (20, 3), "rounds": (5, 2)}
NUM_ENVS, QUICK_NUM_ENVS = (1, 8, 64, 256), (1, 8)
SHIELDED_TARGET, SHIELDED_RATIO = 2e5, 3.0  # VectorShield at TARGET_CELL: at least; cost: at most


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_vector", __doc__, DEFAULTS)
    p.add_argument("--num-envs", type=int, nargs="+",
                   help=f"scenarios B per cell (default: {' '.join(map(str, NUM_ENVS))}; "
                        f"quick: {' '.join(map(str, QUICK_NUM_ENVS))})")
    cli_args.add(p, "scenario", "random")
    for name, default in (("current", "none"), ("gamma", 0.0), ("noise", "none"), ("eps", 0.0)):
        cli_args.add(p, name, default)
    args = cli.parse(p, argv, min_n=1)
    args.num_envs = list(dict.fromkeys(args.num_envs or (QUICK_NUM_ENVS if args.quick
                                                         else NUM_ENVS)))
    if min(args.num_envs) < 1:
        p.error(f"--num-envs {' '.join(map(str, args.num_envs))}: expected B >= 1")
    head = output.header("bench_vector", "agent-steps per CPU-second, vector_env vs a loop "
                         "over single envs", argv, args)
    env_kwargs = {"scenario": args.scenario, "current": args.current, "gamma": args.gamma,
                  "noise": args.noise, "eps": args.eps}
    has_vmas = importlib.util.find_spec("vmas") is not None
    kinds = KINDS if has_vmas else KINDS[:-1]
    cases = [RolloutCase(kind, b, n, steps_for(kind, b, n, args.steps, args.min_steps),
                         args.warmup, args.seed, env_kwargs)
             for n in args.n_agents for b in args.num_envs for kind in kinds]
    wall = rounds.run_interleaved(cases, args.rounds, args.seed, not args.no_progress)
    rows = [c.stats() for c in cases]
    by = {(r["kind"], r["num_envs"], r["n_agents"]): r for r in rows}
    ratios = [{"num_envs": b, "n_agents": n, "shielded": shield == "+shield",
               "vector_over_loop": stats.ratio(
                   by[("vector" + shield, b, n)]["agent_steps_per_cpu_s"],
                   by[("loop" + shield, b, n)]["agent_steps_per_cpu_s"])}
              for n in args.n_agents for b in args.num_envs for shield in ("", "+shield")]
    cell = by.get(("vector", *TARGET_CELL))
    shielded = by.get(("vector+shield", *TARGET_CELL))
    where = f"B={TARGET_CELL[0]} N={TARGET_CELL[1]}"
    targets = {
        "vector_b64_n4_agent_steps_per_cpu_s": stats.target(
            f"vector_env {where} agent-steps per CPU-s",
            cell["agent_steps_per_cpu_s"] if cell else None, TARGET, "min", "/s"),
        "shielded_b64_n4_agent_steps_per_cpu_s": stats.target(
            f"VectorShield {where} agent-steps per CPU-s",
            shielded["agent_steps_per_cpu_s"] if shielded else None, SHIELDED_TARGET, "min",
            "/s"),
        "shielded_over_unshielded_b64_n4": stats.target(
            f"VectorShield / vector_env CPU time at {where}",
            stats.ratio(cell["agent_steps_per_cpu_s"], shielded["agent_steps_per_cpu_s"])
            if cell and shielded else None, SHIELDED_RATIO, "max", "x")}
    result = {
        **head,
        "method": {
            "timer": "time.process_time around each timed block; one CPU time per step each",
            "actions": f"uniform in [-1, 1], {ACTION_SETS} sets drawn before timing, cycled",
            "envs": "vector_env(B, seed=SEED, **env flags) / parallel_env(**env flags) reset "
                    "with SEED + b; max_cycles past the steps run (no reset timed)",
            "vmas": ("vmas.make_env('navigation', num_envs=B, device='cpu', n_agents=N)"
                     if has_vmas else "not importable: not compared"),
            "total_wall_s": wall},
        "env": env_kwargs,
        "results": rows,
        "ratios": ratios,
        "targets": targets,
        "versions": output.versions("numba", "pettingzoo", "gymnasium", "vmas"),
    }
    print()
    print(table(rows))
    print()
    return output.finish(args, result, lambda: plot(rows))


if __name__ == "__main__":
    sys.exit(main())
