"""A stepped ``Shield`` pickled or copied mid-episode continues bit for bit: the env's random
state and the solvers' warm state (``shields.solve.sessions``) travel with it."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

import marine_env
from shields import Shield

KW = dict(n_agents=4, scenario="random", current="time_varying", gamma=0.3, noise="uniform",
          eps=0.1, max_cycles=400)


def _actions(agents, steps, seed=5):
    rng = np.random.default_rng(seed)
    return [{a: rng.uniform(-1.0, 1.0, 2) for a in agents} for _ in range(steps)]


def _step_both(env, twin, actions):
    """Step both with the same actions; every step's true state, applied action and barrier
    values must agree exactly."""
    for acts in actions:
        assert env.agents == twin.agents
        if not env.agents:
            break
        _, _, _, _, info = env.step(acts)
        _, _, _, _, info_twin = twin.step(acts)
        np.testing.assert_array_equal(env.unwrapped._states, twin.unwrapped._states)
        for agent in info:
            shield, other = info[agent]["shield"], info_twin[agent]["shield"]
            np.testing.assert_array_equal(shield["applied"], other["applied"])
            assert info[agent]["h_max"] == info_twin[agent]["h_max"]


@pytest.mark.parametrize("copier", [lambda env: pickle.loads(pickle.dumps(env)), copy.deepcopy],
                         ids=["pickle", "deepcopy"])
@pytest.mark.parametrize("options", [{}, {"clf": False}, {"mode": "decentralized"}],
                         ids=["default", "rl", "decentralized"])
def test_a_copy_taken_at_step_100_continues_200_steps_bit_for_bit(copier, options):
    env = Shield(marine_env.parallel_env(**KW), **options)
    env.reset(seed=3)
    actions = _actions(env.possible_agents, 300)
    for acts in actions[:100]:
        env.step(acts)
    twin = copier(env)
    _step_both(env, twin, actions[100:])


def test_without_the_warm_state_a_copy_drifts():
    """The property above is not automatic: a copy whose daqp session starts cold (as it did
    before the warm state was saved) leaves the original's trajectory within a few steps."""
    env = Shield(marine_env.parallel_env(**KW))
    env.reset(seed=3)
    actions = _actions(env.possible_agents, 300)
    for acts in actions[:100]:
        env.step(acts)
    twin = pickle.loads(pickle.dumps(env))
    twin.core.reset()  # the solvers' warm state forgotten
    with pytest.raises(AssertionError):
        _step_both(env, twin, actions[100:])
