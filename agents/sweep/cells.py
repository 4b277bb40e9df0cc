"""Benchmark sweeps: a grid of cells (policy x shield x strategy x current x noise x N x seeds),
each cell a few episodes of :func:`agents.rollout.monte_carlo` (true state, every sub-step), and
the runner of one cell. Running them (Ray, a process pool, in turn; resuming) is
:mod:`agents.sweep.executors`; the table, summary and plots :mod:`agents.sweep.report`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass

import marine_env
from agents.registry import POLICY_NAMES, policy_factory
from agents.rollout import EpisodeStats, monte_carlo, run_episode
from shields import Shield
from shields.config import ShieldConfig

#: ``none``: the bare env; ``filter``: ``Shield(env, clf=False)``; ``full``: ``Shield(env)``.
SHIELDS = ("none", "filter", "full")
#: Strategies of the shield (``Shield(env, mode=...)``); ``none`` cells have no strategy (``-``).
MODES = ("centralized", "decentralized")
NO_MODE = "-"
#: Policies built per episode from its seed (``random``, ``redteam``) or without one.


def mode_options(mode: str) -> dict:
    """Shield options of strategy ``mode``, checked against the installed ``ShieldConfig``: one
    without a ``mode`` field has only its centralized QP (then ``{}``)."""
    if mode not in MODES:
        raise ValueError(f"SweepGrid.modes: {mode!r}: expected one of {MODES}")
    if "mode" not in {f.name for f in dataclasses.fields(ShieldConfig)}:
        if mode == "centralized":
            return {}
        raise ValueError(f"SweepGrid.modes: {mode!r} needs Shield(env, mode=...), which the "
                         "installed shields.ShieldConfig does not have (it has no `mode` field: "
                         "only its centralized QP)")
    try:
        ShieldConfig(mode=mode)
    except (TypeError, ValueError) as err:
        raise ValueError(f"SweepGrid.modes: {mode!r} rejected by ShieldConfig ({err})") from err
    return {"mode": mode}


@dataclass(frozen=True)
class Cell:
    """One unit of work: ``seeds`` episodes of one configuration."""

    policy: str
    shield: str
    mode: str
    scenario: str
    current: str
    gamma: float
    noise: str
    eps: float
    n_agents: int
    max_time: float | None
    seeds: tuple

    def params(self) -> dict:
        """The configuration (everything but the seeds), the table's leading columns."""
        out = dataclasses.asdict(self)
        del out["seeds"]
        return out

    @property
    def key(self) -> str:
        """File name of the cell's result: readable parameters and a hash of all of them."""
        digest = hashlib.sha1(json.dumps(dataclasses.asdict(self), sort_keys=True).encode())
        return (f"{self.policy}_{self.shield}_{self.mode}_{self.scenario}_{self.current}"
                f"{self.gamma:g}_{self.noise}{self.eps:g}_n{self.n_agents}"
                f"_s{self.seeds[0]}-{self.seeds[-1]}_{digest.hexdigest()[:10]}")

    def make_env(self):
        """The env of this cell, behind its shield (``none``: the bare env)."""
        env = marine_env.parallel_env(
            n_agents=self.n_agents, scenario=self.scenario, current=self.current,
            gamma=self.gamma, noise=self.noise, eps=self.eps, max_time=self.max_time)
        if self.shield == "none":
            return env
        options = {} if self.mode == NO_MODE else mode_options(self.mode)
        return Shield(env, clf=self.shield == "full", **options)


def _tuple(name: str, values, kind) -> tuple:
    values = (values,) if isinstance(values, str | int | float) else values
    if not isinstance(values, Iterable) or isinstance(values, dict):
        raise ValueError(f"SweepGrid.{name}={values!r}: expected a sequence")
    values = tuple(values)
    if not values or not all(isinstance(v, kind) and not isinstance(v, bool) for v in values):
        raise ValueError(f"SweepGrid.{name}={values!r}: expected a non-empty sequence of "
                         f"{getattr(kind, '__name__', kind)}")
    return tuple(dict.fromkeys(values))  # order kept, repeats dropped


def _choices(name: str, values: tuple, allowed) -> None:
    bad = [v for v in values if v not in allowed]
    if bad:
        raise ValueError(f"SweepGrid.{name}: {bad[0]!r}: expected one of {list(allowed)}")


