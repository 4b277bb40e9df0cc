"""The SB3 adapter (parameter sharing over the agents), SB3Policy, save/load, and smoke runs of
the RL training and comparison scripts. Fast: the whole file runs in well under a minute."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys

import numpy as np
import pytest

import agents.rl.sb3 as sb3_glue
from agents.rl.sb3 import INSTALL_HINT, require_sb3
from shields.report import SAFETY_STATUSES


def test_missing_sb3_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import now fails
    with pytest.raises(ImportError, match=r"marine-shield\[rl\]") as err:
        require_sb3()
    assert "torch==2.13.0" in str(err.value)
    assert "marine-shield[rl]" in INSTALL_HINT


HAVE_SB3 = importlib.util.find_spec("stable_baselines3") is not None
pytestmark_sb3 = pytest.mark.skipif(not HAVE_SB3, reason=INSTALL_HINT)

if HAVE_SB3:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

    from agents.rl.sb3 import (
        SB3Policy,
        load_metadata,
        load_model,
        load_policy,
        make_env,
        make_vec_env,
        save_model,
    )

    torch.set_num_threads(1)  # small MLPs: more intra-op threads only add latency

N = 4


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A PPO (n_steps=64 per agent) trained for 128 timesteps on the shielded env, saved."""
    venv = make_vec_env(seed=0, n_agents=N, shield=True, max_time=2.0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    path = tmp_path_factory.mktemp("model") / "ppo_test"
    zip_path, sidecar = save_model(model, path, {"variant": "test"})
    return model, zip_path, sidecar


@pytestmark_sb3
def test_vec_env_shapes_and_dtypes():
    env = make_env(n_agents=N, scenario="random", shield=True, max_time=0.5)
    venv = sb3_glue.MarineVecEnv(env)
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == N
    agent = env.possible_agents[0]
    assert venv.observation_space == env.observation_space(agent)
    assert venv.action_space == env.action_space(agent)
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (N, *venv.observation_space.shape) and obs.dtype == np.float32
    assert len(venv.reset_infos) == N
    steps = int(round(0.5 / env.unwrapped.dt))
    actions = np.stack([venv.action_space.sample() for _ in range(N)])
    for k in range(steps):
        obs, rewards, dones, infos = venv.step(actions)
        assert obs.shape == (N, *venv.observation_space.shape) and obs.dtype == np.float32
        assert rewards.shape == (N,) and rewards.dtype == np.float32
        assert dones.shape == (N,) and dones.dtype == bool
        assert len(infos) == N and all(isinstance(i, dict) for i in infos)
        assert all("shield_intervention" in i and "collision" in i for i in infos)
        if k < steps - 1:
            assert not dones.any()
    # the last step ends every agent's episode and auto-resets
    assert dones.all()
    for info in infos:
        assert info["terminal_observation"].shape == venv.observation_space.shape
        assert info["TimeLimit.truncated"] is True
    assert env.agents == env.possible_agents  # reset already
    assert venv.get_attr("dt") == [env.unwrapped.dt] * N
    assert venv.env_is_wrapped(type(env)) == [True] * N
    venv.close()


@pytestmark_sb3
def test_vec_env_seeding_is_reproducible():
    def rollout(seed):
        venv = sb3_glue.MarineVecEnv(make_env(n_agents=N, max_time=1.0))
        venv.seed(seed)
        first = venv.reset()
        actions = np.full((N, 2), 0.3, dtype=np.float32)
        for _ in range(20):  # one episode and the start of the next (fresh scenario)
            obs, *_ = venv.step(actions)
        return first, obs

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], a[1])  # a new random scenario after the auto-reset


@pytestmark_sb3
def test_ppo_learns_on_shielded_env(trained):
    model, zip_path, sidecar = trained
    assert model.num_timesteps >= 128
    assert zip_path.exists() and sidecar.exists()
    meta = load_metadata(zip_path)
    assert meta["algorithm"] == "PPO" and meta["variant"] == "test"


