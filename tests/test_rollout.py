"""Monte-Carlo runner, chatter measure, red-team proposals and the weighted noise."""

from __future__ import annotations

import numpy as np

import marine_env
from agents import NominalPolicy, RandomPolicy
from agents.redteam import RedTeamPolicy
from agents.rollout import monte_carlo, run_episode
from shields import Shield


def test_run_episode_counts_violations_on_the_true_state():
    """Unshielded red team: it drives each vessel into its most critical barrier, so the true
    state violates; the counts agree with the env's own info."""
    env = marine_env.parallel_env(scenario="random", max_time=12.0)
    stats = run_episode(env, RedTeamPolicy(0), seed=1)
    assert stats.violated and stats.first_violation is not None
    assert stats.worst[stats.first_violation["barrier"]] > 0.0
    assert stats.fallback_agent_steps == 0 and stats.certified_agent_steps == 0


def test_red_team_is_stopped_by_the_pure_filter_on_held_out_seeds():
    episodes, summary = monte_carlo(
        lambda: Shield(marine_env.parallel_env(scenario="random", max_time=12.0), clf=False),
        RedTeamPolicy, range(100, 104), progress=False)
    assert summary["episodes"] == 4 and summary["violating_episodes"] == 0
    assert summary["mean_intervention"] > 0.5  # it really had to push back


def test_monte_carlo_summary_counts_every_episode():
    episodes, summary = monte_carlo(
        lambda: Shield(marine_env.parallel_env(scenario="random", max_time=40.0)),
        lambda seed: NominalPolicy(), range(110, 113), progress=False)
    assert len(episodes) == 3 and summary["episodes"] == 3
    assert summary["reach_rate"] == sum(e.reached_by_t_bar for e in episodes) / 12
    assert summary["reach_rate"] > 0.5
    assert 0.0 <= summary["time_in_goal_after_entry"] <= 1.0


def test_weighted_noise_stays_in_the_ball_with_its_shape():
    env = marine_env.parallel_env(scenario="random", noise="weighted", eps=0.5)
    env.reset(seed=3)
    policy = RandomPolicy(3)
    observations = env.reset(seed=3)[0]
    worst = np.zeros(6)
    for _ in range(200):
        error = env.unwrapped.x_hat - env.state().reshape(-1, 6)
        assert np.all(np.linalg.norm(error, axis=1) <= 0.5 + 1e-12)
        worst = np.maximum(worst, np.abs(error).max(axis=0))
        observations, *_ = env.step(policy.predict(observations))
    assert np.all(worst[:2] > 0.2) and np.all(worst[2:] <= 0.05 + 1e-12)
