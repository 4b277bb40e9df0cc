"""The red-team search of the shield's per-step certificate, over random scenarios.

``shields.certificate``: a barrier certified on a step stays ``h <= 0`` at every instant of the
held step, for every current ``|w| <= gamma`` and every true state within ``eps`` of ``x_hat``.
For random scenarios of ``N`` agents this module draws estimated states near a barrier's
boundary (``sampling``), proposals there, runs the filter (``shields.filter.SafetyFilter``)
under each margin, and for every barrier it certifies looks for the worst true state and
current (``worst_case``). A certified barrier whose true ``h`` leaves ``{h <= 0}`` within the
step is a counterexample, kept with everything that replays it (:func:`replay_counterexample`).
The placed barrier where it is *not* certified is searched the same way: how often those leave
their set shows the search can find departures.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

import marine_env
from agents.redteam_search.first_level import FirstLevel
from agents.redteam_search.held_step import replay
from agents.redteam_search.sampling import BoundarySampler, pose_gradient, proposals
from agents.redteam_search.worst_case import (
    Effort,
    Found,
    Geometry,
    SearchSettings,
    Targets,
    WorstCase,
)
from marine_env.disturbances import CURRENTS
from marine_env.physics import pack_vessel
from marine_env.safety import KIND_NAMES, N_KINDS, PAIR
from marine_env.validation import check_choice, check_int, check_positive
from shields.config import MARGINS, ShieldConfig
from shields.filter import FilterModel, SafetyFilter

#: Most counterexamples kept per cell and margin (all are counted).
KEEP_COUNTEREXAMPLES = 50
#: A first-level excess above this counts as a break of the certificate's chain (round-off).
FIRST_LEVEL_TOL = 1e-9
#: A smoke run (``--quick``, the tests): few states, a lighter search.
QUICK = {"n_agents": (2, 3), "scenarios": 1, "states": 6, "substeps": 4,
         "effort": Effort(directions=8, random_points=8, iterations=3)}


@dataclass(frozen=True)
class RedTeamConfig:
    """One run: ``states`` near-boundary states per barrier kind, spread over ``scenarios``
    random scenarios per agent count; ``band``: how far below 0 the placed level may sit
    (``sampling``); the shield options and ``margins`` compared; ``substeps``: the held step's
    RK4 sub-steps where ``h`` is checked; the search's ``effort`` (``worst_case.Effort``)."""

    n_agents: tuple = (2, 3, 4)
    scenarios: int = 2
    states: int = 100
    band: float = 0.5
    current: str = "adversarial"
    seed: int = 0
    margins: tuple = ("local", "full")
    shield_options: dict = field(default_factory=dict)
    substeps: int = 10
    effort: Effort = Effort()

    def __post_init__(self) -> None:
        where = "RedTeamConfig"
        if not isinstance(self.n_agents, (tuple, list)) or not self.n_agents:
            raise ValueError(f"{where}.n_agents={self.n_agents!r}: expected agent counts")
        object.__setattr__(self, "n_agents", tuple(
            check_int(f"{where}.n_agents", n, 2) for n in self.n_agents))  # a pair needs two
        for name in ("scenarios", "states", "substeps"):
            object.__setattr__(self, name, check_int(f"{where}.{name}", getattr(self, name), 1))
        object.__setattr__(self, "band", check_positive(f"{where}.band", self.band))
        check_choice(f"{where}.current", self.current, CURRENTS)
        if not self.margins:
            raise ValueError(f"{where}.margins=(): expected one or more of {list(MARGINS)}")
        for margin in self.margins:
            check_choice(f"{where}.margins", margin, MARGINS)
        if not isinstance(self.effort, Effort):
            raise ValueError(f"{where}.effort={self.effort!r}: expected an Effort")