@dataclass(frozen=True)
class SweepGrid:
    """The grid: every combination of the axes, each over ``episodes`` seeds from ``seed`` on
    (``seeds_per_cell`` episodes per cell). A zero ``gamma`` (``eps``) runs without current
    (noise); ``none`` cells have no strategy: such cells are run once."""

    policies: tuple = ("random",)
    shields: tuple = SHIELDS
    modes: tuple = ("centralized",)
    currents: tuple = ("adversarial",)
    gammas: tuple = (0.5,)
    noises: tuple = ("adversarial",)
    epss: tuple = (0.2,)
    n_agents: tuple = (4,)
    episodes: int = 20
    seed: int = 20000
    seeds_per_cell: int = 5
    scenario: str = "random"
    max_time: float | None = None

    def __post_init__(self) -> None:
        for name, kind in (("policies", str), ("shields", str), ("modes", str),
                           ("currents", str), ("noises", str), ("gammas", int | float),
                           ("epss", int | float), ("n_agents", int)):
            object.__setattr__(self, name, _tuple(name, getattr(self, name), kind))
        _choices("policies", self.policies, POLICY_NAMES)
        _choices("shields", self.shields, SHIELDS)
        if set(self.shields) - {"none"}:
            for mode in self.modes:
                mode_options(mode)
        for name, low in (("episodes", 1), ("seeds_per_cell", 1), ("seed", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"SweepGrid.{name}={value!r}: expected an integer >= {low}")
        for values in itertools.product(self.currents, self.gammas, self.noises, self.epss,
                                        self.n_agents):  # the env's own checks, named here
            current, gamma, noise, eps, n = values
            try:
                marine_env.EnvConfig(n_agents=n, scenario=self.scenario, current=current,
                                     gamma=gamma, noise=noise, eps=eps, max_time=self.max_time)
            except ValueError as err:
                raise ValueError(f"SweepGrid: {err}") from err

    def cells(self) -> list[Cell]:
        """Every cell, in a fixed order, without repeats."""
        seeds = list(range(self.seed, self.seed + self.episodes))
        blocks = [tuple(seeds[i:i + self.seeds_per_cell])
                  for i in range(0, len(seeds), self.seeds_per_cell)]
        cells = {}
        for (policy, shield, mode, current, gamma, noise, eps, n, block) in itertools.product(
                self.policies, self.shields, self.modes, self.currents, self.gammas,
                self.noises, self.epss, self.n_agents, blocks):
            cell = Cell(policy=policy, shield=shield, mode=NO_MODE if shield == "none" else mode,
                        scenario=self.scenario, current=current if gamma > 0 else "none",
                        gamma=float(gamma), noise=noise if eps > 0 else "none", eps=float(eps),
                        n_agents=int(n), max_time=self.max_time, seeds=block)
            cells.setdefault(cell, None)
        return list(cells)


def episode_row(cell: Cell, stats: EpisodeStats) -> dict:
    """One table row: the cell's parameters and the episode's true-state figures (rates per
    agent-step; shield figures None when unshielded; ``step_ms``: process time per env step)."""
    per_step, first = max(stats.agent_steps, 1), stats.first_violation

    def shield_rate(count):
        return count / per_step if stats.shielded else None
    return {
        **cell.params(), "seed": stats.seed, "steps": stats.steps,
        "agent_steps": stats.agent_steps, "violated": stats.violated,
        "violating_agent_steps": stats.violating_agent_steps,
        "unflagged_violations": stats.unflagged_violations,
        "worst_h": max(stats.worst.values()),
        "first_violation": first["barrier"] if first else None,
        "first_violation_t": first["t"] if first else None,
        "first_violation_fallback": first["fallback"] if first else None,
        "collision": stats.collision,
        "fov_violation": stats.fov_violation,
        "reach": stats.reached_by_t_bar / stats.n_agents,
        "fallback_rate": shield_rate(stats.fallback_agent_steps),
        "certified_fraction": shield_rate(stats.certified_agent_steps),
        "intervention": shield_rate(stats.intervention_sum),
        **{f"safety_{k}": shield_rate(n) for k, n in stats.safety.items()},
        "brake_steps": stats.brake_steps, "env_return": stats.env_return,
        "cpu_s": stats.cpu_s, "step_ms": 1e3 * stats.cpu_s / max(stats.steps, 1),
    }


_WARMED: set = set()  # (policy, shield, mode) this process has stepped: compiled and loaded


def run_cell(cell: Cell) -> dict:
    """Run one cell: ``{"key", "cell", "rows", "wall_s", "pid"}`` (a row per episode). The first
    cell of a kind in a process first steps a throw-away episode twice, so that compiling and
    loading (numba, the policy) stay out of the episodes' process time."""
    start = time.perf_counter()
    make_policy = policy_factory(cell.policy)
    env = cell.make_env()
    kind = (cell.policy, cell.shield, cell.mode)
    if kind not in _WARMED:
        run_episode(env, make_policy(cell.seeds[0]), cell.seeds[0], max_steps=2)
        _WARMED.add(kind)
    episodes, _ = monte_carlo(lambda: env, make_policy, cell.seeds, progress=False)
    return {"key": cell.key, "cell": dataclasses.asdict(cell),
            "rows": [episode_row(cell, e) for e in episodes],
            "wall_s": time.perf_counter() - start, "pid": os.getpid()}
