"""What the shield reports every step: per agent under ``info[agent]["shield"]``, plus a flat
view of scalars under ``info[agent]["shield_<name>"]`` for loggers (e.g. SB3
``VecMonitor(info_keywords=FLAT_KEYS)``). Wall-clock timings stay out of ``info`` (they would
break replay by seed) unless ``ShieldConfig.timings_in_info``; they are always in
``Shield.last_report.timings``."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from marine_env.safety import BarrierLayout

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
    status: str  # of the last solve (``shields.solver.SolveResult``)
    message: str
    fallback: str  # one of STAGES
    elastic: np.ndarray  # (rows,) elastic amount per QP row: CLF rows first, then CBF rows
    n_clf_rows: int
    certified_barrier: np.ndarray  # (K,) bool
    reversal: np.ndarray | None = None  # (N,) bool: the applied input reversed (shields.metrics)
    timings: dict = field(default_factory=dict)  # s: rows, solve, certify, solver, filter, info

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

    def agent_infos(self, agents: list[str], layout: BarrierLayout, timings: bool = False
                    ) -> dict[str, dict]:
        """``info[agent]["shield"]`` dicts and flat keys, per agent. Every per-barrier array is
        gathered once in agent order (:func:`agent_order`) and each agent takes its slice; the
        flat maxima are per-agent reductions (an agent without barriers gets NaN)."""
        names = layout.names
        flat, start = agent_order(layout)
        counts = np.diff(start)
        intervention = np.linalg.norm(self.applied - self.proposed, axis=1).tolist()
        certified = self.certified_agents(layout).tolist()
        fallback = self.fallback_agents(layout).tolist()
        order = flat.tolist()
        own_names = [names[k] for k in order]
        delta, h_hat, h_bar_hat = (self.delta_cbf[flat], self.h_hat[flat],
                                   self.h_bar_hat[flat])
        maxima = [_segment_max(values, start, counts).tolist()
                  for values in (delta, h_hat, h_bar_hat)]
        delta, h_hat, h_bar_hat = delta.tolist(), h_hat.tolist(), h_bar_hat.tolist()
        ok = self.certified_barrier[flat].tolist()
        relaxed_flat = self.relaxed_cbf[flat]
        any_relaxed = bool(np.any(relaxed_flat > 0.0))
        relaxed = relaxed_flat.tolist()
        clf_relaxed = (self.elastic[:self.n_clf_rows].tolist() if self.n_clf_rows
                       else [0.0] * len(agents))
        proposed, applied = self.proposed.astype(np.float32), self.applied.astype(np.float32)
        reversal = ([False] * len(agents) if self.reversal is None
                    else self.reversal.tolist())
        d1, v, v_hat = self.delta_clf.tolist(), self.v.tolist(), self.v_hat.tolist()
        status, message, stage = self.status, self.message, self.fallback
        bounds = start.tolist()
        out = {}
        for i, agent in enumerate(agents):
            lo, hi = bounds[i], bounds[i + 1]
            own = own_names[lo:hi]
            own_relaxed = ({n: r for n, r in zip(own, relaxed[lo:hi]) if r > 0.0}
                           if any_relaxed else {})
            if clf_relaxed[i] > 0.0:
                own_relaxed["clf"] = clf_relaxed[i]
            shield = {
                "proposed": proposed[i], "applied": applied[i], "intervention": intervention[i],
                "delta": {"clf": d1[i], **dict(zip(own, delta[lo:hi]))},
                "h_hat": dict(zip(own, h_hat[lo:hi])),
                "h_bar_hat": dict(zip(own, h_bar_hat[lo:hi])),
                "V": v[i], "V_hat": v_hat[i], "status": status, "message": message,
                "fallback": fallback[i], "fallback_stage": stage,
                "relaxed": own_relaxed, "certified": certified[i], "reversal": reversal[i],
                "uncertified": ([] if certified[i] else
                                [n for n, good in zip(own, ok[lo:hi]) if not good]),
            }
            out[agent] = {
                "shield": shield,
                "shield_intervention": intervention[i],
                "shield_delta_clf": d1[i],
                "shield_delta_cbf_max": maxima[0][i],
                "shield_h_hat_max": maxima[1][i],
                "shield_h_bar_hat_max": maxima[2][i],
                "shield_V_hat": v_hat[i],
                "shield_fallback": float(fallback[i]),
                "shield_relaxed_max": max(own_relaxed.values(), default=0.0),
                "shield_certified": float(certified[i]),
                "shield_reversal": float(reversal[i]),
            }
            if timings:
                shield["solve_time"] = self.solve_time
                shield["solver_time"] = self.solver_time
                out[agent]["shield_solve_time"] = self.solve_time
        return out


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


def _segment_max(values: np.ndarray, start: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Largest value of each agent's run (NaN where an agent has none)."""
    out = np.full(len(counts), np.nan)
    some = counts > 0
    if len(values):
        out[some] = np.maximum.reduceat(values, start[:-1][some])
    return out


def _count_per_agent(flags: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """How many of each agent's barriers are flagged (N,); any layout, every agent owning its
    own barriers and the pairs it belongs to."""
    n = layout.n_agents
    count = np.bincount(layout.agent_a, weights=flags, minlength=n)
    pairs = layout.has_b
    return count + np.bincount(layout.agent_b[pairs], weights=flags[pairs], minlength=n)