def _tally() -> dict:
    """Per kind: certified barriers searched (``near_boundary``: of them, with ``h_hat`` or
    ``h_bar_hat`` within the band, ascended; ``certified_on_fallback``: of them, on a step
    whose QP fell back, ``shields.fallback``), noise samples and (noise, current) cases, the
    largest true ``h`` found on a certified step (the certificate's, and the time in the step
    where it was found; ``closest_env``: the env's), the first level's largest excess over its
    bound (:func:`_first_level`: certified barriers with ``s`` within the band, searched) and
    how often it was positive, counterexamples; the placed barrier's steps, certified and its
    closest; the placed barrier where uncertified: searched, departures found, closest."""
    return {"certified": 0, "near_boundary": 0, "certified_on_fallback": 0, "evaluations": 0,
            "cases": 0, "closest": -np.inf, "closest_at": None, "closest_env": -np.inf,
            "first_level_searched": 0, "first_level_max": -np.inf, "first_level_breaks": 0,
            "counterexamples": 0, "placed_steps": 0, "placed_certified": 0,
            "placed_closest": -np.inf, "uncertified_searched": 0, "uncertified_departures": 0,
            "uncertified_closest": -np.inf}


class _Target(NamedTuple):
    """One barrier of one filtered step to search."""

    step: dict
    barrier: int
    certified: bool
    deep: bool  # ascended (near the boundary, or the placed barrier)
    placed: bool  # the barrier the state was placed by


@dataclass
class MarginResult:
    """Per barrier kind the tallies of one margin (:func:`_tally`'s keys), and the kept
    counterexamples and breaks of the first level's chain (:func:`_record`'s)."""

    kinds: dict = field(default_factory=lambda: {k: _tally() for k in KIND_NAMES})
    counterexamples: list = field(default_factory=list)
    first_level_breaks: list = field(default_factory=list)
    steps: int = 0  # filter calls
    certified_steps: int = 0  # of them, with at least one certified barrier


def run_cell(config: RedTeamConfig, eps: float, gamma: float, progress=None) -> dict:
    """The search at one ``(eps, gamma)``: per margin a :class:`MarginResult` (as a dict) and the
    states placed per kind. ``progress``: called with the scenario's label, or None."""
    rng = np.random.default_rng([config.seed, round(1e6 * eps), round(1e6 * gamma)])
    placed_count = {k: 0 for k in KIND_NAMES}
    attempts = {k: 0 for k in KIND_NAMES}
    results = {margin: MarginResult() for margin in config.margins}
    runs = [(n, i) for n in config.n_agents for i in range(config.scenarios)]
    per_run = int(np.ceil(config.states / len(runs)))
    for n, index in runs:
        scenario = {"n_agents": n, "seed": config.seed + 1000 * n + index, "eps": eps,
                    "gamma": gamma, "current": config.current}
        if progress is not None:
            progress(f"eps={eps} gamma={gamma} N={n} scenario {index}")
        filters = filters_for(scenario, config)
        sampler = BoundarySampler(filters[config.margins[0]], config.band, rng)
        states = []
        for kind in range(N_KINDS):
            got = 0
            for _ in range(5 * per_run):
                if got == per_run:
                    break
                attempts[KIND_NAMES[kind]] += 1
                placed = sampler.place(kind)
                if placed is not None:
                    states.append(placed)
                    got += 1
            placed_count[KIND_NAMES[kind]] += got
        for margin, filt in filters.items():
            _search_scenario(filt, states, scenario, config, eps, gamma, rng, results[margin])
    return {"eps": eps, "gamma": gamma, "current": _current(config.current, gamma),
            "per_vessel_current": not filters[config.margins[0]].model.uniform_current,
            "band": config.band, "placed": placed_count, "attempts": attempts,
            "margins": {m: r.__dict__ for m, r in results.items()}}


def _current(current: str, gamma: float) -> str:
    return current if gamma > 0 else "none"


