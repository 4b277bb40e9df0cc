"""One policy's episodes, unshielded or through the shield, on true-state and shield metrics
(:class:`Episode`, :func:`run_episode`) and their row of the comparison table
(:func:`aggregate`, columns :data:`COLUMNS`).

Per episode (true state, from the env's info): any collision, any FOV violation (any agent, any
step), the worst barrier value ``max_t max_i h_max`` (``<= 0`` is safe), the fraction of agents
whose first arrival ``goal_time <= T_bar``, their mean arrival time, the mean per-agent return;
and from ``info[agent]['shield']`` the mean intervention ``|a_applied - a_proposed|``, the
fraction of agent-steps with ``delta_clf > 0`` (the CLF row relaxed), the steps with a fallback,
the fraction of agent-steps certified, the shares of agent-steps per safety status
(``shields.report.SAFETY_STATUSES``), the shield's solve time per step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from shields.report import SAFETY_STATUSES


@dataclass
class Episode:
    """True-state and shield metrics of one episode."""

    policy: str
    mode: str
    seed: int
    steps: int = 0
    wall_s: float = 0.0
    reset_s: float = 0.0
    t_bar: float = float("nan")
    collision: bool = False
    fov_violation: bool = False
    worst_h: float = -math.inf
    min_distance: float = math.inf
    reach_rate: float = 0.0
    reach_times: list = field(default_factory=list)
    mean_return: float = 0.0
    intervention: float = float("nan")
    delta_clf_active: float = float("nan")
    fallback_steps: int = 0
    certified: float = float("nan")
    safety: dict = field(default_factory=dict)  # agent-steps per safety status
    solve_times: list = field(default_factory=list)

    @property
    def violation(self) -> bool:
        return self.collision or self.fov_violation


def run_episode(env, policy, policy_name: str, mode: str, seed: int) -> Episode:
    record = Episode(policy=policy_name, mode=mode, seed=seed)
    start = time.perf_counter()
    observations, _ = env.reset(seed=seed)
    record.reset_s = time.perf_counter() - start
    base = env.unwrapped
    record.t_bar = float(base.t_bar)
    agents = list(env.agents)
    returns = dict.fromkeys(agents, 0.0)
    goal_time = dict.fromkeys(agents)
    interventions, clf_active, certified = [], [], []
    shielded = mode != "none"
    start = time.perf_counter()
    while env.agents:
        actions = policy.predict(observations, env)
        observations, rewards, _, _, infos = env.step(actions)
        record.steps += 1
        for agent in agents:
            info = infos[agent]
            returns[agent] += rewards[agent]
            record.collision |= bool(info["collision"])
            record.fov_violation |= bool(info["fov_violation"])
            record.worst_h = max(record.worst_h, float(info["h_max"]))
            record.min_distance = min(record.min_distance, float(info["nearest_distance"]))
            goal_time[agent] = info["goal_time"]
            if shielded:
                sh = info["shield"]
                interventions.append(sh["intervention"])
                d_clf = sh["delta"]["clf"]
                if d_clf == d_clf:  # NaN without CLF rows (or on a fallback)
                    clf_active.append(d_clf > 1e-9)
                certified.append(sh["certified"])
                record.safety[sh["safety"]] = record.safety.get(sh["safety"], 0) + 1
        if shielded:
            record.solve_times.append(env.last_report.solve_time)
            record.fallback_steps += int(any(infos[a]["shield"]["fallback"] for a in agents))
    record.wall_s = time.perf_counter() - start
    reached = [t for t in goal_time.values() if t is not None and t <= record.t_bar + 1e-9]
    record.reach_rate = len(reached) / len(agents)
    record.reach_times = [float(t) for t in reached]
    record.mean_return = float(np.mean(list(returns.values())))
    if shielded:
        record.intervention = float(np.mean(interventions)) if interventions else float("nan")
        record.delta_clf_active = float(np.mean(clf_active)) if clf_active else float("nan")
        record.certified = float(np.mean(certified)) if certified else float("nan")
    return record


def _mean(values) -> float:
    values = [v for v in values if v is not None and v == v]
    return float(np.mean(values)) if values else float("nan")


def aggregate(episodes: list[Episode]) -> dict:
    """One row of the table: rates over episodes, means, pooled percentiles."""
    first = episodes[0]
    shielded = first.mode != "none"
    steps = sum(e.steps for e in episodes)
    wall = sum(e.wall_s for e in episodes)
    reach_times = [t for e in episodes for t in e.reach_times]
    solve = np.array([t for e in episodes for t in e.solve_times], dtype=np.float64)
    returns = np.array([e.mean_return for e in episodes])
    row = {
        "policy": first.policy, "mode": first.mode, "episodes": len(episodes),
        "collision_rate": _mean([e.collision for e in episodes]),
        "fov_violation_rate": _mean([e.fov_violation for e in episodes]),
        "violation_rate": _mean([e.violation for e in episodes]),
        "worst_h_mean": _mean([e.worst_h for e in episodes]),
        "worst_h_max": float(max(e.worst_h for e in episodes)),
        "min_distance": float(min(e.min_distance for e in episodes)),
        "reach_rate": _mean([e.reach_rate for e in episodes]),
        "all_reached_rate": _mean([e.reach_rate == 1.0 for e in episodes]),
        "reach_time_mean": _mean(reach_times),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "intervention_mean": _mean([e.intervention for e in episodes]) if shielded else None,
        "delta_clf_active_frac": (_mean([e.delta_clf_active for e in episodes])
                                  if shielded else None),
        "fallback_steps": int(sum(e.fallback_steps for e in episodes)) if shielded else None,
        "certified_frac": _mean([e.certified for e in episodes]) if shielded else None,
        **{f"safety_{k}": (sum(e.safety.get(k, 0) for e in episodes)
                           / max(sum(sum(e.safety.values()) for e in episodes), 1)
                           if shielded else None) for k in SAFETY_STATUSES},
        "solve_ms_p50": float(np.percentile(solve, 50) * 1e3) if solve.size else None,
        "solve_ms_p99": float(np.percentile(solve, 99) * 1e3) if solve.size else None,
        "steps": int(steps),
        "steps_per_s": steps / wall if wall > 0 else float("nan"),
        "reset_s_mean": _mean([e.reset_s for e in episodes]),
    }
    return row


COLUMNS = ("policy", "mode", "episodes", "collision_rate", "fov_violation_rate",
           "violation_rate", "worst_h_mean", "worst_h_max", "min_distance", "reach_rate",
           "all_reached_rate", "reach_time_mean", "return_mean", "return_std",
           "intervention_mean", "delta_clf_active_frac", "fallback_steps", "certified_frac",
           *(f"safety_{k}" for k in SAFETY_STATUSES), "solve_ms_p50", "solve_ms_p99", "steps",
           "steps_per_s", "reset_s_mean")
