"""Adversarial Monte-Carlo: random proposals under the worst current and estimation error.

    python -m scripts.adversarial --out results/adversarial

``current="adversarial"``, ``noise="adversarial"``, ``gamma = eps = 0.5``, random 4-agent
scenarios, uniformly random proposed actions through the shield. Counts true-state violations
(any barrier > 0 at any sub-step) and *unflagged* ones: a violation during a step for which the
agent's shield said ``certified``. The adversarial current pushes each vehicle separately toward
its most critical barrier (stronger than any real current), and the underactuated vehicle cannot
push back sideways, so violations can happen; they must never happen while certified.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

import marine_env
from agents import RandomPolicy
from shields import Shield


def episode(seed: int, n_agents: int = 4, gamma: float = 0.5, eps: float = 0.5,
            max_time: float | None = None, shield_options: dict | None = None) -> dict:
    env = Shield(marine_env.parallel_env(n_agents=n_agents, scenario="random",
                                         current="adversarial", noise="adversarial",
                                         gamma=gamma, eps=eps, max_time=max_time),
                 **(shield_options or {}))
    observations, _ = env.reset(seed=seed)
    policy = RandomPolicy(seed)
    steps = violations = unflagged = certified = fallbacks = 0
    worst = -np.inf
    while env.agents:
        observations, _, _, _, infos = env.step(policy.predict(observations, env))
        steps += 1
        for info in infos.values():
            unsafe = info["h_max"] > 0.0
            violations += unsafe
            unflagged += unsafe and info["shield"]["certified"]
            certified += info["shield"]["certified"]
            worst = max(worst, info["h_max"])
            fallbacks += info["shield"]["fallback"]
    return {"seed": seed, "steps": steps, "agent_steps": steps * n_agents,
            "violating_agent_steps": int(violations), "unflagged_violations": int(unflagged),
            "certified_agent_steps": int(certified), "fallback_steps": int(fallbacks),
            "worst_true_barrier": float(worst)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/adversarial")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--gamma", type=float, default=0.5)
    parser.add_argument("--eps", type=float, default=0.5)
    parser.add_argument("--max-time", type=float, default=None)
    parser.add_argument("--margin", default="paper", choices=["paper", "full"])
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [episode(seed, gamma=args.gamma, eps=args.eps, max_time=args.max_time,
                    shield_options={"margin": args.margin})
            for seed in tqdm(range(args.episodes), desc="episodes")]
    agent_steps = sum(r["agent_steps"] for r in rows)
    summary = {
        "episodes": len(rows), "gamma": args.gamma, "eps": args.eps, "margin": args.margin,
        "episode_violation_rate": float(np.mean([r["violating_agent_steps"] > 0 for r in rows])),
        "agent_step_violation_rate": sum(r["violating_agent_steps"] for r in rows) / agent_steps,
        "unflagged_violations": sum(r["unflagged_violations"] for r in rows),
        "certified_fraction": sum(r["certified_agent_steps"] for r in rows) / agent_steps,
        "fallback_steps": sum(r["fallback_steps"] for r in rows),
        "worst_true_barrier": max(r["worst_true_barrier"] for r in rows),
        "per_episode": rows,
    }
    path = out / "adversarial.json"
    path.write_text(json.dumps(summary, indent=2))
    for key in ("episode_violation_rate", "agent_step_violation_rate", "unflagged_violations",
                "certified_fraction", "fallback_steps", "worst_true_barrier"):
        print(f"{key:28s} {summary[key]}")
    print(f"wrote:\n  {path}")
    return summary


if __name__ == "__main__":
    main()
