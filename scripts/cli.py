"""``marine-shield COMMAND [ARGS...]``: one command line over the scripts in ``scripts/``.

Each command runs that script's ``main`` with the remaining arguments; ``marine-shield --help``
lists the commands, ``marine-shield COMMAND --help`` shows that script's options. Also
``python -m scripts.cli``.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import sys
from pathlib import Path

PROG = "marine-shield"

# command -> script module; "bench" takes a second word, from BENCH
COMMANDS = {
    "baseline": "scripts.baseline",
    "reproduce": "scripts.reproduce",
    "adversarial": "scripts.adversarial",
    "redteam-search": "scripts.redteam_search",
    "train": "scripts.train_rl",
    "evaluate": "scripts.evaluate",
    "compare": "scripts.compare",
    "sweep": "scripts.sweep",
    "dt-sweep": "scripts.dt_sweep",
    "report": "scripts.report",
}
BENCH = {
    "env": "scripts.bench_env",
    "shield": "scripts.bench_shield",
    "solvers": "scripts.bench_solvers",
    "cluster": "scripts.bench_cluster",
    "render": "scripts.bench_render",
    "rl": "scripts.rl_throughput",
    "vector": "scripts.bench_vector",
}


def missing(module: str) -> str:
    """What a command whose script is not in this installation says."""
    return f"not available: this installation has no {module}"


def summary(module: str) -> str:
    """The first sentence of a script's module docstring, read from its source without
    importing it (markup, a leading ``python -m ...:`` and parentheticals dropped)."""
    spec = importlib.util.find_spec(module)
    if spec is None:
        return f"({missing(module)})"
    source = Path(spec.origin).read_text()
    doc = (ast.get_docstring(ast.parse(source)) or "").split("\n\n")[0]
    text = " ".join(doc.split()).replace("``", "")
    text = re.sub(r"^python -m [\w.]+:\s*", "", text)
    text = re.sub(r"\s*\([^()]+\)", "", text)
    text = re.split(r"(?<=\.)\s+(?=[A-Z])|;\s", text)[0].rstrip(".:")
    return text[:1].upper() + text[1:] + "."


def usage() -> str:
    """The top-level help: the commands, one line each."""
    rows = [(name, summary(module)) for name, module in COMMANDS.items()]
    rows += [(f"bench {word}", summary(module)) for word, module in BENCH.items()]
    width = max(len(name) for name, _ in rows)
    lines = [f"usage: {PROG} COMMAND [ARGS...]", "",
             "The marine-shield scripts; `{PROG} COMMAND --help` shows a command's options."
             .replace("{PROG}", PROG), "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in rows]
    return "\n".join(lines)


def _unknown(kind: str, word: str, valid) -> int:
    """Report an unknown command (or bench target) on stderr; exit status 2."""
    print(f"{PROG}: unknown {kind} {word!r}; valid: {', '.join(valid)}", file=sys.stderr)
    return 2


def run(module: str, prog: str, args: list[str]) -> int:
    """Run ``module.main(args)`` with ``prog`` as the program name of its help; a script's
    integer result is the exit status, any other result means success (0)."""
    # imported here, not at the top: each script imports its own (some optional, some heavy)
    # dependencies, which a command that does not run it must not need
    if importlib.util.find_spec(module) is None:
        print(f"{prog}: {missing(module)}", file=sys.stderr)
        return 2
    main = importlib.import_module(module).main
    saved, sys.argv[0] = sys.argv[0], prog
    try:
        result = main(args)
    finally:
        sys.argv[0] = saved
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``) to a script; return the exit status (2 for
    an unknown or missing command). ``--help`` prints the help and raises ``SystemExit(0)``, as
    each script's own ``--help`` does."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        if argv:
            raise SystemExit(0)
        return 2
    command, rest = argv[0], argv[1:]
    if command == "bench":
        if not rest or rest[0] in ("-h", "--help"):
            print(f"usage: {PROG} bench TARGET [ARGS...]\n\ntargets:")
            print("\n".join(f"  {word:<8} {summary(m)}" for word, m in BENCH.items()))
            if rest:
                raise SystemExit(0)
            return 2
        if rest[0] not in BENCH:
            return _unknown("bench target", rest[0], BENCH)
        return run(BENCH[rest[0]], f"{PROG} bench {rest[0]}", rest[1:])
    if command not in COMMANDS:
        return _unknown("command", command, [*COMMANDS, "bench"])
    return run(COMMANDS[command], f"{PROG} {command}", rest)


if __name__ == "__main__":
    raise SystemExit(main())
