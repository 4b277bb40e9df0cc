"""``shields.VectorShield`` over ``marine_env.vector_env``: scenario b is the single ``Shield``
reset with scenario b's seed, bit for bit (across the batched env's autoreset), its figures as
arrays; a pickled VectorShield continues bit for bit."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import marine_env
from shields import Shield, VectorShield
from shields.report import SAFETY_STATUSES

KW = dict(n_agents=3, scenario="random", current="time_varying", gamma=0.3, noise="uniform",
          eps=0.1, max_cycles=40)
B, STEPS = 6, 100  # two autoresets per scenario


def _actions(seed=3):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.2, 1.2, (STEPS, B, KW["n_agents"], 2))


@pytest.mark.parametrize("options", [{}, {"clf": False}], ids=["default", "rl"])
def test_each_scenario_is_the_single_shield_with_its_seed_bit_for_bit(options):
    actions = _actions()
    shield = VectorShield(marine_env.vector_env(B, seed=100, **KW), **options)
    obs, _ = shield.reset()
    singles = [Shield(marine_env.parallel_env(**KW), **options) for _ in range(B)]
    single_obs = [s.reset(seed=100 + b)[0] for b, s in enumerate(singles)]
    for b, s in enumerate(singles):
        np.testing.assert_array_equal(obs[b], np.stack([single_obs[b][a] for a in s.agents]))
    for t in range(STEPS):
        obs, rewards, _, truncations, infos = shield.step(actions[t])
        for b, s in enumerate(singles):
            agents = s.agents
            o, r, _, tr, info = s.step(dict(zip(agents, actions[t, b])))
            report = infos["shield"]
            np.testing.assert_array_equal(  # the single shield's info holds them as float32
                report["applied"][b].astype(np.float32),
                np.stack([info[a]["shield"]["applied"] for a in agents]))
            np.testing.assert_array_equal(report["applied"][b], s.last_report.applied)
            np.testing.assert_array_equal(infos["h_max"][b], [info[a]["h_max"] for a in agents])
            np.testing.assert_array_equal(rewards[b], [r[a] for a in agents])
            assert [SAFETY_STATUSES[c] for c in report["safety"][b]] == \
                [info[a]["shield"]["safety"] for a in agents]
            np.testing.assert_array_equal(report["shield_certified"][b] > 0,
                                          [info[a]["shield"]["certified"] for a in agents])
            if tr[agents[0]]:  # the episode ended: the single shield resets, the batch did
                assert infos["_final"][b]
                o, _ = s.reset()
            np.testing.assert_array_equal(obs[b], np.stack([o[a] for a in s.agents]))


def test_a_pickled_vector_shield_continues_bit_for_bit():
    actions = _actions(seed=4)
    shield = VectorShield(marine_env.vector_env(B, seed=7, **KW))
    shield.reset()
    for t in range(30):
        shield.step(actions[t])
    twin = pickle.loads(pickle.dumps(shield))
    for t in range(30, STEPS):
        step, other = shield.step(actions[t]), twin.step(actions[t])
        np.testing.assert_array_equal(step.observations, other.observations)
        np.testing.assert_array_equal(step.infos["shield"]["applied"],
                                      other.infos["shield"]["applied"])
        np.testing.assert_array_equal(shield.venv.states, twin.venv.states)


def test_bad_input_is_named():
    with pytest.raises(TypeError, match="expected a MarineVectorEnv"):
        VectorShield(marine_env.parallel_env(**KW))
    shield = VectorShield(marine_env.vector_env(2, seed=0, **KW))
    with pytest.raises(RuntimeError, match="before reset"):
        shield.step(np.zeros((2, 3, 2)))
    shield.reset()
    with pytest.raises(ValueError, match="shape"):
        shield.step(np.zeros((2, 2, 2)))
