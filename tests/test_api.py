"""PettingZoo API conformance (parallel and AEC), seeding, rendering and the registry."""

from __future__ import annotations

import warnings

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import marine_env


def test_parallel_api():
    env = marine_env.parallel_env()
    assert env.render_mode is None  # the attribute exists even when not rendering
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports soft API problems as warnings
        parallel_api_test(env, num_cycles=1000)


@pytest.mark.parametrize("kwargs", [
    dict(max_time=5.0),
    dict(scenario="random", current="field", gamma=0.5, noise="uniform", eps=0.5, max_time=5.0),
])
def test_parallel_seed(kwargs):
    parallel_seed_test(lambda: marine_env.parallel_env(**kwargs))


def test_aec_api():
    env = marine_env.env(max_time=5.0)
    assert env.render_mode is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the unbounded observation box is intentional (positions, ranges); ignore that hint only
        warnings.filterwarnings("ignore", message=".*observation space value is.*infinity")
        api_test(env, num_cycles=100)


def test_render_rgb_array():
    """PettingZoo's render_test loops over metadata['render_modes']; restrict it to rgb_array
    (no display in tests) by narrowing the metadata of the instance it builds."""

    def make(render_mode):
        env = marine_env.env(render_mode=render_mode, max_time=5.0)
        env.metadata = {**env.metadata, "render_modes": ["rgb_array"]}
        return env

    render_test(make)
    assert "rgb_array" in marine_env.parallel_env().metadata["render_modes"]


def test_registry():
    assert marine_env.ENV_ID in pettingzoo.parallel_registry
    env = pettingzoo.make("parallel", marine_env.ENV_ID, max_time=1.0)
    assert isinstance(env, marine_env.MarineVehiclesEnv)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents)
    steps = 0
    while env.agents:
        _, rewards, _, _, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(np.isfinite(r) for r in rewards.values())
        steps += 1
    assert steps == round(1.0 / env.dt)
    aec = pettingzoo.make("aec", marine_env.ENV_ID, max_time=1.0)
    aec.reset(seed=0)
    assert aec.agents == env.possible_agents
