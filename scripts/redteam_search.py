"""Adversarial search for counterexamples to the shield's per-step certificate.

    python -m scripts.redteam_search --out results/redteam_search
    python -m scripts.redteam_search --eps 0.1 0.2 --gamma 0.5 --states 400
    python -m scripts.redteam_search --quick --no-progress

For random scenarios of 2-4 agents, estimated states with a barrier near its boundary (its
``h_bar_hat`` or its ``h_hat`` within ``--band`` below 0, per barrier kind), proposals there
(uniform, and pushing into the barrier), the filter under each ``--margin``; for every barrier
a step certifies, the worst true state of the eps-ball and current over the held step
(``agents.redteam_search``). A certified barrier whose true ``h`` leaves ``{h <= 0}`` is a
counterexample to ``shields.certificate``, saved with what replays it. Writes
``redteam_search.json``; the exit status is 1 where a counterexample was found.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import marine_env
from agents import cli_args
from agents.redteam_search import QUICK, RedTeamConfig, run_cell
from agents.redteam_search.report import counterexamples, json_ready, text
from shields.config import MARGINS, parse_options


def main(argv: list[str] | None = None) -> int:
    parser = cli_args.parser("redteam_search", __doc__)
    cli_args.add(parser, "quick", help="smoke run: few states, a lighter search")
    cli_args.add(parser, "seed", 0, help="seed of the scenarios, states, proposals and search")
    cli_args.add(parser, "eps", [0.1], many=True)
    cli_args.add(parser, "gamma", [0.5], many=True)
    cli_args.add(parser, "current", "adversarial",
                 note="a non-uniform model lets each vessel have its own current")
    cli_args.add(parser, "n-agents", [2, 3, 4], many=True)
    parser.add_argument("--states", type=int, default=300,
                        help="near-boundary states per barrier kind and (eps, gamma)")
    parser.add_argument("--scenarios", type=int, default=2,
                        help="random scenarios per agent count")
    parser.add_argument("--band", type=float, default=0.5,
                        help="how far below 0 the placed h_bar_hat or h_hat may sit")
    parser.add_argument("--substeps", type=int, default=10,
                        help="RK4 sub-steps of the held step at which h is checked")
    parser.add_argument("--margin", nargs="+", default=["local", "full"], choices=list(MARGINS),
                        metavar="MARGIN", help=f"shield margins compared ({', '.join(MARGINS)}) "
                        "(one or more)")
    cli_args.add(parser, "shield-option", [], many=True)
    args = parser.parse_args(argv)
    try:
        options = parse_options(args.shield_option)
        settings = {"n_agents": tuple(args.n_agents), "scenarios": args.scenarios,
                    "states": args.states, "band": args.band, "substeps": args.substeps}
        config = RedTeamConfig(**{**settings, **(QUICK if args.quick else {}),
                                  "current": args.current, "seed": args.seed,
                                  "margins": tuple(args.margin), "shield_options": options})
    except ValueError as error:
        parser.error(str(error))
    marine_env.compile_notice()  # the first run compiles the numba kernels: say so
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    progress = None if args.no_progress else (lambda label: print(label, file=sys.stderr))
    start = time.perf_counter()
    cells = []
    for eps in args.eps:
        for gamma in args.gamma:
            began = time.perf_counter()
            cell = run_cell(config, eps, gamma, progress)
            cell["seconds"] = time.perf_counter() - began
            cells.append(cell)
    seconds = time.perf_counter() - start
    record = {"config": dataclasses.asdict(config), "seconds": seconds, "cells": cells}
    (out / "redteam_search.json").write_text(json.dumps(json_ready(record), indent=1))
    print(text(cells))
    found = counterexamples(cells)
    print(f"{found} counterexamples in {seconds:.0f} s; wrote {out / 'redteam_search.json'}")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
