"""What the shield reports every step: per agent under ``info[agent]["shield"]``, plus a flat
view of scalars under ``info[agent]["shield_<name>"]`` for loggers (e.g. SB3
``VecMonitor(info_keywords=FLAT_KEYS)``). Wall-clock timings stay out of ``info`` (they would
break replay by seed) unless ``ShieldConfig.timings_in_info``; they are always in
``Shield.last_report.timings``."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import lru_cache
from itertools import compress
from operator import itemgetter

import numpy as np
from numba import njit

from marine_env.safety import BarrierLayout
from shields.certificate import REVERSAL_JUMP, reversal

__all__ = ["FLAT_KEYS", "REVERSAL_JUMP", "SAFETY_COLUMN", "SAFETY_STATUSES", "STAGES",
           "TIMING_KEYS", "StepReport", "reversal"]


#: The safety status of an agent's step (``info[agent]["shield"]["safety"]``), from the
#: strongest promise to none: ``certified`` (the per-step guarantee of ``shields.certificate``
#: holds under the declared current, estimation error and domain), ``robust`` (every safety row
#: of the agent met with its margins, not certified), ``recovering`` (a barrier of the agent
#: outside its set at the estimate, ``h_bar_hat > 0``, or its eps-ball leaving ``{h <= 0}``,
#: ``h_hat > 0``: the row asks for recovery), ``relaxed`` (a safety row of the agent relaxed by
#: the elastic fallback, or every row without its margins) and ``braking`` (the last resort). A
#: relaxed goal (CLF) row is no safety given up: ``relaxed["clf"]`` and ``goal_relaxed``.
SAFETY_STATUSES = ("certified", "robust", "recovering", "relaxed", "braking")
#: the column of :meth:`StepReport.agent_table` that holds the safety status's index
SAFETY_COLUMN = 13

#: Flat scalar keys added to ``info[agent]``.
FLAT_KEYS = ("shield_intervention", "shield_delta_clf", "shield_delta_cbf_max",
             "shield_h_hat_max", "shield_h_bar_hat_max", "shield_V_hat", "shield_fallback",
             "shield_relaxed_max", "shield_certified", "shield_reversal")
#: Added to the flat keys with ``timings_in_info``.
TIMING_KEYS = ("shield_solve_time",)

#: Fallback stages of a step (``shields.fallback``), ``none`` when the QP was solved.
STAGES = ("none", "elastic", "relaxed", "brake")


@dataclass(frozen=True)
class StepReport:
    """Joint result of one shield step (arrays over agents ``N``, barriers ``K`` and QP rows)."""

    proposed: np.ndarray  # (N, 2) normalized
    applied: np.ndarray  # (N, 2) normalized
    delta_clf: np.ndarray  # (N,) NaN without CLF rows
    delta_cbf: np.ndarray  # (K,) the slack gains (the fixed gain if slack_gain=False)
    h_hat: np.ndarray  # (K,) largest h over the eps-ball of x_hat
    h_bar_hat: np.ndarray  # (K,) h_bar at x_hat shifted by its estimation margin
    v: np.ndarray  # (N,) V at x_hat
    v_hat: np.ndarray  # (N,) V - goal_level + estimation margin (the CLF row's V_hat)
    status: str  # of the last solve (``shields.solve.solver.SolveResult``)
    message: str
    fallback: str  # one of STAGES
    elastic: np.ndarray  # (rows,) elastic amount per QP row: CLF rows first, then CBF rows
    n_clf_rows: int
    certified_barrier: np.ndarray  # (K,) bool
    reversal: np.ndarray | None = None  # (N,) bool: the applied input reversed (agents.metrics)
    timings: dict = field(default_factory=dict)  # s: rows, solve, certify, solver, filter, info
    resolved: object = None  # the options in force (shields.resolved.ResolvedShield)

    @classmethod
    def of(cls, **values) -> StepReport:
        """A report from all its fields by name: what ``StepReport(**values)`` gives, without
        the frozen initializer's per-field ``object.__setattr__`` (about a microsecond per
        step)."""
        if len(values) != len(_FIELDS) or not _FIELD_SET.issuperset(values):
            raise TypeError(f"StepReport.of: fields {sorted(values)}; expected "
                            f"{', '.join(_FIELDS)}")
        out = object.__new__(cls)
        out.__dict__.update(values)
        return out

    @property
    def solve_time(self) -> float:
        """Wall time of the whole filter call, s."""
        return self.timings.get("filter", np.nan)

    @property
    def solver_time(self) -> float:
        """The solver's own reported time, s."""
        return self.timings.get("solver", np.nan)

    @property
    def relaxed_cbf(self) -> np.ndarray:
        """(K,) elastic amount of each barrier's row."""
        return self.elastic[self.n_clf_rows:]

    def fallback_agents(self, layout: BarrierLayout) -> np.ndarray:
        """(N,) True for agents that braked or one of whose safety (CBF) rows was relaxed; a
        relaxed goal (CLF) row is reported under ``relaxed["clf"]`` but is no safety fallback."""
        if self.fallback in ("brake", "relaxed"):  # braking, or every row without its margins
            return np.ones(layout.n_agents, dtype=bool)
        return _count_per_agent(self.relaxed_cbf > 0.0, layout) > 0

    def certified_agents(self, layout: BarrierLayout) -> np.ndarray:
        """Agents all of whose barriers are certified, (N,) bool."""
        return _count_per_agent(~self.certified_barrier, layout) == 0

    def agent_infos(self, agents: list[str], layout: BarrierLayout, timings: bool = False,
                    flat_only: bool = False) -> dict[str, dict]:
        """``info[agent]["shield"]`` dicts and flat keys, per agent (``flat_only``: the flat keys
        only, for a caller that folds steps, ``agents.rl.vec_env``): :meth:`write_infos` into
        empty dicts."""
        out = {agent: {} for agent in agents}
        self.write_infos(out, agents, layout, timings, flat_only)
        return out

    def write_infos(self, infos: dict, agents: list[str], layout: BarrierLayout,
                    timings: bool = False, flat_only: bool = False) -> None:
        """Set ``infos[agent]["shield"]`` and then the flat keys, in that order, as
        ``infos[agent].update(agent_infos(...)[agent])`` would, without the intermediate dicts.
        One compiled pass (:func:`_gather`) takes every per-barrier array in agent order
        (:func:`agent_order`) and every per-agent reduction (an agent without barriers gets NaN
        maxima); the dicts are then built from Python lists, the names per agent cached with
        the layout."""
        view = _view(layout)
        per_barrier, per_agent, actions = self._gather(view)
        rows = per_agent.tolist()  # per agent: the FLAT_KEYS values, then 4 more (_gather)
        solve_time = self.solve_time if timings else None
        if not flat_only:
            own_names, delta_names, bounds = view.names, view.delta_names, view.bounds
            delta, h_hat, h_bar_hat, relaxed, uncertified = per_barrier.tolist()
            any_relaxed = max(map(itemgetter(10), rows), default=0.0) > 0.0
            proposed, applied = map(list, actions)  # float32 (2,) rows
            status, message, stage = self.status, self.message, self.fallback
        for i, agent in enumerate(agents):
            info, row = infos[agent], rows[i]
            if not flat_only:
                lo, hi = bounds[i], bounds[i + 1]  # the CLF slot, then the barriers
                own, first = own_names[i], lo + 1
                good = row[8] > 0.0
                own_relaxed = ({n: r for n, r in zip(own, relaxed[first:hi]) if r > 0.0}
                               if any_relaxed else {})
                if row[12] > 0.0:  # the CLF row's elastic amount
                    own_relaxed["clf"] = row[12]
                shield = {
                    "proposed": proposed[i], "applied": applied[i], "intervention": row[0],
                    "delta": dict(zip(delta_names[i], delta[lo:hi])),
                    "h_hat": dict(zip(own, h_hat[first:hi])),
                    "h_bar_hat": dict(zip(own, h_bar_hat[first:hi])),
                    "V": row[11], "V_hat": row[5], "status": status, "message": message,
                    "fallback": row[6] > 0.0, "fallback_stage": stage, "relaxed": own_relaxed,
                    "certified": good, "safety": SAFETY_STATUSES[int(row[13])],
                    "goal_relaxed": row[12] > 0.0, "reversal": row[9] > 0.0,
                    "uncertified": [] if good else list(compress(own, uncertified[first:hi])),
                }
                if timings:
                    shield["solve_time"] = solve_time
                    shield["solver_time"] = self.solver_time
                info["shield"] = shield
            info.update(zip(FLAT_KEYS, row))  # zip stops at the last flat key
            if timings:
                info["shield_solve_time"] = solve_time

    def agent_table(self, layout: BarrierLayout) -> np.ndarray:
        """The per-agent figures of :meth:`write_infos` as one array (N, 14), for a caller that
        stacks scenarios (``shields.vector_wrapper``): columns ``0..9`` the flat keys
        (:data:`FLAT_KEYS`), column :data:`SAFETY_COLUMN` each agent's status as its index in
        :data:`SAFETY_STATUSES` (a float)."""
        return self._gather(_view(layout))[1]

    def _gather(self, view: _LayoutView):
        """:func:`_gather` of this report over ``view``'s agent order."""
        flips = (np.zeros(view.start.shape[0] - 1, dtype=np.bool_) if self.reversal is None
                 else self.reversal)
        return _gather(self.delta_cbf, self.h_hat, self.h_bar_hat, self.elastic,
                       self.n_clf_rows, self.certified_barrier, self.applied, self.proposed,
                       view.flat, view.start, self.delta_clf, self.v_hat, flips,
                       self.fallback in ("brake", "relaxed"), self.v, self.fallback == "brake")

    def with_reversal(self, previous: np.ndarray) -> StepReport:
        """This report with ``reversal`` set from the ``previous`` step's applied action
        (``agents.metrics.reversal_flags``, compiled); a shallow copy (``dataclasses.replace``
        re-runs the initializer over every field, microseconds per step)."""
        out = object.__new__(StepReport)
        out.__dict__.update(self.__dict__)
        object.__setattr__(out, "reversal", reversal(previous, self.applied))
        return out


