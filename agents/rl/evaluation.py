"""Held-out evaluation of any ``agents`` policy, with or without the shield, on true-state
metrics: episode ``k`` is ``reset(seed=seeds[k])``, so every policy and mode sees the same
scenarios. The policy is called every env step (``predict(observations, env)``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from agents import rollout
from agents.rl.sb3 import make_env
from shields.report import SAFETY_STATUSES


@dataclass
class EpisodeResult:
    """True-state outcome of one episode (``reached``: first arrival within T_bar, per agent)."""

    seed: int
    reached: list[bool]
    unsafe_agent_steps: int  # agent-steps with true h_max > 0
    collision: bool
    fov_violation: bool
    worst_h: float  # max over steps and agents of the true h_max
    fallback_steps: int  # agent-steps where the shield's fallback acted
    safety: dict  # agent-steps per safety status (shields.report.SAFETY_STATUSES); {} unshielded
    intervention_mean: float | None  # mean |a_applied - a_proposed| per agent-step
    env_return: float  # the env's reward, mean per agent
    agent_steps: int
    cpu_s: float

    @property
    def reach(self) -> float:
        return float(np.mean(self.reached))


def run_episode(env, policy, seed: int) -> EpisodeResult:
    """One episode of ``env`` (a marine_env parallel env, maybe in ``Shield``) under ``policy``,
    run by :func:`agents.rollout.run_episode`."""
    if hasattr(policy, "reset"):
        policy.reset()
    stats = rollout.run_episode(env, policy, int(seed))
    return EpisodeResult(
        seed=int(seed), reached=stats.reached, unsafe_agent_steps=stats.violating_agent_steps,
        collision=stats.collision, fov_violation=stats.fov_violation,
        worst_h=max(stats.worst.values()), fallback_steps=stats.fallback_agent_steps,
        safety=dict(stats.safety) if stats.shielded else {},
        intervention_mean=(stats.intervention_sum / stats.agent_steps if stats.shielded
                           else None),
        env_return=stats.env_return, agent_steps=stats.agent_steps, cpu_s=stats.cpu_s)


def summarize(episodes: list[EpisodeResult]) -> dict:
    """Aggregates over episodes: reach per agent, episodes with all agents in, violations,
    fallbacks per agent-step, the shares of agent-steps per safety status (empty unshielded),
    intervention, return, CPU time per agent-step."""
    steps = sum(e.agent_steps for e in episodes)
    interventions = [e.intervention_mean for e in episodes if e.intervention_mean is not None]
    return {
        "episodes": len(episodes),
        "reach": float(np.mean([r for e in episodes for r in e.reached])),
        "all_in": float(np.mean([all(e.reached) for e in episodes])),
        "unsafe_agent_steps": int(sum(e.unsafe_agent_steps for e in episodes)),
        "episodes_with_violation": int(sum(e.unsafe_agent_steps > 0 for e in episodes)),
        "collision_episodes": int(sum(e.collision for e in episodes)),
        "fov_violation_episodes": int(sum(e.fov_violation for e in episodes)),
        "worst_h": float(max(e.worst_h for e in episodes)),
        "fallback_frac": sum(e.fallback_steps for e in episodes) / max(steps, 1),
        "safety_shares": {k: sum(e.safety.get(k, 0) for e in episodes) / max(steps, 1)
                          for k in SAFETY_STATUSES} if episodes[0].safety else {},
        "intervention_mean": float(np.mean(interventions)) if interventions else None,
        "env_return": float(np.mean([e.env_return for e in episodes])),
        "agent_steps": int(steps),
        "agent_steps_per_cpu_s": steps / max(sum(e.cpu_s for e in episodes), 1e-9),
    }


def evaluate(policy, seeds, env_kwargs: dict, shield: bool, shield_options: dict | None = None,
             progress: bool = False, label: str = "eval") -> dict:
    """``{"summary", "episodes"}`` of ``policy`` on one episode per seed."""
    env = make_env(shield=shield, shield_options=shield_options, **env_kwargs)
    seeds = list(seeds)
    if progress:
        from tqdm.auto import tqdm

        seeds = tqdm(seeds, desc=label, unit="ep", mininterval=2.0, dynamic_ncols=True)
    episodes = [run_episode(env, policy, s) for s in seeds]
    env.close()
    return {"summary": summarize(episodes),
            "shield": env.core.resolved.as_dict() if shield else None,  # the options in force
            "episodes": [{**asdict(e), "reach": e.reach} for e in episodes]}
