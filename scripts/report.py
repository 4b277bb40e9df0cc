"""The results page: tables and figures from the result JSON the scripts wrote.

    python -m scripts.report --results results --out docs

Reads, under ``--results``, the baseline's ``summary.json`` (``scripts.baseline``), any
``adversarial.json`` (``scripts.adversarial``), ``eval.json`` (``scripts.evaluate``) and the
benchmarks' ``bench_*.json``; writes ``OUT/results.md``, one section per file found, each with
the command that reproduces it, copies the PNG figures under ``--figures`` and names, for each
kind not found, the command that writes it. A thin CLI over :mod:`agents.report`.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from agents import cli_args
from agents.report import write_page


def main(argv: list[str] | None = None) -> int:
    parser = cli_args.parser("report", __doc__, out="docs", progress="accepted; no bars here")
    parser.add_argument("--results", type=Path, default=Path("results"),
                        help="folder the scripts wrote their results to (searched recursively)")
    parser.add_argument("--figures", type=Path, default=None,
                        help="folder for the copied figures (default: OUT/figures)")
    parser.add_argument("--max-width", type=int, default=900,
                        help="figures wider than this (pixels) are scaled down")
    args = parser.parse_args(argv)
    if args.max_width < 16:
        parser.error(f"--max-width={args.max_width}: expected at least 16 pixels")
    if not args.results.is_dir():
        parser.error(f"--results={str(args.results)!r}: no such folder (run `python -m "
                     f"scripts.baseline --out {args.results.as_posix()}/baseline` first)")
    given = sys.argv[1:] if argv is None else list(argv)
    command = shlex.join(["python", "-m", "scripts.report", *given])
    page = write_page(args.results, args.out / "results.md", args.figures, args.max_width,
                      command=command)
    print(f"wrote:\n  {page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