def make_env(scenario: dict):
    """The env of a scenario record (``n_agents, seed, eps, gamma, current``), reset on its
    seed: what the filter's model is read from."""
    eps, gamma = scenario["eps"], scenario["gamma"]
    env = marine_env.parallel_env(n_agents=scenario["n_agents"], scenario="random",
                                  current=_current(scenario["current"], gamma), gamma=gamma,
                                  noise="uniform" if eps > 0 else "none", eps=eps)
    env.reset(seed=scenario["seed"])
    return env.unwrapped


def filters_for(scenario: dict, config: RedTeamConfig) -> dict:
    """Per margin of ``config`` a filter of the scenario record's env, with its shield options."""
    model = FilterModel.from_env(make_env(scenario))
    return {margin: SafetyFilter(model, ShieldConfig.from_options(
        {**config.shield_options, "margin": margin})) for margin in config.margins}


def _search_scenario(filt: SafetyFilter, states: list, scenario: dict, config: RedTeamConfig,
                     eps: float, gamma: float, rng: np.random.Generator,
                     result: MarginResult) -> None:
    """Every placed state x every proposal through ``filt``; each certified barrier (and the
    placed one where uncertified) searched for its worst case, tallied into ``result``."""
    meta = _filter_steps(filt, states, config, rng, result)
    if not meta:
        return
    model, spec = filt.model, filt.spec
    targets, gradients = _targets(filt, meta)
    settings = SearchSettings(eps=eps, gamma=gamma, per_vessel=not model.uniform_current,
                              dt=model.dt, substeps=config.substeps, effort=config.effort)
    geometry = Geometry(spec.safety_distance, spec.fov_radius, spec.fov_half_angle,
                        spec.keep_off, spec.pair_lead)
    worst = WorstCase(geometry, pack_vessel(model.vessel), settings, rng)
    found = worst.search(targets, gradients, np.array([target.deep for target in meta]))
    chain = _first_level(filt, meta, targets, gradients, found, settings, geometry, rng, config)
    for t, target in enumerate(meta):
        _tally_target(result, target, targets.kind[t], found, chain, t, filt, scenario, config)


