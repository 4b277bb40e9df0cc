"""What the shield reports every step: per agent under ``info[agent]["shield"]``, plus a flat
view of scalars under ``info[agent]["shield_<name>"]`` for loggers (e.g. SB3
``VecMonitor(info_keywords=FLAT_KEYS)``). Wall-clock timings stay out of ``info`` (they would
break replay by seed) unless ``ShieldConfig.timings_in_info``; they are always in
``Shield.last_report.timings``."""

from __future__ import annotations

from dataclasses import dataclass, field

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
        """``info[agent]["shield"]`` dicts and flat keys, per agent."""
        names = layout.names
        intervention = np.linalg.norm(self.applied - self.proposed, axis=1).tolist()
        certified = self.certified_agents(layout).tolist()
        fallback = self.fallback_agents(layout).tolist()
        delta, h_hat, h_bar_hat = (self.delta_cbf.tolist(), self.h_hat.tolist(),
                                   self.h_bar_hat.tolist())
        ok = self.certified_barrier.tolist()
        relaxed = self.relaxed_cbf.tolist()
        clf_relaxed = (self.elastic[:self.n_clf_rows].tolist() if self.n_clf_rows
                       else [0.0] * len(agents))
        proposed, applied = self.proposed.astype(np.float32), self.applied.astype(np.float32)
        reversal = ([False] * len(agents) if self.reversal is None
                    else self.reversal.tolist())
        d1, v, v_hat = self.delta_clf.tolist(), self.v.tolist(), self.v_hat.tolist()
        out = {}
        for i, agent in enumerate(agents):
            idx = layout.of_agent_list[i]
            own = [names[k] for k in idx]
            own_delta = [delta[k] for k in idx]
            own_h, own_h_bar = [h_hat[k] for k in idx], [h_bar_hat[k] for k in idx]
            own_relaxed = {names[k]: relaxed[k] for k in idx if relaxed[k] > 0.0}
            if clf_relaxed[i] > 0.0:
                own_relaxed["clf"] = clf_relaxed[i]
            shield = {
                "proposed": proposed[i], "applied": applied[i], "intervention": intervention[i],
                "delta": {"clf": d1[i], **dict(zip(own, own_delta))},
                "h_hat": dict(zip(own, own_h)), "h_bar_hat": dict(zip(own, own_h_bar)),
                "V": v[i], "V_hat": v_hat[i], "status": self.status, "message": self.message,
                "fallback": fallback[i], "fallback_stage": self.fallback,
                "relaxed": own_relaxed, "certified": certified[i], "reversal": reversal[i],
                "uncertified": [names[k] for k in idx if not ok[k]],
            }
            out[agent] = {
                "shield": shield,
                "shield_intervention": intervention[i],
                "shield_delta_clf": d1[i],
                "shield_delta_cbf_max": max(own_delta),
                "shield_h_hat_max": max(own_h),
                "shield_h_bar_hat_max": max(own_h_bar),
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


def _count_per_agent(flags: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """How many of each agent's barriers are flagged (N,); any layout, every agent owning its
    own barriers and the pairs it belongs to."""
    n = layout.n_agents
    count = np.bincount(layout.agent_a, weights=flags, minlength=n)
    pairs = layout.has_b
    return count + np.bincount(layout.agent_b[pairs], weights=flags[pairs], minlength=n)
