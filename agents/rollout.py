"""Episodes and Monte-Carlo runs of any policy, shielded or not, judged on the true state.

Every figure comes from the env's ``info`` (true state, maximum over every integration
sub-step) and, when shielded, from ``info[agent]["shield"]``. A violation is any barrier ``> 0``
at any sub-step; it is *unflagged* when that agent's step was ``certified``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np
from tqdm import tqdm

from agents.metrics import reversal_flags
from marine_env.safety import VIEW_KINDS
from shields.report import SAFETY_STATUSES

#: Barrier families reported separately (``info`` keys; ``h_ij`` is the largest pair barrier).
FAMILIES = ("h_ij_max", *VIEW_KINDS)


@dataclass
class EpisodeStats:
    """One episode; counts are over agent-steps."""

    seed: int
    steps: int = 0
    agent_steps: int = 0
    violating_agent_steps: int = 0
    unflagged_violations: int = 0
    first_violation: dict | None = None  # t, agent, barrier family, fallback at that step
    worst: dict = field(default_factory=lambda: dict.fromkeys(FAMILIES, -np.inf))
    fallback_agent_steps: int = 0
    brake_steps: int = 0
    certified_agent_steps: int = 0
    #: agent-steps per safety status (``shields.report.SAFETY_STATUSES``)
    safety: dict = field(default_factory=lambda: dict.fromkeys(SAFETY_STATUSES, 0))
    chatter_agent_steps: int = 0
    intervention_sum: float = 0.0
    n_agents: int = 0
    reached: list = field(default_factory=list)  # per agent (possible_agents order): by T_bar
    reached_by_t_bar: int = 0
    reach_times: list = field(default_factory=list)
    collision: bool = False
    fov_violation: bool = False
    env_return: float = 0.0  # the env's reward, mean per agent
    cpu_s: float = 0.0  # process time of the episode
    shielded: bool = False  # info carried the shield's report
    time_in_goal_after_entry: float = float("nan")  # fraction of steps after first entry

    @property
    def violated(self) -> bool:
        return self.violating_agent_steps > 0

    def as_dict(self) -> dict:
        out = asdict(self)
        out["violated"] = self.violated
        return out


def run_episode(env, policy, seed: int, max_steps: int | None = None) -> EpisodeStats:
    """Run ``policy`` on ``env`` (a ``marine_env`` parallel env, shielded or not) from
    ``reset(seed)`` (a policy with per-episode state starts anew itself, or is built anew)."""
    observations, _ = env.reset(seed=seed)
    base = env.unwrapped
    agents = list(base.possible_agents)
    stats = EpisodeStats(seed=seed, n_agents=len(agents))
    goal_level, t_bar = base.scenario.goal_level, base.t_bar
    entered = dict.fromkeys(agents)
    inside_after = dict.fromkeys(agents, 0)
    steps_after = dict.fromkeys(agents, 0)
    previous = None
    cpu = time.process_time()
    while env.agents and (max_steps is None or stats.steps < max_steps):
        observations, rewards, _, _, infos = env.step(policy.predict(observations, env))
        stats.steps += 1
        stats.env_return += sum(rewards.values()) / len(agents)
        applied = []
        for agent in agents:
            info = infos[agent]
            stats.agent_steps += 1
            shield = info.get("shield")
            for key in FAMILIES:
                stats.worst[key] = max(stats.worst[key], float(info[key]))
            stats.collision |= bool(info["collision"])
            stats.fov_violation |= bool(info["fov_violation"])
            if info["h_max"] > 0.0:
                stats.violating_agent_steps += 1
                if stats.first_violation is None:
                    family = max(FAMILIES, key=lambda k: info[k])
                    stats.first_violation = {
                        "t": info["t"], "agent": agent, "barrier": family,
                        "fallback": bool(shield and shield["fallback"])}
                if shield and shield["certified"]:
                    stats.unflagged_violations += 1
            if shield:
                stats.shielded = True
                stats.fallback_agent_steps += bool(shield["fallback"])
                stats.certified_agent_steps += bool(shield["certified"])
                stats.safety[shield["safety"]] += 1
                stats.intervention_sum += shield["intervention"]
                applied.append(shield["applied"])
            if entered[agent] is None and info["V"] <= goal_level:
                entered[agent] = info["t"]
            elif entered[agent] is not None:
                steps_after[agent] += 1
                inside_after[agent] += info["V"] <= goal_level
        if applied:
            applied = np.asarray(applied)
            if previous is not None:
                stats.chatter_agent_steps += int(reversal_flags(previous, applied).sum())
            previous = applied
            stats.brake_steps += env.last_report.fallback == "brake"
    stats.cpu_s = time.process_time() - cpu
    stats.reached = [entered[a] is not None and entered[a] <= t_bar + 1e-9 for a in agents]
    times = [t for t in entered.values() if t is not None and t <= t_bar + 1e-9]
    stats.reached_by_t_bar, stats.reach_times = len(times), sorted(times)
    total_after = sum(steps_after.values())
    if total_after:
        stats.time_in_goal_after_entry = sum(inside_after.values()) / total_after
    return stats


def monte_carlo(make_env: Callable[[], object], make_policy: Callable[[int], object],
                seeds: Iterable[int], desc: str = "episodes", progress: bool = True
                ) -> tuple[list[EpisodeStats], dict]:
    """Episodes on ``seeds`` (one env reused, reset per seed) and their summary (every episode
    counts: no first/last-N views)."""
    env = make_env()
    episodes = [run_episode(env, make_policy(seed), seed)
                for seed in tqdm(list(seeds), desc=desc, leave=False, disable=not progress)]
    return episodes, summarize(episodes)


def summarize(episodes: list[EpisodeStats]) -> dict:
    """Rates over all episodes and agent-steps."""
    agent_steps = sum(e.agent_steps for e in episodes)
    agents = sum(e.n_agents for e in episodes)
    first = [e.first_violation for e in episodes if e.first_violation]
    per_family = {k: sum(1 for f in first if f["barrier"] == k) for k in FAMILIES}
    worst = {k: max(e.worst[k] for e in episodes) for k in FAMILIES}
    return {
        "episodes": len(episodes),
        "violating_episodes": sum(e.violated for e in episodes),
        "episode_violation_rate": float(np.mean([e.violated for e in episodes])),
        "agent_step_violation_rate": sum(e.violating_agent_steps for e in episodes) / agent_steps,
        "first_violation_by_barrier": per_family,
        "first_violation_during_fallback": sum(1 for f in first if f["fallback"]),
        "unflagged_violations": sum(e.unflagged_violations for e in episodes),
        "worst_true": worst,
        "worst_true_h": max(worst.values()),
        "fallback_rate": sum(e.fallback_agent_steps for e in episodes) / agent_steps,
        "brake_steps": sum(e.brake_steps for e in episodes),
        "certified_fraction": sum(e.certified_agent_steps for e in episodes) / agent_steps,
        "safety_shares": {k: sum(e.safety[k] for e in episodes) / agent_steps
                          for k in SAFETY_STATUSES},
        "chatter_rate": sum(e.chatter_agent_steps for e in episodes) / agent_steps,
        "mean_intervention": sum(e.intervention_sum for e in episodes) / agent_steps,
        "reach_rate": sum(e.reached_by_t_bar for e in episodes) / agents,
        "all_reached_episodes": sum(e.reached_by_t_bar == e.n_agents for e in episodes),
        "reach_time_mean": float(np.mean([t for e in episodes for t in e.reach_times]))
        if any(e.reach_times for e in episodes) else None,
        "time_in_goal_after_entry": float(np.nanmean(
            [e.time_in_goal_after_entry for e in episodes]))
        if any(e.time_in_goal_after_entry == e.time_in_goal_after_entry for e in episodes)
        else None,
    }