def _first_level(filt: SafetyFilter, meta: list, targets: Targets, gradients: np.ndarray,
                 found, settings: SearchSettings, geometry: Geometry,
                 rng: np.random.Generator, config: RedTeamConfig) -> Found:
    """Per target the worst first-level excess found (``first_level``; its ``value``, ``-inf``
    where not searched): for the certified near-boundary targets whose ``s`` is within the
    band, the same search (one start, fewer iterations), each under the current worst for its
    ``h``."""
    chained = np.flatnonzero([t.certified and t.deep
                              and t.step["rows"].s[t.barrier] >= -config.band for t in meta])
    n = len(meta)
    out = Found(np.full(n, -np.inf), np.full(n, -np.inf), np.zeros((n, 12)), np.zeros((n, 4)),
                np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                np.zeros(n, dtype=np.int64))
    if len(chained) == 0:
        return out
    s = np.array([meta[t].step["rows"].s[meta[t].barrier] for t in chained])
    delta = np.array([meta[t].step["delta"][meta[t].barrier] for t in chained])
    objective = FirstLevel(filt, s, delta, found.current[chained], config.substeps)
    effort = settings.effort
    lighter = replace(settings, effort=replace(effort, starts=1,
                                               iterations=max(effort.iterations // 2, 1)))
    search = WorstCase(geometry, pack_vessel(filt.model.vessel), lighter, rng,
                       objective=objective)
    chain = search.search(targets.subset(chained), gradients[chained],
                          np.ones(len(chained), dtype=bool))
    for name in ("value", "env_value", "noise", "current", "step", "evaluations", "cases"):
        getattr(out, name)[chained] = getattr(chain, name)
    return out


def _filter_steps(filt: SafetyFilter, states: list, config: RedTeamConfig,
                  rng: np.random.Generator, result: MarginResult) -> list:
    """Every placed state x every proposal through ``filt``: the barriers to search
    (:class:`_Target`), each certified one and the placed one."""
    model, meta = filt.model, []
    for placed in states:
        for name, proposal in proposals(filt, placed, rng).items():
            filt.reset()  # no warm start: a replay from the record gives the same answer
            applied, report = filt.filter(placed.x_hat, proposal)
            lay = filt.layout
            rows = filt.rows(placed.x_hat, lay)
            result.steps += 1
            certified = report.certified_barrier
            result.certified_steps += bool(certified.any())
            placed_here = ((lay.kind == placed.kind)
                           & (lay.agent_a == model.layout.agent_a[placed.barrier])
                           & (lay.agent_b == model.layout.agent_b[placed.barrier]))
            near = (rows.h_hat >= -config.band) | (rows.h_bar_hat >= -config.band)
            step = {"x_hat": placed.x_hat, "proposal": proposal, "applied": applied,
                    "name": name, "layout": lay, "rows": rows, "delta": report.delta_cbf,
                    "tau": applied * model.action_scale, "fallback": report.fallback}
            for m in np.flatnonzero(certified | placed_here):
                meta.append(_Target(step, int(m), bool(certified[m]),
                                    bool(near[m] | placed_here[m]), bool(placed_here[m])))
    return meta


def _tally_target(result: MarginResult, target: _Target, kind: int, found: Found,
                  chain: Found, t: int, filt: SafetyFilter, scenario: dict,
                  config: RedTeamConfig) -> None:
    """Target ``t``'s worst cases (its ``h``: ``found``; its first level: ``chain``) into its
    kind's tally (:func:`_tally`) and, for a counterexample or a break of the chain, its
    record into ``result``."""
    tally = result.kinds[KIND_NAMES[kind]]
    tally["evaluations"] += int(found.evaluations[t] + chain.evaluations[t])
    tally["cases"] += int(found.cases[t] + chain.cases[t])
    value, excess = float(found.value[t]), float(chain.value[t])
    if target.placed:
        tally["placed_steps"] += 1
    if not target.certified:
        tally["uncertified_searched"] += 1
        tally["uncertified_departures"] += value > 0.0
        tally["uncertified_closest"] = max(tally["uncertified_closest"], value)
        return
    tally["certified"] += 1
    tally["near_boundary"] += target.deep
    tally["certified_on_fallback"] += target.step["fallback"] != "none"
    at = float(found.step[t]) * filt.model.dt / config.substeps
    if value > tally["closest"]:
        tally["closest"], tally["closest_at"] = value, at
    tally["closest_env"] = max(tally["closest_env"], float(found.env_value[t]))
    if target.placed:
        tally["placed_certified"] += 1
        tally["placed_closest"] = max(tally["placed_closest"], value)
    if np.isfinite(excess):
        tally["first_level_searched"] += 1
        tally["first_level_max"] = max(tally["first_level_max"], excess)
    if excess > FIRST_LEVEL_TOL:
        tally["first_level_breaks"] += 1
        if len(result.first_level_breaks) < KEEP_COUNTEREXAMPLES:
            result.first_level_breaks.append({
                **_record(filt, scenario, target, chain.noise[t], chain.current[t], config),
                "excess": excess,
                "time": float(chain.step[t]) * filt.model.dt / config.substeps})
    if value > 0.0:
        tally["counterexamples"] += 1
        if len(result.counterexamples) < KEEP_COUNTEREXAMPLES:
            result.counterexamples.append({
                **_record(filt, scenario, target, found.noise[t], found.current[t], config),
                "value": value, "env_value": float(found.env_value[t]), "time": at})


def _targets(filt: SafetyFilter, meta: list) -> tuple[Targets, np.ndarray]:
    """The :class:`worst_case.Targets` of ``meta`` and their screening directions (T, 2, 12):
    the gradients of ``h`` and of ``h_bar`` at the estimate."""
    n = len(meta)
    kind, x_a, x_b = np.empty(n, dtype=np.int64), np.empty((n, 6)), np.empty((n, 6))
    tau_a, tau_b, poi = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    gradients = np.zeros((n, 2, 12))
    poi_all = filt.spec.poi
    for t, (step, m, *_) in enumerate(meta):
        lay, x, tau = step["layout"], step["x_hat"], step["tau"]
        a = lay.agent_a[m]
        b = lay.agent_b[m] if lay.kind[m] == PAIR else a
        kind[t] = lay.kind[m]
        x_a[t], x_b[t], tau_a[t], tau_b[t], poi[t] = x[a], x[b], tau[a], tau[b], poi_all[a]
        gradients[t, 0] = pose_gradient(x, filt, m) if lay is filt.model.layout else 0.0
        gradients[t, 1] = step["rows"].grad_h_bar[m]
    return Targets(kind, x_a, x_b, tau_a, tau_b, poi), gradients


def _noise_and_current(n_agents: int, a: int, b: int, noise: np.ndarray,
                       current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The joint ``n`` (N, 6) and per-vessel current (N, 2) of a target's worst case."""
    n, w = np.zeros((n_agents, 6)), np.zeros((n_agents, 2))
    n[a], w[a] = noise[:6], current[:2]
    if b != a:
        n[b], w[b] = noise[6:], current[2:]
    return n, w


def _record(filt: SafetyFilter, scenario: dict, target: _Target, noise: np.ndarray,
            current: np.ndarray, config: RedTeamConfig) -> dict:
    """What replays a target's case (``noise`` (12,) and ``current`` (4,) of its slots), and
    the barrier's largest value over the step replayed by ``held_step.replay`` (each vessel
    integrated under its own current; ``replayed``: the certificate's ``h``, ``replayed_env``:
    the env's)."""
    step, m = target.step, target.barrier
    lay = step["layout"]
    a = int(lay.agent_a[m])
    b = int(lay.agent_b[m]) if lay.kind[m] == PAIR else a
    n, w = _noise_and_current(len(step["x_hat"]), a, b, noise, current)
    model = filt.model
    replayed = replay(step["x_hat"] + n, step["tau"], w, pack_vessel(model.vessel), model.dt,
                      config.substeps, [filt.spec, model.scenario.safety], lay)
    return {"scenario": scenario, "shield": {**config.shield_options,
                                             "margin": filt.config.margin},
            "substeps": config.substeps, "barrier": m, "name": lay.names[m],
            "kind": KIND_NAMES[lay.kind[m]], "proposal_kind": step["name"],
            "x_hat": step["x_hat"].tolist(), "proposal": step["proposal"].tolist(),
            "applied": step["applied"].tolist(), "noise": n.tolist(), "current": w.tolist(),
            "replayed": float(replayed[0][m]), "replayed_env": float(replayed[1][m])}


def replay_counterexample(record: dict) -> dict:
    """Rebuild a counterexample's scenario and filter, filter its ``x_hat`` and proposal again
    and replay the step: ``{"applied", "certified", "value", "env_value"}`` (the barrier's
    largest true value over the step, the certificate's ``h`` and the env's)."""
    model = FilterModel.from_env(make_env(record["scenario"]))
    filt = SafetyFilter(model, ShieldConfig.from_options(record["shield"]))
    x_hat = np.array(record["x_hat"])
    applied, report = filt.filter(x_hat, np.array(record["proposal"]))
    m = record["barrier"]
    values = replay(x_hat + np.array(record["noise"]), applied * model.action_scale,
                    np.array(record["current"]), pack_vessel(model.vessel), model.dt,
                    record["substeps"], [filt.spec, model.scenario.safety], filt.layout)
    return {"applied": applied, "certified": bool(report.certified_barrier[m]),
            "value": float(values[0][m]), "env_value": float(values[1][m])}
