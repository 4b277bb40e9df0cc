"""What a benchmark writes beside its figures: the header of its result JSON (command, arguments,
source state), the machine and package versions, JSON-safe values, and :func:`finish` (targets
printed, ``<out>/<name>.json`` and ``<out>/<name>.png`` written, the exit status)."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from agents.bench.stats import all_pass, not_judged, print_targets

ROOT = Path(__file__).resolve().parents[2]


def machine() -> dict:
    uname = platform.uname()
    return {"platform": platform.platform(), "machine": uname.machine,
            "processor": uname.processor or platform.processor(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "python_implementation": platform.python_implementation(),
            "load_average_1_5_15": list(os.getloadavg())}


def versions(*dists: str) -> dict:
    out = {"numpy": np.__version__}
    for name in ("marine-shield", *dists):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def source_state() -> dict:
    """Commit, uncommitted files and file hashes of the code under test."""
    def git(*cmd: str) -> str:
        return subprocess.run(["git", *cmd], cwd=ROOT, text=True, capture_output=True,
                              timeout=10).stdout.strip()

    dirs = ("marine_env", "shields", "agents")
    return {"commit": git("rev-parse", "HEAD") or None,
            "uncommitted": git("status", "--porcelain", "--", *dirs).splitlines(),
            "sha256_12": {str(f.relative_to(ROOT)): hashlib.sha256(f.read_bytes()).hexdigest()[:12]
                          for d in dirs for f in sorted((ROOT / d).glob("*.py"))}}


def header(name: str, description: str, argv: list[str] | None, args) -> dict:
    """The first fields of a result JSON: name, description, time, command, arguments, source."""
    return {"benchmark": name, "description": description,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "command": ["python", "-m", f"scripts.{name}",
                        *(sys.argv[1:] if argv is None else argv)],
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "source": source_state()}


def json_safe(value):
    """``value`` with numpy scalars as Python numbers and non-finite floats as None."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    return value


def _json_default(obj):
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def figure(ncols: int, size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(1, ncols, figsize=size, dpi=120)


def log_axes_vs_n(ax, ns, ylabel: str, title: str) -> None:
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.set_xlabel("number of agents N")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)


def finish(args, result: dict, plot) -> int:
    """Print the targets and the run's footer, add ``all_pass`` and the machine to ``result``,
    write it as ``<out>/<name>.json`` and the figure ``plot()`` returns as ``<out>/<name>.png``;
    the exit status."""
    import matplotlib.pyplot as plt

    print_targets(result["targets"])
    result.update(all_pass=all_pass(result["targets"]), not_judged=not_judged(result["targets"]),
                  machine=machine())
    m = result["machine"]
    print(f"timed in {result['method']['total_wall_s']:.1f} s on {m['platform']} "
          f"({m['cpu_count']} CPUs), python {m['python']}, numpy {np.__version__}")
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / result["benchmark"]
    json_path, png_path = stem.with_suffix(".json"), stem.with_suffix(".png")
    json_path.write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    fig = plot()
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    print("wrote:")
    for path in (json_path, png_path):
        print(f"  {path}")
    return 1 if args.strict and not result["all_pass"] else 0
