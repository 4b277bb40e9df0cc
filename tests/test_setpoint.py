"""The velocity set-point action (agents.rl.setpoint): the inner loop tracks constant set-points on
the env (no shield, no current) inside the box; the option is validated; a velocity policy saved
and loaded acts the same through agents.load_policy."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

import marine_env
from agents.rl.setpoint import SetpointConfig, SetpointLoop, check_action
from marine_env.vessel import STATE_DIM, R, U

HAS_SB3 = importlib.util.find_spec("stable_baselines3") is not None


def test_inner_loop_tracks_constant_setpoints_in_the_box():
    env = marine_env.parallel_env(n_agents=3, scenario="random", max_time=20.0)
    observations, _ = env.reset(seed=3)
    config = SetpointConfig()
    loop = SetpointLoop(config, env.vessel)
    actions = np.array([[0.7, 0.4], [-0.8, -0.6], [1.0, 0.0]])
    ref = config.reference(actions)
    np.testing.assert_allclose(ref, [[0.7, 0.4], [-0.4, -0.6], [1.0, 0.0]])
    proposals = []
    for _ in range(60):  # 3 s, twelve time constants
        obs = np.stack([observations[a] for a in env.agents])
        proposal = loop(actions, obs)
        proposals.append(proposal)
        observations, *_ = env.step({a: proposal[i] for i, a in enumerate(env.agents)})
    proposals = np.array(proposals)
    assert np.all(np.abs(proposals) <= 1.0)
    assert np.any(np.abs(proposals) == 1.0)  # large initial errors saturate: the clip acts
    states = env.state().reshape(-1, STATE_DIM)
    np.testing.assert_allclose(states[:, [U, R]], ref, atol=0.02)


def test_setpoint_and_action_validation():
    with pytest.raises(ValueError, match="action='thrust'"):
        check_action("thrust")
    with pytest.raises(ValueError, match=r"SetpointConfig.r_max=-1"):
        SetpointConfig(r_max=-1.0)
    with pytest.raises(ValueError, match=r"setpoint.u_max=2.0.*terminal surge speed"):
        SetpointLoop(SetpointConfig(u_max=2.0), marine_env.vessel.DEFAULT_VESSEL)


@pytest.mark.skipif(not HAS_SB3, reason="stable-baselines3 is not installed")
def test_train_config_action_option(tmp_path):
    from agents.rl.training import TrainConfig

    with pytest.raises(ValueError, match="action='thrust'"):
        TrainConfig(action="thrust")
    with pytest.raises(ValueError, match="residual_scale=0.5"):
        TrainConfig(action="velocity", residual_scale=0.5)
    config = TrainConfig(action="velocity", setpoint={"r_max": 0.8})
    assert config.setpoint == SetpointConfig(r_max=0.8)
    assert TrainConfig.from_json(config.to_json()) == config


@pytest.mark.skipif(not HAS_SB3, reason="stable-baselines3 is not installed")
def test_velocity_policy_save_load_identical_actions(tmp_path):
    import torch

    from agents import load_policy
    from agents.rl.sb3 import load_metadata, make_env
    from agents.rl.training import PPOConfig, TrainConfig, train

    torch.set_num_threads(1)
    env_kwargs = {"n_agents": 2, "scenario": "crossing", "max_time": 2.0}
    setpoint = SetpointConfig(r_max=0.7)
    config = TrainConfig(env=env_kwargs, action="velocity", setpoint=setpoint,
                         sim_steps=2_400, eval_every=0, eval_seeds=(10_000,),
                         ppo=PPOConfig(n_steps=40, batch_size=40, n_epochs=1))
    train(config, tmp_path, progress=False, formats=("csv",))
    meta = load_metadata(tmp_path / "model.zip")
    assert meta["action"] == "velocity" and meta["setpoint"]["r_max"] == 0.7
    policy, again = load_policy(tmp_path / "model.zip"), load_policy(tmp_path / "model.zip")
    assert policy.setpoint == setpoint
    env = make_env(shield=True, **env_kwargs)
    inner = SetpointLoop(setpoint, env.unwrapped.vessel)
    observations, _ = env.reset(seed=7)
    for step in range(12):
        a, b = policy.predict(observations, env), again.predict(observations, env)
        obs = np.stack([observations[k] for k in observations])
        if step % policy.decision_interval == 0:
            held = policy.decide(obs, env)
        expected = inner(held, obs).astype(np.float32)  # the set-point loop, not the raw action
        for i, agent in enumerate(a):
            np.testing.assert_array_equal(a[agent], b[agent])
            np.testing.assert_allclose(a[agent], expected[i], atol=1e-6)
            assert env.action_space(agent).contains(a[agent])
        observations, *_ = env.step(a)
