"""The per-agent, per-step safety status ``info[agent]["shield"]["safety"]``
(``shields.report.SAFETY_STATUSES``) and its counts in the episode summaries."""

from __future__ import annotations

import math

import pytest

import marine_env
from agents import RandomPolicy
from agents.rollout import run_episode, summarize
from shields import Shield
from shields.report import SAFETY_STATUSES, safety_status


@pytest.mark.parametrize("args, expected", [
    (("brake", 1.0, True, True), "braking"),  # braking wins over everything
    (("relaxed", 0.0, False, True), "relaxed"),  # every row without its margins
    (("elastic", 1e-3, False, True), "relaxed"),  # one of the agent's safety rows gave
    (("elastic", 0.0, True, False), "recovering"),  # a barrier outside its set
    (("none", 0.0, False, True), "certified"),
    (("none", 0.0, False, False), "robust"),
])
def test_the_status_takes_the_weakest_promise_that_applies(args, expected):
    assert safety_status(*args) == expected


def test_every_agent_step_has_one_status_consistent_with_the_rest_of_its_report():
    env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", current="adversarial",
                                         gamma=0.5, noise="uniform", eps=0.5, max_cycles=160))
    seen = set()
    for seed in (11, 12):
        obs, _ = env.reset(seed=seed)
        policy = RandomPolicy(seed=seed)
        while env.agents:
            obs, *_, infos = env.step(policy.predict(obs))
            for info in infos.values():
                shield = info["shield"]
                status = shield["safety"]
                seen.add(status)
                cbf_relaxed = {k: v for k, v in shield["relaxed"].items() if k != "clf"}
                assert (status == "braking") == (shield["fallback_stage"] == "brake")
                if status == "relaxed":
                    assert cbf_relaxed or shield["fallback_stage"] == "relaxed"
                if status in ("certified", "robust"):
                    assert not cbf_relaxed
                    assert max(shield["h_hat"].values()) <= 0.0
                    assert max(shield["h_bar_hat"].values()) <= 0.0
                assert (status == "certified") == (shield["certified"] and status not in (
                    "braking", "relaxed", "recovering"))
                assert shield["goal_relaxed"] == ("clf" in shield["relaxed"])
    assert {"robust", "recovering", "relaxed"} <= seen  # the cell exercises the statuses


def test_the_episode_summary_counts_each_status_over_all_agent_steps():
    env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", current="adversarial",
                                         gamma=0.5, noise="uniform", eps=0.5, max_cycles=80))
    episodes = [run_episode(env, RandomPolicy(seed=seed), seed) for seed in (21, 22)]
    for episode in episodes:
        assert sum(episode.safety.values()) == episode.agent_steps
    shares = summarize(episodes)["safety_shares"]
    assert tuple(shares) == SAFETY_STATUSES
    assert math.isclose(sum(shares.values()), 1.0)
