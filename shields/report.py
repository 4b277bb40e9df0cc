"""What the shield reports every step: per agent under ``info[agent]["shield"]``, plus a flat
view of scalars under ``info[agent]["shield_<name>"]`` for loggers (e.g. SB3
``Monitor(info_keywords=FLAT_KEYS)``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from marine_env.safety import BarrierLayout

#: Flat scalar keys added to ``info[agent]``.
FLAT_KEYS = ("shield_intervention", "shield_delta_clf", "shield_delta_cbf_max",
             "shield_h_hat_max", "shield_h_bar_hat_max", "shield_V_hat", "shield_solve_time",
             "shield_fallback", "shield_certified")


@dataclass(frozen=True)
class StepReport:
    """Joint result of one shield step (arrays over agents ``N`` and barriers ``K``)."""

    proposed: np.ndarray  # (N, 2) normalized
    applied: np.ndarray  # (N, 2) normalized
    delta_clf: np.ndarray  # (N,) NaN without CLF rows
    delta_cbf: np.ndarray  # (K,) the slack gains (the fixed gain if slack_gain=False)
    h_hat: np.ndarray  # (K,) largest h over the eps-ball of x_hat
    h_bar_hat: np.ndarray  # (K,) h_bar at x_hat shifted by its estimation margin
    v: np.ndarray  # (N,) V at x_hat
    v_hat: np.ndarray  # (N,) V - goal_level + estimation margin (the CLF row's V_hat)
    status: str
    message: str
    fallback: bool
    certified_barrier: np.ndarray  # (K,) bool
    solve_time: float  # wall time of assembly + solve + checks, s
    solver_time: float  # the solver's own time, s
    timings: dict = field(default_factory=dict)  # s: rows, assembly, solve, certify, solver, info

    def certified_agents(self, layout: BarrierLayout) -> np.ndarray:
        """Agents all of whose barriers are certified, (N,) bool."""
        return self.certified_barrier[layout.own_barriers].all(axis=1)

    def agent_infos(self, agents: list[str], layout: BarrierLayout) -> dict[str, dict]:
        """``info[agent]["shield"]`` dicts and flat keys, per agent."""
        names = layout.names
        intervention = np.linalg.norm(self.applied - self.proposed, axis=1).tolist()
        certified = self.certified_agents(layout).tolist()
        delta, h_hat, h_bar_hat = (self.delta_cbf.tolist(), self.h_hat.tolist(),
                                   self.h_bar_hat.tolist())
        ok = self.certified_barrier.tolist()
        proposed, applied = self.proposed.astype(np.float32), self.applied.astype(np.float32)
        d1, v, v_hat = self.delta_clf.tolist(), self.v.tolist(), self.v_hat.tolist()
        out = {}
        for i, agent in enumerate(agents):
            idx = layout.of_agent_list[i]
            own = [names[k] for k in idx]
            own_delta = [delta[k] for k in idx]
            own_h, own_h_bar = [h_hat[k] for k in idx], [h_bar_hat[k] for k in idx]
            shield = {
                "proposed": proposed[i], "applied": applied[i], "intervention": intervention[i],
                "delta": {"clf": d1[i], **dict(zip(own, own_delta))},
                "h_hat": dict(zip(own, own_h)), "h_bar_hat": dict(zip(own, own_h_bar)),
                "V": v[i], "V_hat": v_hat[i], "status": self.status, "message": self.message,
                "solve_time": self.solve_time, "solver_time": self.solver_time,
                "fallback": self.fallback, "certified": certified[i],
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
                "shield_solve_time": self.solve_time,
                "shield_fallback": float(self.fallback),
                "shield_certified": float(certified[i]),
            }
        return out