_FIELDS = tuple(f.name for f in fields(StepReport))
_FIELD_SET = frozenset(_FIELDS)


@dataclass(frozen=True)
class _LayoutView:
    """What :meth:`StepReport.agent_infos` needs of a layout, built once per layout."""

    flat: np.ndarray  # each agent's barriers, agent after agent (agent_order)
    start: np.ndarray  # (N+1,) where each agent's run starts
    bounds: list  # start[i] + i: where agent i's CLF slot starts in _gather's per_barrier
    names: tuple  # per agent: the names of its barriers
    delta_names: tuple  # per agent: "clf", then the names of its barriers


def _view(layout: BarrierLayout) -> _LayoutView:
    """The view of ``layout``: the last one's by identity (hashing a layout costs about a
    microsecond per step), others from :func:`_build_view`."""
    last = _LAST_VIEW[0]
    if last is not None and last[0] is layout:
        return last[1]
    view = _build_view(layout)
    _LAST_VIEW[0] = (layout, view)
    return view


_LAST_VIEW: list = [None]  # (layout, view) of the last call of _view


@lru_cache(maxsize=4)
def _build_view(layout: BarrierLayout) -> _LayoutView:
    flat, start = agent_order(layout)
    names = [layout.names[k] for k in flat.tolist()]
    bounds = start.tolist()
    own = tuple(tuple(names[bounds[i]:bounds[i + 1]]) for i in range(layout.n_agents))
    slots = [b + i for i, b in enumerate(bounds)]
    return _LayoutView(flat, start, slots, own, tuple(("clf",) + names for names in own))


