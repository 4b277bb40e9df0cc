"""What the benchmark scripts (``bench_env``, ``bench_shield``) share: their common flags, the
interleaved timing rounds, statistics, targets, machine and version info, and the JSON + PNG
output.

A benchmark is a list of :class:`Case` objects. :func:`run_interleaved` builds and warms up each
one first (compilation and calibration excluded), then times them in rounds: each round runs one
block of every case, in a seeded random order, with ``gc.collect()`` before each block, so that
machine noise lands on all of them alike.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
VERDICT = {True: "PASS", False: "FAIL", None: "n/a"}


# -- cases and rounds ------------------------------------------------------------------------
class Case:
    """One thing under test. Subclasses define ``build()`` and ``run(count, timed)``; a timed
    run passes its per-step times (seconds) to :meth:`add` under a name."""

    env = None  # closed after the timing, if set

    def __init__(self, label: str, steps: int, warmup: int) -> None:
        self.label, self.steps, self.warmup = label, steps, warmup
        self.records: dict[str, list[float]] = {}
        self.round_medians: dict[str, list[float]] = {}
        self.setup_s = self.first_ms = float("nan")

    def build(self) -> None:
        raise NotImplementedError

    def run(self, count: int, timed: bool) -> None:
        raise NotImplementedError

    def close(self) -> None:
        if self.env is not None:
            self.env.close()

    def add(self, name: str, values: list[float]) -> None:
        if values:
            self.records.setdefault(name, []).extend(values)
            self.round_medians.setdefault(name, []).append(float(np.median(values)))

    def summary(self, name: str) -> dict:
        """:func:`summary` of one record, in us, with its per-round medians."""
        rounds = [round(v * 1e6, 3) for v in self.round_medians.get(name, [])]
        return {**summary(self.records.get(name, [])), "round_medians": rounds}

    def meta(self) -> dict:
        return {"timed_steps": self.steps, "warmup_steps": self.warmup,
                "first_warmup_step_ms": self.first_ms, "setup_s": self.setup_s}


def run_interleaved(cases: list[Case], rounds: int, seed: int, progress: bool) -> float:
    """Build, warm up, time every case in ``rounds`` interleaved rounds, close; wall seconds."""
    from tqdm import tqdm

    start = time.perf_counter()
    total = sum(c.warmup + c.steps for c in cases)
    with tqdm(total=total, unit="step", disable=not progress, file=sys.stderr,
              dynamic_ncols=True) as bar:
        for case in cases:
            bar.set_postfix_str(f"warm-up {case.label}")
            t0 = time.perf_counter()
            case.build()
            t1 = time.perf_counter()
            case.run(1, timed=False)
            case.setup_s, case.first_ms = t1 - t0, (time.perf_counter() - t1) * 1e3
            case.run(case.warmup - 1, timed=False)
            bar.update(case.warmup)
        order = np.random.default_rng([seed, 12345])
        for r in range(rounds):
            for i in order.permutation(len(cases)):
                case = cases[i]
                count = case.steps * (r + 1) // rounds - case.steps * r // rounds
                if count:
                    bar.set_postfix_str(f"round {r + 1}/{rounds} {case.label}")
                    gc.collect()
                    case.run(count, timed=True)
                    bar.update(count)
    for case in cases:
        case.close()
    return time.perf_counter() - start


def steps_for(n: int, base: int, floor: int) -> int:
    """``base`` steps up to N = 4, then fewer in proportion to N, never under ``floor``."""
    return max(min(floor, base), round(base * 4 / max(n, 4)))


def scenario_for(n: int) -> str:
    return "paper" if n == 4 else "random"


ENV_NOTE = ("marine_env.parallel_env(n_agents=N, scenario='paper' if N == 4 else 'random', "
            "max_time past the steps run), defaults otherwise, reset(seed=seed)")


def make_env(n: int, total_steps: int):
    """:data:`ENV_NOTE`: our env at N, long enough for ``total_steps`` (reset it yourself)."""
    import marine_env

    # twice the steps run at the default dt = 0.05; check_alive() tells if that falls short
    return marine_env.parallel_env(n_agents=n, scenario=scenario_for(n),
                                   max_time=0.1 * (total_steps + 100))


def check_alive(env, n: int, label: str) -> None:
    """Raise if an episode ended during timing (its steps would time something else)."""
    if len(env.agents) != n:
        raise RuntimeError(f"{label}: the episode ended during timing ({len(env.agents)} of "
                           f"{n} agents left)")


# -- statistics and targets ------------------------------------------------------------------
def summary(seconds) -> dict:
    """median, p99 and more of the finite values of ``seconds``, in us."""
    t = np.asarray(seconds, dtype=float) * 1e6
    t = t[np.isfinite(t)]
    if t.size == 0:
        return {"n": 0, "median": None, "p99": None}
    return {"n": int(t.size), "median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
            "p90": float(np.percentile(t, 90)), "mean": float(t.mean()), "min": float(t.min()),
            "max": float(t.max())}


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or not b else float(a / b)


def target(name: str, value: float | None, bound: float, kind: str, unit: str = "x") -> dict:
    """A target ``value <= bound`` (``kind="max"``) or ``value >= bound`` (``"min"``)."""
    ok = None if value is None else bool(value <= bound if kind == "max" else value >= bound)
    unit = unit if unit == "x" else f" {unit}"
    label = f"{name} {'<=' if kind == 'max' else '>='} {bound:g}{unit}"
    return {"label": label, "value": value, f"target_{kind}": bound, "unit": unit.strip(),
            "pass": ok}


def all_pass(targets: dict) -> bool:
    """False when any target FAILs, else True; a target that could not be judged (n/a, e.g.
    its reference was not run) neither passes nor fails and is listed by :func:`not_judged`."""
    return not any(t["pass"] is False for t in targets.values())


def not_judged(targets: dict) -> list[str]:
    """Labels of the targets that could not be judged (value n/a)."""
    return [t["label"] for t in targets.values() if t["pass"] is None]


def print_targets(targets: dict) -> None:
    for t in targets.values():
        unit = t["unit"] if t["unit"] == "x" else f" {t['unit']}"
        value = "n/a" if t["value"] is None else f"{t['value']:.2f}{unit}"
        print(f"  [{VERDICT[t['pass']]}] {t['label']}: {value}")
    na = not_judged(targets)
    print(f"  all judged targets: {VERDICT[all_pass(targets)]}"
          + (f" ({len(na)} n/a, not judged)" if na else ""))


def fmt(x: float | None, spec: str = ".0f") -> str:
    return "-" if x is None else format(x, spec)


# -- machine, versions, source ---------------------------------------------------------------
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
    """Commit, uncommitted files and file hashes of the code under test (others edit it)."""
    def git(*cmd: str) -> str:
        return subprocess.run(["git", *cmd], cwd=ROOT, text=True, capture_output=True,
                              timeout=10).stdout.strip()

    dirs = ("marine_env", "shields", "agents")
    return {"commit": git("rev-parse", "HEAD") or None,
            "uncommitted": git("status", "--porcelain", "--", *dirs).splitlines(),
            "sha256_12": {str(f.relative_to(ROOT)): hashlib.sha256(f.read_bytes()).hexdigest()[:12]
                          for d in dirs for f in sorted((ROOT / d).glob("*.py"))}}


def header(name: str, description: str, argv: list[str] | None, args) -> dict:
    """The first fields of a result JSON, taken before the code under test is loaded."""
    return {"benchmark": name, "description": description,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "command": ["python", "-m", f"scripts.{name}",
                        *(sys.argv[1:] if argv is None else argv)],
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "source": source_state()}


# -- flags -----------------------------------------------------------------------------------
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


# -- output ----------------------------------------------------------------------------------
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


def require_bench(module: str):
    """Import an optional benchmark dependency, or fail naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(f"{module} is needed for this benchmark: pip install -e '.[bench]' "
                          f"({err})") from err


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
