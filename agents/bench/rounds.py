"""Interleaved timing rounds, the measurement every benchmark script shares.

A benchmark is a list of :class:`Case` objects. :func:`run_interleaved` builds and warms up each
one first (compilation and calibration excluded), then times them in rounds: each round runs one
block of every case, in a seeded random order, with ``gc.collect()`` before each block, so that
machine noise lands on all of them alike. :func:`make_env` is the env a case times at N.
"""

from __future__ import annotations

import gc
import importlib
import sys
import time

import numpy as np
from tqdm import tqdm

import marine_env
from agents.bench.stats import summary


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
    # twice the steps run at the default dt = 0.05; check_alive() tells if that falls short
    return marine_env.parallel_env(n_agents=n, scenario=scenario_for(n),
                                   max_time=0.1 * (total_steps + 100))


def check_alive(env, n: int, label: str) -> None:
    """Raise if an episode ended during timing (its steps would time something else)."""
    if len(env.agents) != n:
        raise RuntimeError(f"{label}: the episode ended during timing ({len(env.agents)} of "
                           f"{n} agents left)")


def require_bench(module: str):
    """Import an optional benchmark dependency, or fail naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(f"{module} is needed for this benchmark: pip install -e '.[bench]' "
                          f"({err})") from err
