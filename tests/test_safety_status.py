"""The per-agent, per-step safety status ``info[agent]["shield"]["safety"]``
(``shields.report.SAFETY_STATUSES``) and its counts in the episode summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

import marine_env
from agents import RandomPolicy
from agents.rollout import run_episode, summarize
from marine_env.safety import BarrierLayout
from shields import Shield
from shields.report import SAFETY_COLUMN, SAFETY_STATUSES, StepReport


def _report(fallback="none", relaxed=0.0, h_hat=-1.0, h_bar_hat=-1.0, certified=True):
    """A one-agent report whose barriers (h_R, h_phi, h_c) carry the given values on the
    first, the others inside their sets and certified."""
    k = 3
    values = np.full(k, -1.0)
    return StepReport(
        proposed=np.zeros((1, 2)), applied=np.zeros((1, 2)), delta_clf=np.zeros(1),
        delta_cbf=np.zeros(k), h_hat=np.r_[h_hat, values[1:]],
        h_bar_hat=np.r_[h_bar_hat, values[1:]], v=np.zeros(1), v_hat=np.zeros(1),
        status="solved", message="", fallback=fallback, elastic=np.r_[relaxed, 0.0, 0.0],
        n_clf_rows=0, certified_barrier=np.array([certified, True, True]), reversal=None)


@pytest.mark.parametrize("fields, expected", [
    ({"fallback": "brake", "relaxed": 1.0, "h_hat": 1.0}, "braking"),  # the last resort
    ({"fallback": "relaxed"}, "relaxed"),  # every row without its margins
    ({"fallback": "elastic", "relaxed": 1e-3, "h_hat": 1.0}, "relaxed"),  # a safety row gave
    ({"fallback": "elastic", "h_hat": 0.1, "certified": False}, "recovering"),  # eps-ball out
    ({"h_bar_hat": 0.2, "certified": False}, "recovering"),  # outside at the estimate
    ({"h_hat": math.nan, "h_bar_hat": 0.2, "certified": False}, "recovering"),  # NaN beside
    ({}, "certified"),
    ({"certified": False}, "robust"),
])
def test_the_status_takes_the_weakest_promise_that_applies(fields, expected):
    report = _report(**fields)
    layout = BarrierLayout(1)
    assert report.agent_infos(["vessel_0"], layout)["vessel_0"]["shield"]["safety"] == expected
    assert SAFETY_STATUSES[int(report.agent_table(layout)[0, SAFETY_COLUMN])] == expected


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