@njit(cache=True)
def _gather(delta, h_hat, h_bar_hat, elastic, n_clf_rows, certified, applied, proposed, flat,
            start, delta_clf, v_hat, flips, brake_all, v, braking):
    """Per agent ``i`` one slot for its CLF row, then one per barrier (agent order), in
    columns ``start[i] + i`` to ``start[i + 1] + i`` of ``per_barrier`` (5, len(flat) + N):
    ``delta`` (``delta_clf`` in the CLF slot), ``h_hat``, ``h_bar_hat``, the CBF row's elastic
    amount (``elastic`` holds the ``n_clf_rows`` CLF rows' first) and 1.0
    where the barrier is not certified (0.0 in the CLF slot of those four); per agent
    (N, 13): the values of :data:`FLAT_KEYS` (the intervention ``|applied - proposed|``,
    ``delta_clf``, the largest ``delta``, ``h_hat`` and ``h_bar_hat`` of its barriers (NaN if
    it has none or one is NaN, as ``np.maximum``), ``V_hat``, 1.0 where it fell back (every
    agent under ``brake_all``), the larger of its CLF row's and its CBF rows' largest elastic
    amount, 1.0 where all its barriers are certified, 1.0 where it reversed), then the
    largest elastic amount of its CBF rows (0.0 if none), ``V``, its CLF row's elastic
    amount and its safety status as its index in :data:`SAFETY_STATUSES` (``braking`` where
    ``braking``; ``relaxed`` under ``brake_all`` or where a CBF row of it has an elastic amount;
    ``recovering`` where one of its barriers has ``h_hat > 0`` or ``h_bar_hat > 0``, NaN
    comparing false; else ``certified`` or ``robust``); ``proposed`` and ``applied`` as float32
    (2, N, 2)."""
    total, n = flat.shape[0], start.shape[0] - 1
    relaxed = elastic[n_clf_rows:]  # StepReport.relaxed_cbf; the CLF rows' first, if any
    clf_relaxed = elastic[:n_clf_rows] if n_clf_rows else np.zeros(n)
    per_barrier = np.empty((5, total + n))
    per_agent = np.empty((n, 14))
    actions = np.empty((2, n, 2), dtype=np.float32)
    for i in range(n):
        lo = start[i] + i
        per_barrier[0, lo] = delta_clf[i]
        per_barrier[1:, lo] = 0.0
        for j in range(start[i], start[i + 1]):
            k, col = flat[j], j + i + 1
            per_barrier[0, col], per_barrier[1, col] = delta[k], h_hat[k]
            per_barrier[2, col], per_barrier[3, col] = h_bar_hat[k], relaxed[k]
            per_barrier[4, col] = 0.0 if certified[k] else 1.0
        d0, d1 = applied[i, 0] - proposed[i, 0], applied[i, 1] - proposed[i, 1]
        per_agent[i, 0] = np.sqrt(d0 * d0 + d1 * d1)
        per_agent[i, 1], per_agent[i, 5] = delta_clf[i], v_hat[i]
        good, fell = 1.0, 0.0
        for q in range(3):
            top = np.nan if start[i + 1] == start[i] else -np.inf
            for col in range(lo + 1, start[i + 1] + i + 1):
                value = per_barrier[q, col]
                if np.isnan(value):
                    top = np.nan
                    break
                top = max(top, value)
            per_agent[i, 2 + q] = top
        outside = False  # a barrier outside its set (h_hat or h_bar_hat > 0; NaN: not)
        for col in range(lo + 1, start[i + 1] + i + 1):
            if per_barrier[4, col] > 0.0:
                good = 0.0
            fell = max(fell, per_barrier[3, col])
            if per_barrier[1, col] > 0.0 or per_barrier[2, col] > 0.0:
                outside = True
        per_agent[i, 6] = 1.0 if brake_all or fell > 0.0 else 0.0
        # Python's max(fell, clf): the first unless the second is larger
        per_agent[i, 7] = clf_relaxed[i] if clf_relaxed[i] > fell else fell
        per_agent[i, 8], per_agent[i, 9] = good, 1.0 if flips[i] else 0.0
        per_agent[i, 10], per_agent[i, 11], per_agent[i, 12] = fell, v[i], clf_relaxed[i]
        per_agent[i, 13] = (4.0 if braking else 3.0 if brake_all or fell > 0.0 else
                            2.0 if outside else 0.0 if good > 0.0 else 1.0)
        for c in range(2):
            actions[0, i, c], actions[1, i, c] = proposed[i, c], applied[i, c]
    return per_barrier, per_agent, actions


def agent_order(layout: BarrierLayout) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's barriers (its own and the pairs it belongs to, ascending), agent after
    agent, and where each agent's run starts (N+1,): one sort, for any layout; cached for the
    last few layouts (the env's is fixed, a decentralized step's changes with its pairs)."""
    return _agent_order(layout)


@lru_cache(maxsize=4)
def _agent_order(layout: BarrierLayout) -> tuple[np.ndarray, np.ndarray]:
    pairs = np.flatnonzero(layout.has_b)
    owner = np.concatenate([layout.agent_a, layout.agent_b[pairs]])
    index = np.concatenate([np.arange(layout.n_barriers), pairs])
    order = np.lexsort((index, owner))
    start = np.zeros(layout.n_agents + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=layout.n_agents), out=start[1:])
    return index[order], start


def _count_per_agent(flags: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """How many of each agent's barriers are flagged (N,); any layout, every agent owning its
    own barriers and the pairs it belongs to."""
    n = layout.n_agents
    count = np.bincount(layout.agent_a, weights=flags, minlength=n)
    pairs = layout.has_b
    return count + np.bincount(layout.agent_b[pairs], weights=flags[pairs], minlength=n)
