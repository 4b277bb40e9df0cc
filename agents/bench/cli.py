"""The flags every benchmark script takes, with full-run and ``--quick`` defaults."""

from __future__ import annotations

import argparse
from pathlib import Path


def parser(name: str, doc: str, defaults: dict) -> argparse.ArgumentParser:
    """The flags every benchmark takes; ``defaults``: flag -> (full run, quick run) for
    ``n_agents``, ``steps``, ``min_steps``, ``warmup``, ``rounds``."""
    def both(key: str) -> str:
        full, quick = (" ".join(map(str, v)) if isinstance(v, (list, tuple)) else v
                       for v in defaults[key])
        return f"(default {full}; quick {quick})"

    p = argparse.ArgumentParser(prog=f"python -m scripts.{name}", description=doc.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(defaults=defaults)
    p.add_argument("--out", type=Path, default=Path("results") / name,
                   help=f"output folder (default: results/{name})")
    p.add_argument("--quick", action="store_true", help="smoke run: small N, few steps")
    p.add_argument("--n-agents", type=int, nargs="+", help=f"N values {both('n_agents')}")
    p.add_argument("--steps", type=int,
                   help=f"timed steps per case for N <= 4, scaled by 4/N above {both('steps')}")
    p.add_argument("--min-steps", type=int, help=f"fewest timed steps {both('min_steps')}")
    p.add_argument("--warmup", type=int, help=f"untimed steps per case {both('warmup')}")
    p.add_argument("--rounds", type=int, help=f"interleaved timing rounds {both('rounds')}")
    p.add_argument("--seed", type=int, default=0, help="seed of scenarios, actions, order")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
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
        p.error(f"N must be >= {min_n}")
    if min(args.steps, args.min_steps, args.warmup, args.rounds) < 1:
        p.error("--steps, --min-steps, --warmup and --rounds must be >= 1")
    return args
