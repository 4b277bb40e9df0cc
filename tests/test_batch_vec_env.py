"""The training route's VecEnv over a batched env (agents.rl.batch_vec_env): entry for entry
the single-env ``MarineVecEnv`` over ``Shield`` with the same seeds (observations with
features, rewards, dones, the folded infos, through episode ends), the B scenarios split over
worker processes alike, and held-out scenarios replayed at every reset."""

from __future__ import annotations

import importlib.util
from dataclasses import replace

import numpy as np
import pytest

import marine_env
from agents.rl.sb3 import INSTALL_HINT
from shields import Shield, VectorShield

pytestmark = pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                                reason=INSTALL_HINT)

if importlib.util.find_spec("stable_baselines3") is not None:
    from agents.rl.batch_vec_env import batch_vec_env_class
    from agents.rl.setpoint import SetpointConfig
    from agents.rl.training import TrainConfig, batch_vec_env, build_vec_env, worker_shares
    from agents.rl.vec_env import vec_env_class

ENV = {"n_agents": 3, "scenario": "random", "max_time": 4.0}  # 80 steps: 16 decisions
#: the info keys both VecEnvs fold per decision (the single one has more of the env's own)
FOLDED = ("h_max", "unsafe_steps", "collision", "fov_violation", "intervention_sum",
          "shield_intervention", "fallback_steps", "env_reward", "env_steps", "V",
          "goal_reached", "goal_time", "nearest_distance", "TimeLimit.truncated", "is_success",
          "next_V")


@pytest.mark.parametrize("options", [
    {"decision_interval": 5, "features": ("clf", "bearing"), "setpoint": "velocity"},
    {"decision_interval": 3, "features": (), "residual_scale": 0.5},
])
def test_batch_entries_equal_single_shielded_vec_envs(options):
    """B = 3 scenarios seeded 7, 8, 9 behind ``VectorShield`` equal three ``MarineVecEnv``s
    over ``Shield`` seeded alike, for 55 decisions (through two or three episode ends;
    decision interval 3 cuts the last decision of each episode short)."""
    options = dict(options)
    if options.pop("setpoint", None):
        options["setpoint"] = SetpointConfig()
    batch = batch_vec_env_class()(
        VectorShield(marine_env.vector_env(3, seed=7, **ENV), clf=False), **options)
    singles = []
    for b in range(3):
        single = vec_env_class()(Shield(marine_env.parallel_env(**ENV), clf=False), **options)
        single.seed(7 + b)
        singles.append(single)
    n = ENV["n_agents"]
    np.testing.assert_array_equal(batch.reset(), np.concatenate([s.reset() for s in singles]))
    assert [i["V"] for i in batch.reset_infos] == [i["V"] for s in singles
                                                   for i in s.reset_infos]
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(55):
        actions = rng.uniform(-1, 1, (3 * n, 2)).astype(np.float32)
        obs, rewards, dones, infos = batch.step(actions)
        parts = [s.step(actions[b * n:(b + 1) * n]) for b, s in enumerate(singles)]
        np.testing.assert_array_equal(obs, np.concatenate([p[0] for p in parts]))
        np.testing.assert_array_equal(rewards, np.concatenate([p[1] for p in parts]))
        np.testing.assert_array_equal(dones, np.concatenate([p[2] for p in parts]))
        expected = [info for p in parts for info in p[3]]
        for got, want in zip(infos, expected):
            for key in FOLDED:
                assert (key in got) == (key in want), key
                if key in want and key != "terminal_observation":
                    assert got[key] == want[key], key
            if "terminal_observation" in want:
                np.testing.assert_array_equal(got["terminal_observation"],
                                              want["terminal_observation"])
            assert sum(got["safety_steps"]) == got["env_steps"]  # one status per agent-step
        ends += bool(dones.any())
    assert ends == 55 // -(-80 // options["decision_interval"])  # decisions per episode


def test_workers_split_the_batch_and_agree_with_one_process():
    """Five scenarios over two worker processes (3 + 2, seeds 0-2 and 3-4, as PPO's
    ``env.seed`` leaves them) step as the batch of five in this process."""
    config = TrainConfig(env=ENV, n_envs=5, workers=2, decision_interval=5, eval_every=0)
    assert worker_shares(5, 2) == [3, 2]
    inline = build_vec_env(replace(config, workers=1)).venv.venv.venv  # the base VecEnv
    workers = build_vec_env(config).venv.venv.venv
    assert type(inline).__name__ == "BatchVecEnv" and type(workers).__qualname__ == "ConcatVecEnv"
    try:
        assert workers.num_envs == inline.num_envs == 15
        assert workers.seed(0) == inline.seed(0) == [b for b in range(5) for _ in range(3)]
        np.testing.assert_array_equal(workers.reset(), inline.reset())
        rng = np.random.default_rng(1)
        for _ in range(4):
            actions = rng.uniform(-1, 1, (15, 2)).astype(np.float32)
            a, b = workers.step(actions), inline.step(actions)
            for x, y in zip(a[:3], b[:3]):
                np.testing.assert_array_equal(x, y)
        assert workers.get_attr("dt") == [0.05] * 15
    finally:
        workers.close()


def test_held_out_scenarios_start_again_at_every_reset():
    """The evaluation env (``episode_seeds``) resets to the same scenarios every time, after
    episodes ran in between; an unshielded batch is accepted and reports no shield keys."""
    config = TrainConfig(env=ENV, shield=False, decision_interval=5, eval_every=0)
    venv = batch_vec_env(config, 2, 10_000, [10_000, 10_004])
    first = venv.reset()
    for _ in range(20):
        _, _, _, infos = venv.step(np.zeros((venv.num_envs, 2), dtype=np.float32))
    assert "shield_intervention" not in infos[0]
    np.testing.assert_array_equal(venv.reset(), first)
    single = vec_env_class()(marine_env.parallel_env(**ENV), features=config.features)
    single.seed(10_004)
    np.testing.assert_array_equal(first[3:], single.reset())


def test_batch_vec_env_names_what_it_expects():
    with pytest.raises(TypeError, match="expected a marine_env.vector_env"):
        batch_vec_env_class()(marine_env.parallel_env(**ENV))
    with pytest.raises(ValueError, match="decision_interval=0"):
        batch_vec_env_class()(marine_env.vector_env(1, **ENV), decision_interval=0)
    with pytest.raises(ValueError, match=r"TrainConfig\.workers=3: expected at most n_envs=2"):
        TrainConfig(n_envs=2, workers=3)
