"""The training route (agents.rl.training, agents.rl.vec_env, agents.rl.shaping,
agents.rl.lagrangian):
smoke runs shielded / unshielded / Lagrangian, decision interval, truncation bootstrap,
determinism, save -> load, VecNormalize statistics, a learning test that can fail. Fast: tiny
budgets on short episodes."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from agents.rl.sb3 import INSTALL_HINT
from shields.config import ShieldConfig

pytestmark = pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                                reason=INSTALL_HINT)

if importlib.util.find_spec("stable_baselines3") is not None:
    import torch

    from agents.rl.lagrangian import LagrangianConfig, dual_step
    from agents.rl.sb3 import load_metadata, load_policy, make_env
    from agents.rl.training import (
        RL_SHIELD,
        PPOConfig,
        TrainConfig,
        build_model,
        build_vec_env,
        train,
    )
    from agents.rl.vec_env import vec_env_class

    torch.set_num_threads(1)

TINY = {"n_agents": 2, "scenario": "crossing", "max_time": 1.0}  # 20 env steps per episode


def tiny(**changes) -> TrainConfig:
    """One env, torque actions, the ``clf`` feature, no goal shaping (what these tests replay)."""
    base = {"env": TINY, "decision_interval": 5, "sim_steps": 320, "eval_every": 0,
            "eval_seeds": (10_000,), "ppo": PPOConfig(n_steps=16, batch_size=32, n_epochs=1),
            "action": "torque", "features": ("clf",), "goal_shaping": 0.0, "n_envs": 1}
    return TrainConfig(**{**base, **changes})


@pytest.mark.parametrize("variant", ["shielded", "unshielded", "lagrangian"])
def test_smoke_training_writes_model_logs_and_config(tmp_path, variant):
    config = tiny(shield=variant == "shielded", eval_every=160, checkpoint_every=160,
                  lagrangian=LagrangianConfig(lr=1.0) if variant == "lagrangian" else None)
    result = train(config, tmp_path, progress=False, formats=("csv", "tensorboard"))
    assert result["variant"] == f"ppo_{variant}"
    assert result["sim_agent_steps"] >= 320 and result["episodes"] >= 8
    for name in ("model.zip", "model.json", "model_vecnormalize.pkl", "config.json",
                 "train.json", "progress.csv", "eval/evaluations.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert list(tmp_path.glob("events.out.tfevents.*")), "no TensorBoard events"
    assert list((tmp_path / "checkpoints").glob("model_*_steps.zip"))
    assert TrainConfig.from_json(json.loads((tmp_path / "config.json").read_text())) == config
    meta = load_metadata(tmp_path / "model.zip")
    assert meta["decision_interval"] == 5 and meta["shield"] == (variant == "shielded")
    assert meta["env"] == TINY
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    for key in ("safety/cum_unsafe_agent_steps", "safety/fallback_frac", "rollout/reach",
                "eval/success_rate"):
        assert key in header
    shares = [h["safety_shares"] for h in result["history"]]
    if variant == "shielded":
        assert result["cum_unsafe_agent_steps"] == 0
        assert "safety/robust" in header  # every agent-step counted in one safety status
        assert all(sum(s.values()) == pytest.approx(1.0) for s in shares)
        # the sidecar names every shield option, the view barrier among them
        assert meta["shield_options"] == ShieldConfig.from_options(RL_SHIELD).as_options()
    else:
        assert shares == [None] * len(shares)
    if variant == "lagrangian":
        history = result["lagrangian"]
        assert history and all(h["lambda"] >= 0 for h in history)


def test_progress_bar_counts_the_budgets_agent_steps_and_ends_once(tmp_path, capsys):
    result = train(tiny(shield=False, sim_steps=300), tmp_path, progress=True,
                   formats=("stdout",))
    bar = capsys.readouterr().err.replace("\r", "\n")
    assert result["sim_agent_steps"] > 300  # PPO ends its last rollout past the budget
    assert bar.count("100%") == 1 and "300/300" in bar and "agent-step" in bar


@pytest.mark.parametrize("form", ["braking", "paper"])
def test_view_barrier_option_reaches_the_training_shield(form):
    from scripts.train_rl import config_of, parse_args

    config = config_of(parse_args(["--view-barrier", form, "--view-decel", "0.8"]), "shielded")
    assert config.shield_config == ShieldConfig.from_options(
        {"clf": False, "view.barrier": form, "view.decel": 0.8})
    env = make_env(shield=True, shield_options=config.shield_config, **TINY)
    assert (env.config.view.barrier, env.config.view.decel, env.config.clf) == (form, 0.8, False)
    env.close()


def test_dual_step_rises_with_cost_and_is_projected():
    config = LagrangianConfig(lr=0.5, limit=1.0, lambda_max=3.0)
    assert dual_step(0.0, 3.0, config) == 1.0
    assert dual_step(1.0, 0.0, config) == 0.5
    assert dual_step(0.2, 0.0, config) == 0.0
    assert dual_step(2.9, 10.0, config) == 3.0
    with pytest.raises(ValueError, match="lr"):
        LagrangianConfig(lr=-1.0)


def test_default_is_the_recipe_and_a_residual_acts_on_torque():
    config = TrainConfig()
    assert (config.action, config.goal_shaping, config.features, config.n_envs,
            config.ppo.n_steps, config.ppo.batch_size, config.sim_steps) == (
        "velocity", 2.0, ("clf", "bearing"), 8, 128, 512, 3_000_000)
    assert TrainConfig(residual_scale=0.5).action == "torque"


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match=r"TrainConfig\.decision_interval=0"):
        TrainConfig(decision_interval=0)
    # evaluation seeds are held out of training's
    with pytest.raises(ValueError, match=r"TrainConfig\.eval_seeds=5: expected an integer >= 1"):
        TrainConfig(eval_seeds=(5,))
    with pytest.raises(ValueError, match=r"PPOConfig\.gamma=1\.5"):
        PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match=r"ShieldConfig\.view\.barrier='cone'"):
        TrainConfig(shield_config={"view.barrier": "cone"})
    with pytest.raises(ValueError, match=r"TrainConfig\.shield_config=3"):
        TrainConfig(shield_config=3)
    with pytest.raises(ValueError, match="features"):
        TrainConfig(features=("bogus",))
    with pytest.raises(ValueError, match="lr_schedule"):
        PPOConfig(lr_schedule="cosine")


def test_linear_schedule_takes_the_learning_rate_to_zero():
    config = tiny(ppo=PPOConfig(n_steps=16, batch_size=32, n_epochs=1, learning_rate=1e-3,
                                lr_schedule="linear"))
    venv = build_vec_env(config)
    model = build_model(config, venv)
    assert model.lr_schedule(1.0) == pytest.approx(1e-3)   # progress remaining 1: the start
    assert model.lr_schedule(0.25) == pytest.approx(2.5e-4)
    assert model.lr_schedule(0.0) == pytest.approx(0.0)
    assert build_model(tiny(), build_vec_env(tiny())).lr_schedule(0.0) == pytest.approx(3e-4)


class _Recorder:
    """Wraps an env and records every joint action it is stepped with."""

    def __init__(self, env) -> None:
        self.env, self.actions = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, actions):
        self.actions.append(np.stack([actions[a] for a in self.env.agents]))
        return self.env.step(actions)


def test_decision_interval_holds_the_action_and_shield_filters_every_step():
    env = _Recorder(make_env(shield=True, **TINY))
    venv = vec_env_class()(env, decision_interval=5)
    venv.seed(0)
    venv.reset()
    base = env.unwrapped
    first, second = np.array([[0.5, 0.2], [-0.3, 0.1]]), np.array([[0.1, -0.4], [0.2, 0.3]])
    _, _, _, infos = venv.step(first.astype(np.float32))
    assert base.time == pytest.approx(5 * base.dt)
    assert len(env.actions) == 5 and all(np.allclose(a, first) for a in env.actions)
    assert all(info["env_steps"] == 5 for info in infos)
    venv.step(second.astype(np.float32))
    assert len(env.actions) == 10 and all(np.allclose(a, second) for a in env.actions[5:])
    # the shield filtered each of those steps: its report follows the state, step by step
    assert all("shield_intervention" in info for info in infos)


def test_truncation_provides_terminal_observation_and_is_bootstrapped():
    """An episode of 20 env steps = 4 decisions: PPO's buffer reward at the truncated decision
    is the env's reward plus gamma V(terminal observation) (SB3's TimeLimit handling)."""
    config = tiny(shield=False, norm_obs=False, norm_reward=False, shaping=0.0,
                  ppo=PPOConfig(n_steps=6, batch_size=12, n_epochs=1, gamma=0.9))
    venv = build_vec_env(config)
    model = build_model(config, venv)
    total, callback = model._setup_learn(12, None)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=6)
    # replay the same actions on the same seeded env to get the raw rewards and terminal obs
    replay = vec_env_class()(make_env(**TINY), decision_interval=5, features=config.features)
    replay.seed(0)
    replay.reset()
    actions = np.clip(model.rollout_buffer.actions, -1, 1)
    for k in range(4):
        obs, reward, dones, infos = replay.step(actions[k].astype(np.float32))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    terminal = np.stack([i["terminal_observation"] for i in infos])
    assert not np.allclose(terminal, obs)  # the next episode's first observation differs
    with torch.no_grad():
        values = model.policy.predict_values(torch.as_tensor(terminal)).numpy().ravel()
    np.testing.assert_allclose(model.rollout_buffer.rewards[3], reward + 0.9 * values,
                               rtol=1e-5, atol=1e-5)


def test_bearing_feature_is_the_goal_bearing_from_the_bow():
    """``"bearing"`` appends sin, cos of the goal's bearing from the heading (true state: no
    noise), against the state and goals directly; ``"clf"`` before it, sqrt(2V) >= 0."""
    from agents.rl.vec_env import policy_features

    env = make_env(n_agents=4, scenario="random")
    obs, _ = env.reset(seed=3)
    for _ in range(30):  # move and turn off the line to the goal
        obs, *_ = env.step({a: np.array([0.6, 0.8]) for a in env.agents})
    stacked = np.stack([obs[a] for a in env.possible_agents])
    x = env.unwrapped.state().reshape(-1, 6)
    goals = env.unwrapped.scenario.goals
    bearing = np.arctan2(goals[:, 1] - x[:, 1], goals[:, 0] - x[:, 0]) - x[:, 2]
    out = policy_features(stacked, env, ("clf", "bearing"))
    assert out.shape == (4, stacked.shape[1] + 3)
    np.testing.assert_allclose(out[:, -2], np.sin(bearing), atol=1e-5)
    np.testing.assert_allclose(out[:, -1], np.cos(bearing), atol=1e-5)
    assert np.all(out[:, -3] > 0) and np.all(np.abs(np.cos(bearing)) < 0.999)


def _first_rollout(seed: int):
    config = tiny(seed=seed, shield=False)
    model = build_model(config, build_vec_env(config))
    model.learn(total_timesteps=config.ppo.n_steps * 2)
    return model.rollout_buffer.observations.copy(), model.rollout_buffer.actions.copy()


def test_same_seed_same_first_rollout():
    a, b, c = _first_rollout(3), _first_rollout(3), _first_rollout(4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    config = tiny(shield=True, features=("clf", "bearing"), residual_scale=0.5)
    return config, train(config, out, progress=False, formats=("csv",)), out


def test_save_load_identical_actions_and_vecnormalize_restored(saved):
    from stable_baselines3.common.vec_env import VecNormalize

    config, result, out = saved
    policy, again = load_policy(out / "model.zip"), load_policy(out / "model.zip")
    meta = load_metadata(out / "model.zip")
    stats = VecNormalize.load(str(out / "model_vecnormalize.pkl"), build_vec_env(config).venv)
    np.testing.assert_allclose(meta["obs_normalization"]["mean"], stats.obs_rms.mean)
    np.testing.assert_allclose(meta["obs_normalization"]["var"], stats.obs_rms.var)
    assert stats.obs_rms.count >= result["timesteps"] and not np.allclose(stats.obs_rms.mean, 0)
    assert policy.decision_interval == 5 and policy.residual_scale == 0.5
    assert policy.features == ("clf", "bearing")
    env = make_env(shield=True, **TINY)
    observations, _ = env.reset(seed=7)
    for _ in range(7):
        a, b = policy.predict(observations, env), again.predict(observations, env)
        for agent in a:
            np.testing.assert_array_equal(a[agent], b[agent])
            assert env.action_space(agent).contains(a[agent])
        observations, *_ = env.step(a)


def test_loaded_policy_holds_its_decision(saved):
    _, _, out = saved
    policy = load_policy(out / "model.zip")
    calls = []
    decide = policy.decide
    policy.decide = lambda obs, env=None: calls.append(env.unwrapped.time) or decide(obs, env)
    env = make_env(shield=True, **TINY)
    observations, _ = env.reset(seed=1)
    while env.agents:
        observations, *_ = env.step(policy.predict(observations, env))
    dt = env.unwrapped.dt
    np.testing.assert_allclose(calls, np.arange(0, 20, 5) * dt)


def test_short_training_beats_random_on_fixed_seeds(tmp_path):
    """A learning test that can fail: after 60 k simulated agent-steps of shielded PPO on the
    fixed two-agent crossing, the env return (1 per metre of progress, 10 on arrival) behind the
    shield beats the random policy's and a standing policy's (0) by 5 on the same three seeds.
    The untrained network (mean action ~ 0) stands still and fails it."""
    from agents import RandomPolicy
    from agents.rl.evaluation import evaluate

    env = {"n_agents": 2, "scenario": "crossing", "max_time": 20.0}
    config = TrainConfig(env=env, shield=True, sim_steps=60_000, eval_every=0,
                         action="torque", features=("clf",), goal_shaping=0.0, n_envs=1,
                         ppo=PPOConfig(n_steps=128, batch_size=128))
    train(config, tmp_path, progress=False, formats=("csv",))
    seeds = [10_000, 10_001, 10_002]

    def score(policy):
        return evaluate(policy, seeds, env, shield=True)["summary"]["env_return"]

    learned, random = score(load_policy(tmp_path / "model.zip")), score(RandomPolicy(0))
    assert learned > max(random, 0.0) + 5.0, (learned, random)


def test_shaping_is_potential_based_and_env_reward_unchanged():
    """With gamma = 1 the shaping terms of an episode telescope to Phi(end) - Phi(start); the
    monitor below the shaping reports the env's own return."""
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.rl.shaping import potential, training_reward_class

    inner = vec_env_class()(make_env(shield=True, **TINY), decision_interval=5)
    inner.seed(2)
    venv = training_reward_class()(VecMonitor(inner), gamma=1.0, shaping=1.0,
                                   intervention=0.5, goal_shaping=2.0, goal_level=0.1)
    venv.reset()
    start = potential([i["V"] for i in inner.reset_infos], 1.0, 2.0, 0.1)
    rng = np.random.default_rng(1)
    shaped = env_total = penalty = 0.0
    for _ in range(4):
        _, reward, dones, infos = venv.step(rng.uniform(-1, 1, (2, 2)).astype(np.float32))
        shaped += venv.last_terms["shaping"]
        penalty += venv.last_terms["intervention"]
        env_total += np.array([i["env_reward"] for i in infos])
        np.testing.assert_allclose(reward, np.array([i["env_reward"] for i in infos])
                                   + venv.last_terms["shaping"] + venv.last_terms["intervention"],
                                   rtol=1e-5, atol=1e-5)
    assert dones.all()
    end = potential([i["V"] for i in infos], 1.0, 2.0, 0.1)
    np.testing.assert_allclose(shaped, end - start, rtol=1e-9, atol=1e-9)
    assert np.all(penalty <= 0) and np.any(penalty < 0)
    np.testing.assert_allclose([i["episode"]["r"] for i in infos], env_total, atol=1e-6)


