"""The flags every benchmark script takes, with full-run and ``--quick`` defaults."""

from __future__ import annotations

import argparse

from agents import cli_args


def parser(name: str, doc: str, defaults: dict) -> argparse.ArgumentParser:
    """The flags every benchmark takes; ``defaults``: flag -> (full run, quick run) for
    ``n_agents``, ``steps``, ``min_steps``, ``warmup``, ``rounds``."""
    def both(key: str) -> str:
        full, quick = (" ".join(map(str, v)) if isinstance(v, (list, tuple)) else v
                       for v in defaults[key])
        return f"(default: {full}; quick: {quick})"

    p = cli_args.parser(name, doc)
    p.set_defaults(defaults=defaults)
    cli_args.add(p, "quick", help="smoke run: small N, few steps")
    cli_args.add(p, "n-agents", many=True, note=both("n_agents"))
    p.add_argument("--steps", type=int,
                   help=f"timed steps per case for N <= 4, scaled by 4/N above {both('steps')}")
    p.add_argument("--min-steps", type=int, help=f"fewest timed steps {both('min_steps')}")
    p.add_argument("--warmup", type=int, help=f"untimed steps per case {both('warmup')}")
    p.add_argument("--rounds", type=int, help=f"interleaved timing rounds {both('rounds')}")
    cli_args.add(p, "seed", 0, help="seed of the scenarios, the actions and the case order")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 if a target FAILs (n/a targets are not judged)")
    return p


def parse(p: argparse.ArgumentParser, argv: list[str] | None, min_n: int) -> argparse.Namespace:
    """Parse, fill the full-run or quick defaults, check the counts."""
    args = p.parse_args(argv)
    for key, (full, quick) in args.defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, quick if args.quick else full)
    del args.defaults
    args.n_agents = list(dict.fromkeys(args.n_agents))
    if min(args.n_agents) < min_n:
        p.error(f"--n-agents {' '.join(map(str, args.n_agents))}: expected N >= {min_n}")
    for flag in ("steps", "min_steps", "warmup", "rounds"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag.replace('_', '-')} {getattr(args, flag)}: expected >= 1")
    return args