@pytestmark_sb3
def test_sb3_policy_actions_in_space(trained):
    model, zip_path, _ = trained
    env = make_env(n_agents=N, shield=True, max_time=1.0)
    observations, _ = env.reset(seed=1)
    for policy in (SB3Policy(model), load_policy(zip_path)):
        for _ in range(3):
            actions = policy.predict(observations, env)
            assert set(actions) == set(env.agents)
            for agent, action in actions.items():
                assert env.action_space(agent).contains(action)
            observations, *_ = env.step(actions)
    # deterministic: the same observations give the same actions, also after a reload
    again = load_policy(zip_path).predict(observations, env)
    first = SB3Policy(load_model(zip_path)).predict(observations, env)
    for agent in again:
        np.testing.assert_allclose(again[agent], first[agent], rtol=0, atol=1e-6)


@pytestmark_sb3
def test_sb3_policy_rejects_wrong_observations(trained):
    model, _, _ = trained
    with pytest.raises(ValueError, match="expects"):
        SB3Policy(model).predict({"vessel_0": np.zeros(3, dtype=np.float32)})


@pytestmark_sb3
def test_compare_quick_writes_files(tmp_path, trained):
    from scripts import compare

    _, zip_path, _ = trained
    result = compare.main(["--quick", "--out", str(tmp_path), "--n-agents", str(N),
                           "--policy", "random", "nominal", "--model", str(zip_path),
                           "--no-progress"])
    for name in ("compare.json", "compare.csv", "compare.png"):
        assert (tmp_path / name).stat().st_size > 0
    rows = result["rows"]
    assert {(r["policy"], r["mode"]) for r in rows} == {
        (p, m) for p in ("random", "nominal", "sb3") for m in ("none", "shield")}
    report = json.loads((tmp_path / "compare.json").read_text())
    assert len(report["episodes"]) == 3 * 2 * 2
    with (tmp_path / "compare.csv").open() as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == len(rows)
    for row in rows:
        assert 0.0 <= row["collision_rate"] <= 1.0 and 0.0 <= row["fov_violation_rate"] <= 1.0
        assert row["steps"] == 2 * 40 and row["steps_per_s"] > 0
        if row["mode"] == "shield":
            assert row["solve_ms_p50"] > 0 and 0.0 <= row["certified_frac"] <= 1.0
            assert row["fallback_steps"] >= 0
            shares = [row[f"safety_{k}"] for k in SAFETY_STATUSES]
            assert sum(shares) == pytest.approx(1.0)
            assert shares[0] <= row["certified_frac"] + 1e-12  # certified, none given up
        else:
            assert row["intervention_mean"] is None and row["safety_certified"] is None


