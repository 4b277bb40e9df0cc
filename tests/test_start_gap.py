"""``shields.start_gap.robust_start_gap``: the least start distance inside the shield's robust
pair sets, checked at its corners (the bows facing each other) and end to end on the random
scenario's first step."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from shields import Shield, ShieldConfig
from shields.filter import FilterModel, SafetyFilter
from shields.start_gap import pair_values, robust_start_gap


@pytest.fixture(scope="module")
def gap():
    return robust_start_gap(0.5, 0.2)


def test_the_gap_is_the_least_distance_of_the_robust_pair_row(gap):
    """At ``gap - 2 eps`` (the distance the bisection found) every heading pair of a finer grid
    (and the bows facing each other) is inside; 5 cm closer the facing bows are outside; the
    gap exceeds the env's own (``marine_env.scenarios.start_gap``) by the bow points and the
    estimation error."""
    from marine_env.scenarios import start_gap

    env = marine_env.parallel_env(n_agents=2, scenario="head_on", gamma=0.5, eps=0.2,
                                  current="adversarial", noise="uniform")
    env.reset(seed=0)
    core = SafetyFilter(FilterModel.from_env(env), ShieldConfig())
    fine = np.linspace(-np.pi, np.pi, 17)
    headings = np.array([(a, b) for a in fine for b in fine] + [(0.0, np.pi)])
    assert pair_values(gap - 0.4, headings, core).max() <= 1e-6
    assert pair_values(gap - 0.45, np.array([(0.0, np.pi)]), core)[0] > 0.0
    assert gap > start_gap(0.5, 1.0) + 1.0
    assert robust_start_gap(0.5, 0.0) < gap - 0.4  # the estimation error widens it


def test_random_starts_at_the_gap_begin_inside_every_pair_row(gap):
    """The dense random scenario with ``start_gap=gap``: no pair row outside its set at the
    first step (with the default gap about 40 of N = 64's pairs are)."""
    outside = {}
    for name, value in (("default", None), ("robust", gap)):
        env = Shield(marine_env.parallel_env(n_agents=64, scenario="random", gamma=0.5,
                                             current="adversarial", eps=0.2, noise="uniform",
                                             start_gap=value), mode="decentralized")
        env.reset(seed=3)
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
        outside[name] = {k for a in env.possible_agents
                         for k, v in infos[a]["shield"]["h_bar_hat"].items()
                         if k.startswith("h_ij") and v > 0.0}
    assert len(outside["default"]) > 10
    assert outside["robust"] == set()
