"""PettingZoo API conformance (parallel and AEC), seeding, rendering and the registry."""

from __future__ import annotations

import warnings

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
)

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


def test_max_cycles_alias_and_pettingzoo_max_cycles_test():
    max_cycles_test(marine_env)  # builds parallel_env(max_cycles=4) and env(max_cycles=4)
    env = marine_env.parallel_env(max_cycles=7)
    assert env.max_cycles == 7 and env.max_time == pytest.approx(7 * env.dt)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
    assert steps == 7
    default = marine_env.parallel_env()
    assert default.max_cycles == round(default.max_time / default.dt)
    with pytest.raises(ValueError, match="max_cycles"):
        marine_env.parallel_env(max_cycles=5, max_time=1.0)
    for bad in (0, 2.5, True, "4"):
        with pytest.raises(ValueError, match="max_cycles"):
            marine_env.parallel_env(max_cycles=bad)
        with pytest.raises(ValueError, match="max_cycles"):
            default.max_cycles = bad
    default.max_cycles = np.int64(3)  # as PettingZoo's parallel_api_test sets it
    default.reset(seed=0)
    for _ in range(3):
        _, _, _, truncations, _ = default.step({a: np.zeros(2) for a in default.agents})
    assert all(truncations.values()) and not default.agents


def test_state_space_beside_state():
    env = marine_env.parallel_env(n_agents=3, scenario="random", max_cycles=5)
    space = env.state_space
    assert space is env.state_space  # the same object every call
    assert space.shape == (18,) and space.dtype == np.float64
    env.reset(seed=1)
    while env.agents:
        assert env.state() in space
        env.step({a: np.ones(2) for a in env.agents})
    aec = marine_env.env(n_agents=3, scenario="random", max_cycles=5)
    assert aec.state_space == space
    aec.reset(seed=1)
    assert aec.state() in aec.state_space


def test_aec_rejects_a_bad_action_at_its_own_turn_and_stays_usable():
    """The NaN of vessel_0 raises at vessel_0's turn (not at the last agent's), is not buffered,
    and the retried turn gives the episode of an env that never saw it."""
    env, ref = marine_env.env(max_cycles=3), marine_env.env(max_cycles=3)
    env.reset(seed=3)
    ref.reset(seed=3)
    for agent in ref.agent_iter():
        action = None if ref.truncations[agent] else np.array([0.4, -0.2])
        if action is not None:
            for bad in (np.array([np.nan, 0.0]), ["0.1", "0.2"], np.array([True, False])):
                assert env.agent_selection == agent
                with pytest.raises((ValueError, TypeError), match=agent):
                    env.step(bad)
        env.step(action)
        ref.step(action)
        assert np.array_equal(env.state(), ref.state())
    assert not env.agents and not ref.agents
