"""Scenarios: goals, points of interest, field of view, safety distance, initial states, T_bar.

Every scenario factory takes ``(n_agents, np_random, vessel, gamma, h_bar_gain)`` and returns a
:class:`Scenario`; the random ones draw only from ``np_random``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from marine_env.reach import start_margin
from marine_env.safety import SafetySpec
from marine_env.validation import is_real
from marine_env.vessel import PSI, STATE_DIM, VesselParams


def _frozen(name: str, array) -> np.ndarray:
    try:
        out = np.array(array, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"Scenario.{name}={array!r}: expected an array of numbers") from err
    if out.ndim != 2 or not np.all(np.isfinite(out)):
        raise ValueError(f"Scenario.{name}: expected a finite 2-D array, got shape {out.shape}"
                         f"{'' if np.all(np.isfinite(out)) else ' with NaN or inf'}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Scenario:
    """Task geometry (read-only). Units: m, rad, s.

    ``keep_off`` is the radius ``d_c`` of the keep-off barrier ``h_c`` around each point of
    interest (``marine_env.safety``; a departure from the paper, 0 turns it off).

    ``h_bar_gain`` is the gain ``k`` of the relative-degree-2 barrier ``h_bar = L_f h + ... + k h``
    under which the start is checked to lie inside ``{h_bar <= 0}``; the shield uses it by default.
    """

    name: str
    initial_states: np.ndarray  # (N, 6)
    goals: np.ndarray  # (N, 2)
    poi: np.ndarray  # (N, 2)
    fov_radius: float = 22.0
    fov_half_angle: float = np.pi / 3
    safety_distance: float = 1.0
    t_bar: float = 30.0
    goal_level: float = 0.1
    c1: float = 0.3
    c2: float = 0.5
    goal_blend_radius: float = 0.5
    h_bar_gain: float = 1.0
    arena: float = 14.0  # half-width of the square shown and sampled
    keep_off: float = 2.0  # d_c of the keep-off barrier h_c around each point of interest

    def __post_init__(self) -> None:
        for name in ("initial_states", "goals", "poi"):
            object.__setattr__(self, name, _frozen(name, getattr(self, name)))
        n = self.initial_states.shape[0]
        if self.initial_states.shape != (n, STATE_DIM) or n < 1:
            raise ValueError(f"Scenario.initial_states shape {self.initial_states.shape}: "
                             f"expected (N, {STATE_DIM}) with N >= 1")
        for name in ("goals", "poi"):
            if getattr(self, name).shape != (n, 2):
                raise ValueError(f"Scenario.{name} shape {getattr(self, name).shape}: "
                                 f"expected ({n}, 2)")
        for name in ("fov_radius", "safety_distance", "t_bar", "goal_level", "c1", "c2",
                     "goal_blend_radius", "h_bar_gain", "arena"):
            value = getattr(self, name)
            if not (is_real(value) and value > 0):
                raise ValueError(f"Scenario.{name}={value!r}: expected a finite value > 0")
        if not (is_real(self.keep_off) and 0 <= self.keep_off < self.fov_radius):
            raise ValueError(f"Scenario.keep_off={self.keep_off!r}: expected a finite value in "
                             f"[0, fov_radius={self.fov_radius}) (0 turns the keep-off off)")
        if not (is_real(self.fov_half_angle) and 0 < self.fov_half_angle < np.pi):
            raise ValueError(f"Scenario.fov_half_angle={self.fov_half_angle!r}: "
                             "expected a value in (0, pi)")

    @property
    def n_agents(self) -> int:
        return self.initial_states.shape[0]

    @cached_property
    def safety(self) -> SafetySpec:
        return SafetySpec(goals=self.goals, poi=self.poi, fov_radius=self.fov_radius,
                          fov_half_angle=self.fov_half_angle,
                          safety_distance=self.safety_distance, goal_level=self.goal_level,
                          c1=self.c1, c2=self.c2, goal_blend_radius=self.goal_blend_radius,
                          keep_off=self.keep_off)

    def start_margin(self, gamma: float) -> float:
        """Largest of ``h`` and ``h_bar`` at the start (negative: strictly inside every set);
        the pairs limited to those that can attain it (``marine_env.reach.start_margin``)."""
        return start_margin(self.initial_states, self.safety, gamma, self.h_bar_gain)


def _at_rest(positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    states = np.zeros((len(positions), STATE_DIM))
    states[:, :2] = positions
    states[:, PSI] = headings
    return states


def _heading_to(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    d = dst - src
    return np.arctan2(d[:, 1], d[:, 0])


def _linear_task(name: str, starts, goals, poi_ahead: float = 4.0, **kwargs) -> Scenario:
    """Each agent drives from its start to its goal looking at a point ``poi_ahead`` beyond it."""
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    direction = goals - starts
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    poi = goals + poi_ahead * direction
    reach = float(np.max(np.linalg.norm(starts - poi, axis=1)))
    kwargs.setdefault("fov_radius", reach + 2.0)
    return Scenario(name=name, initial_states=_at_rest(starts, _heading_to(starts, poi)),
                    goals=goals, poi=poi, **kwargs)


def paper(n_agents: int = 4, **_) -> Scenario:
    """The paper's 4-agent case study: four lanes crossing in a '#' around the centre.

    The paper gives no geometry; these numbers are ours. Two agents drive east and west on lanes
    5 m apart, two north and south; every east-west agent crosses the path of every north-south
    one (four crossing points at (+-2.5, +-2.5)). Starts are staggered (7 to 10 m from the centre)
    so that the crossings are not symmetric (a symmetric crossing deadlocks a CBF-QP): the
    conflicts are solvable by speed alone, which matters because a turn (tau_r) reaches the
    pairwise barriers only at relative degree 3. Each point of interest lies 4 m beyond the goal on
    the line of travel, so looking at it is compatible with driving to the goal.
    """
    if n_agents != 4:
        raise ValueError(f"scenario 'paper' has 4 agents, got n_agents={n_agents}")
    starts = [(-7.0, 2.5), (8.0, -2.5), (-2.5, -9.0), (2.5, 10.0)]
    goals = [(8.0, 2.5), (-8.0, -2.5), (-2.5, 8.0), (2.5, -8.0)]
    return _linear_task("paper", starts, goals, t_bar=30.0, safety_distance=1.0,
                        h_bar_gain=2.0)


def head_on(n_agents: int = 2, **_) -> Scenario:
    """Two agents swapping places on nearly the same line (0.4 m lane offset)."""
    if n_agents != 2:
        raise ValueError(f"scenario 'head_on' has 2 agents, got n_agents={n_agents}")
    return _linear_task("head_on", [(-8.0, 0.2), (8.0, -0.2)], [(8.0, 0.2), (-8.0, -0.2)],
                        t_bar=30.0)


def crossing(n_agents: int = 2, **_) -> Scenario:
    """Two agents crossing at right angles, one slightly ahead of the other."""
    if n_agents != 2:
        raise ValueError(f"scenario 'crossing' has 2 agents, got n_agents={n_agents}")
    return _linear_task("crossing", [(-8.0, 0.0), (0.0, -9.0)], [(8.0, 0.0), (0.0, 8.0)],
                        t_bar=30.0)


def circle(n_agents: int = 4, np_random: np.random.Generator | None = None, **_) -> Scenario:
    """Agents on a circle of radius 8 m swapping to the antipode, with a small seeded jitter
    on the goals to break the symmetry."""
    rng = np_random if np_random is not None else np.random.default_rng(0)
    angles = 2 * np.pi * np.arange(n_agents) / n_agents
    radius = max(8.0, 1.2 * n_agents)
    starts = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    goals = -starts + rng.uniform(-0.5, 0.5, size=starts.shape)
    return _linear_task("circle", starts, goals, t_bar=40.0, arena=radius + 6.0)


def start_gap(gamma: float, h_bar_gain: float, safety_distance: float = 1.0) -> float:
    """Distance at which two vessels at rest have ``h_ij < 0`` and ``h_bar_ij < 0`` under
    ``gamma``, with a 10 % margin: at rest ``h_bar_ij = 4 gamma D + k (d_s^2 - D^2) < 0`` iff
    ``D > 2 gamma / k + sqrt((2 gamma / k)^2 + d_s^2)``."""
    ratio = 2.0 * gamma / h_bar_gain
    return 1.1 * (ratio + np.sqrt(ratio**2 + safety_distance**2))


def circle_swap(n_agents: int = 64, np_random: np.random.Generator | None = None,
                vessel: VesselParams | None = None, gamma: float = 0.5, h_bar_gain: float = 1.0,
                **_) -> Scenario:
    """A dense swap for any N: the agents evenly on a circle, neighbours ``1.5 start_gap`` apart
    (radius at least 8 m), each driving to its antipode (a seeded jitter of 0.2 m on the goals
    breaks the symmetry) looking at a point 4 m beyond it; all paths cross the centre."""
    rng = np_random if np_random is not None else np.random.default_rng(0)
    spacing = 1.5 * start_gap(gamma, h_bar_gain)
    radius = max(8.0, spacing / (2.0 * np.sin(np.pi / max(n_agents, 2))))
    angles = 2 * np.pi * np.arange(n_agents) / n_agents
    starts = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    goals = -starts + rng.uniform(-0.2, 0.2, size=starts.shape)
    speed = 0.5 * (vessel if vessel is not None else VesselParams()).terminal_speeds()[0]
    return _linear_task("circle_swap", starts, goals, h_bar_gain=h_bar_gain,
                        t_bar=float(np.ceil(2 * radius / speed + 10.0)), arena=radius + 6.0)


def random(n_agents: int = 4, np_random: np.random.Generator | None = None,
           vessel: VesselParams | None = None, gamma: float = 0.5, h_bar_gain: float = 1.0,
           max_tries: int = 200, min_gap: float | None = None, **_) -> Scenario:
    """N agents with random starts and goals; every start strictly inside every safe set.

    Agents are placed one by one (random sequential placement) in a square of half-width
    ``max(8 + 1.5 sqrt(N), 2.5 sqrt(N))`` (the second term, from N = 64 on, keeps about 25 m^2
    per agent, where the placement is quick; with the first alone the goals' 3 d_s discs would
    exceed the jamming density of random placement near N = 1000): a start at least
    ``start_gap`` from the others (the gap that puts ``h_ij`` and ``h_bar_ij`` at rest below zero
    under ``gamma``), a goal 6-12 m away (reachable in ``t_bar`` at half the vessel's top speed)
    and at least ``3 d_s`` from the other goals, the point of interest 4 m beyond the goal. The
    whole draw is then checked: ``h < 0`` and ``h_bar < 0`` for every barrier at the start.
    ``min_gap`` (``EnvConfig.start_gap``) replaces ``start_gap`` where it is larger, and the
    square's half-width grows to ``2.5 sqrt(N) min_gap / start_gap``.
    """
    rng = np_random if np_random is not None else np.random.default_rng(0)
    vessel = vessel if vessel is not None else VesselParams()
    d_s = 1.0
    base = start_gap(gamma, h_bar_gain, d_s)
    gap = base if min_gap is None else max(base, min_gap)
    half = max(8.0 + 1.5 * np.sqrt(n_agents), 2.5 * (gap / base) * np.sqrt(n_agents))
    speed = 0.5 * vessel.terminal_speeds()[0]
    for _ in range(max_tries):
        starts, goals = np.empty((n_agents, 2)), np.empty((n_agents, 2))
        placed = 0
        for _attempt in range(200 * n_agents):
            start = rng.uniform(-half, half, size=2)
            heading = rng.uniform(-np.pi, np.pi)
            goal = start + rng.uniform(6.0, 12.0) * np.array([np.cos(heading), np.sin(heading)])
            if np.any(np.abs(goal) > half):
                continue
            if placed and (np.linalg.norm(starts[:placed] - start, axis=1).min() < gap
                           or np.linalg.norm(goals[:placed] - goal, axis=1).min() < 3 * d_s):
                continue
            starts[placed], goals[placed] = start, goal
            placed += 1
            if placed == n_agents:
                break
        if placed < n_agents:
            continue
        length = np.linalg.norm(goals - starts, axis=1)
        scenario = _linear_task("random", starts, goals, safety_distance=d_s,
                                t_bar=float(np.ceil(length.max() / speed + 10.0)),
                                h_bar_gain=h_bar_gain, arena=half + 6.0)
        if scenario.start_margin(gamma) < -1e-3:
            return scenario
    raise RuntimeError(f"random scenario: no valid draw for n_agents={n_agents} "
                       f"in {max_tries} tries")


SCENARIOS = {"paper": paper, "random": random, "head_on": head_on, "crossing": crossing,
             "circle": circle, "circle_swap": circle_swap}
#: Scenarios drawn from the env's generator (rebuilt at every reset).
RANDOMIZED = ("random", "circle", "circle_swap")


def make_scenario(name: str, n_agents: int, np_random: np.random.Generator,
                  vessel: VesselParams, gamma: float, h_bar_gain: float | None = None,
                  start_gap: float | None = None) -> Scenario:
    """Build scenario ``name``; ``h_bar_gain`` overrides the scenario's default gain,
    ``start_gap`` the random scenario's least distance between starts (where larger)."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario={name!r}: expected one of {sorted(SCENARIOS)}")
    own_gain = name in ("random", "circle_swap")  # their geometry depends on the gain
    kwargs = {"h_bar_gain": h_bar_gain} if h_bar_gain is not None and own_gain else {}
    if start_gap is not None and name == "random":
        kwargs["min_gap"] = start_gap
    scenario = SCENARIOS[name](n_agents=n_agents, np_random=np_random, vessel=vessel,
                               gamma=gamma, **kwargs)
    if h_bar_gain is not None and not own_gain:
        scenario = replace(scenario, h_bar_gain=h_bar_gain)
    return scenario
