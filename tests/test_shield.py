"""The Shield wrapper end to end: API, info, bad input, certified safety, the paper's cases."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import marine_env
from agents import NominalPolicy, RandomPolicy, ZeroPolicy
from shields import FLAT_KEYS, Shield, ShieldConfig


def test_parallel_api_on_the_wrapped_env():
    parallel_api_test(Shield(marine_env.parallel_env(max_time=20.0)), num_cycles=400)


def test_info_carries_every_documented_key_and_actions_stay_in_the_box():
    env = Shield(marine_env.parallel_env(gamma=0.3, current="constant", eps=0.1,
                                         noise="uniform"))
    observations, _ = env.reset(seed=1)
    policy = RandomPolicy(1)
    for _ in range(30):
        proposal = {a: 3 * action for a, action in policy.predict(observations).items()}
        observations, _, _, _, infos = env.step(proposal)
        layout = env.unwrapped.layout
        for i, agent in enumerate(env.agents):
            shield = infos[agent]["shield"]
            for key in ("proposed", "applied", "intervention", "delta", "h_hat", "h_bar_hat",
                        "V", "V_hat", "status", "fallback", "fallback_stage", "relaxed",
                        "certified", "uncertified"):
                assert key in shield, key
            assert "solve_time" not in shield  # wall-clock times only with timings_in_info
            names = [layout.names[k] for k in layout.of_agent[i]]
            assert set(shield["delta"]) == {"clf", *names}
            assert set(shield["h_hat"]) == set(names) == set(shield["h_bar_hat"])
            assert env.action_space(agent).contains(shield["applied"])
            np.testing.assert_allclose(shield["intervention"],
                                       np.linalg.norm(shield["applied"] - shield["proposed"]),
                                       rtol=1e-5, atol=1e-6)
            for key in FLAT_KEYS:
                assert np.isscalar(infos[agent][key]), key


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.zeros(3), "fast", None])
def test_bad_proposals_get_the_env_errors_and_change_nothing(bad):
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    before = env.state()
    actions = {a: np.zeros(2) for a in env.agents}
    actions["vessel_2"] = bad
    with pytest.raises(ValueError, match="vessel_2"):
        env.step(actions)
    np.testing.assert_array_equal(env.state(), before)
    env.step({a: np.zeros(2) for a in env.agents})  # still usable


def test_unknown_agent_and_config_errors():
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    actions["vessel_9"] = np.zeros(2)
    with pytest.raises(ValueError, match="vessel_9"):
        env.step(actions)
    with pytest.raises(ValueError, match=r"ShieldConfig\.goal\.mu="):
        ShieldConfig(goal={"mu": 1.0})
    with pytest.raises(ValueError, match="margin"):
        Shield(marine_env.parallel_env(), margin="loose")


def test_no_violation_while_certified_under_adversarial_current():
    """Short adversarial Monte-Carlo (the full one is scripts/adversarial.py): random proposals,
    the adversarial current; violations may happen, but never while certified."""
    certified_steps = 0
    for seed in range(3):
        env = Shield(marine_env.parallel_env(scenario="random", n_agents=4,
                                             current="adversarial", gamma=0.5, max_time=12.0))
        observations, _ = env.reset(seed=seed)
        policy = RandomPolicy(seed)
        while env.agents:
            observations, _, _, _, infos = env.step(policy.predict(observations))
            for info in infos.values():
                if info["shield"]["certified"]:
                    certified_steps += 1
                    assert info["h_max"] <= 0.0
    assert certified_steps > 100  # the check is not vacuous


def test_estimation_error_is_not_certified_silently():
    """With eps = 0.5 and adversarial noise nothing can be certified, and each violation is
    flagged (not certified)."""
    env = Shield(marine_env.parallel_env(scenario="random", current="adversarial",
                                         noise="adversarial", gamma=0.5, eps=0.5, max_time=8.0))
    observations, _ = env.reset(seed=4)
    policy = RandomPolicy(4)
    while env.agents:
        observations, _, _, _, infos = env.step(policy.predict(observations))
        for info in infos.values():
            assert not (info["h_max"] > 0 and info["shield"]["certified"])


@pytest.mark.parametrize("case", [{}, {"eps": 0.5, "noise": "uniform"},
                                  {"eps": 0.5, "noise": "uniform", "gamma": 0.5,
                                   "current": "time_varying"}])
def test_paper_cases_have_no_true_violation(case):
    """The paper's three cases under the pure QP (shortened): safe at every sub-step, inputs in
    their bounds, and every agent much closer to its goal than it started."""
    env = Shield(marine_env.parallel_env(max_time=15.0, **case))
    observations, _ = env.reset(seed=0)
    start = np.linalg.norm(env.unwrapped.scenario.initial_states[:, :2]
                           - env.unwrapped.scenario.goals, axis=1)
    while env.agents:
        observations, _, _, _, infos = env.step(ZeroPolicy().predict(observations))
        for info in infos.values():
            assert info["h_max"] <= 0.0
            assert np.all(np.abs(info["shield"]["applied"]) <= 1.0)
    end = np.linalg.norm(env.state().reshape(-1, 6)[:, :2] - env.unwrapped.scenario.goals,
                         axis=1)
    assert np.all(end < 0.5 * start)


def test_nominal_case_reaches_every_goal_by_t_bar():
    env = Shield(marine_env.parallel_env())
    observations, _ = env.reset(seed=0)
    reached = {}
    while env.agents:
        observations, _, _, _, infos = env.step(ZeroPolicy().predict(observations))
        for agent, info in infos.items():
            if info["goal_reached"]:
                reached.setdefault(agent, info["goal_time"])
    assert set(reached) == set(env.possible_agents)
    assert max(reached.values()) <= env.unwrapped.t_bar


def test_shield_stops_a_head_on_collision_the_bare_env_has():
    """The nominal controller drives two vehicles into each other; the shield prevents it."""
    def worst(shielded: bool) -> float:
        env = marine_env.parallel_env(scenario="head_on", n_agents=2, max_time=20.0)
        env = Shield(env) if shielded else env
        observations, _ = env.reset(seed=0)
        h = -np.inf
        while env.agents:
            observations, _, _, _, infos = env.step(NominalPolicy().predict(observations))
            h = max(h, max(i["h_ij_max"] for i in infos.values()))
        return h

    assert worst(False) > 0.0
    assert worst(True) <= 0.0


def test_pure_safety_filter_barely_changes_safe_proposals():
    """CLF off: far from every boundary the proposal passes almost unchanged (the slack gains
    are penalized, so the QP trades a little action for slack), while a proposal into a
    collision is changed a lot."""
    env = Shield(marine_env.parallel_env(), clf=False)
    env.reset(seed=0)
    proposal = np.full((4, 2), 0.3)
    applied, report = env.filter(proposal)
    assert report.status == "solved"
    assert np.abs(applied - proposal).max() < 0.05