@pytestmark_sb3
def test_train_rl_and_evaluate_smoke(tmp_path, capsys):
    from scripts import evaluate, train_rl

    result = train_rl.main(["--out", str(tmp_path), "--sim-steps", "320", "--variant",
                            "shielded", "lagrangian", "--n-agents", "2", "--scenario",
                            "crossing", "--max-time", "1.0", "--n-steps", "16",
                            "--batch-size", "32", "--n-epochs", "1", "--eval-every", "0",
                            "--checkpoint-every", "0", "--no-progress"])
    for name in ("learning_curves.png", "reach_vs_violations.png", "train_summary.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert set(result["runs"]) == {"shielded", "lagrangian"}
    assert result["runs"]["shielded"]["cum_unsafe_agent_steps"] == 0
    model = tmp_path / "shielded" / "model.zip"
    out = tmp_path / "eval"
    capsys.readouterr()
    report = evaluate.main(["--model", str(model), "--nominal", "--episodes", "2",
                            "--out", str(out), "--train-dir", str(tmp_path), "--no-progress"])
    for name in ("eval.json", "eval_reach.png", "learning_curves.png", "episode.gif"):
        assert (out / name).stat().st_size > 0, name
    table = capsys.readouterr().out.split("wrote:")[0].splitlines()[-6:]
    assert table[0].split()[:3] == ["policy", "shield", "reach"] and set(table[1]) == {"-"}
    for line in table[2:]:  # the shield's figures do not apply to an unshielded run
        assert (line.split()[1] == "none") == (line.split()[-3:-1] == ["—", "—"]), line
    rows = report["rows"]
    assert [(r["policy"], r["mode"]) for r in rows] == [
        (str(model), "shield"), (str(model), "none"), ("nominal", "shield"), ("nominal", "none")]
    for row in rows:
        assert (row["shield"] is None) == (row["mode"] == "none")  # the resolved options
        assert [e["seed"] for e in row["episodes"]] == [10_000, 10_001]
        assert row["env"]["scenario"] == "crossing"  # from the model's sidecar
    shielded = [r for r in rows if r["mode"] == "shield"]
    assert all(r["summary"]["unsafe_agent_steps"] == 0 for r in shielded)
    for row in rows:  # the safety status shares: every agent-step once, behind a shield only
        shares = row["summary"]["safety_shares"]
        assert (sum(shares.values()) == pytest.approx(1.0)) if row["mode"] == "shield" \
            else shares == {}


@pytestmark_sb3
def test_shipped_policy_loads_and_acts():
    import agents
    from agents.rl.sb3 import PRETRAINED

    meta = load_metadata(PRETRAINED)
    assert meta["shield"] is True and meta["shield_options"]["clf"] is False
    assert meta["env"]["scenario"] == "random" and meta["env"]["n_agents"] == 4
    assert PRETRAINED.stat().st_size < 1_000_000
    policy = agents.load_policy(PRETRAINED)
    assert policy.decision_interval == meta["decision_interval"]
    assert policy.obs_normalization is not None
    assert (policy.setpoint is not None) == (meta.get("action") == "velocity")
    env = make_env(shield=True, shield_options=meta["shield_options"], **meta["env"])
    observations, _ = env.reset(seed=10_000)
    start = {a: np.hypot(*observations[a][:2]) for a in env.agents}
    for _ in range(60):  # 3 s
        actions = policy.predict(observations, env)
        for agent, action in actions.items():
            assert env.action_space(agent).contains(action)
        observations, _, _, _, infos = env.step(actions)
        assert all(info["h_max"] <= 0.0 for info in infos.values())
    # it drives: every agent is closer to its goal after 3 s
    assert all(np.hypot(*observations[a][:2]) < start[a] for a in env.agents)


@pytestmark_sb3
def test_shipped_attacker_pushes_the_filter_and_breaks_the_bare_env():
    """The learned attacker acts at full authority every step: behind the pure filter it makes
    the shield intervene strongly and stays safe on the true state over 4 s; in the bare env
    the same seed's proposals put a true barrier above zero (what it was trained for)."""
    from agents.registry import policy_factory
    from agents.rl.sb3 import ATTACKER

    meta = load_metadata(ATTACKER)
    assert meta["train_config"]["objective"] == "violate" and meta["action"] == "torque"
    assert meta["env"]["current"] == "adversarial" and meta["env"]["eps"] == 0.2
    assert ATTACKER.stat().st_size < 1_000_000
    policy = policy_factory("attacker")(0)
    env_options = dict(meta["env"], max_time=4.0)
    shielded = make_env(shield=True, shield_options=meta["shield_options"], **env_options)
    bare = make_env(**env_options)
    worst, intervention = {}, []
    for name, env in (("shield", shielded), ("none", bare)):
        observations, _ = env.reset(seed=40_003)
        policy.reset()
        worst[name] = -np.inf
        while env.agents:
            observations, _, _, _, infos = env.step(policy.predict(observations, env))
            worst[name] = max(worst[name], *(i["h_max"] for i in infos.values()))
            if name == "shield":
                intervention += [i["shield_intervention"] for i in infos.values()]
    assert worst["shield"] <= 0.0 < worst["none"]
    assert np.mean(intervention) > 0.3