def test_resume_continues_the_model_and_its_statistics(tmp_path):
    config = tiny(shield=False)
    first = train(config, tmp_path / "a", progress=False, formats=("csv",))
    second = train(config, tmp_path / "b", resume=tmp_path / "a" / "model.zip", progress=False,
                   formats=("csv",))
    assert second["timesteps"] >= first["timesteps"] + 64
    import pickle

    a, b = (pickle.loads((tmp_path / d / "model_vecnormalize.pkl").read_bytes()).obs_rms
            for d in "ab")
    assert b.count > a.count + 60  # the statistics went on from the first run's


def test_red_team_objective_pays_for_barriers_and_violations(tmp_path):
    """``objective="violate"`` (agents.rl.redteam_reward): the reward is k clip(h_max, -2, 1) plus
    10
    per violating agent-step, checked on hand-built folded infos and on a tiny run through the
    shield (whose rewards must equal the formula on the infos it saw)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.rl.redteam_reward import violation_reward, violation_reward_class

    infos = [{"env_steps": 5, "h_max": -3.0, "unsafe_steps": 0},
             {"env_steps": 5, "h_max": -0.5, "unsafe_steps": 0},
             {"env_steps": 5, "h_max": 0.3, "unsafe_steps": 2}]
    np.testing.assert_allclose(violation_reward(infos), [-10.0, -2.5, 21.5])
    with pytest.raises(ValueError, match="objective"):
        tiny(objective="crash")
    inner = vec_env_class()(make_env(shield=True, **TINY), decision_interval=5)
    inner.seed(3)
    venv = violation_reward_class()(VecMonitor(inner))
    venv.reset()
    for _ in range(3):
        _, reward, _, infos = venv.step(np.ones((2, 2), dtype=np.float32))
        np.testing.assert_allclose(reward, violation_reward(infos), rtol=1e-6)
    result = train(tiny(objective="violate"), tmp_path, progress=False, formats=())
    assert result["sim_agent_steps"] >= 320 and (tmp_path / "model.zip").stat().st_size > 0
