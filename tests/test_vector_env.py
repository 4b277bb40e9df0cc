"""The batched env (``marine_env.vector_env``): every scenario equals the single env reset with its
seed, bit for bit, through autoresets; seeding; input validation; numerical trouble; its
throughput bench (``scripts.bench_vector``) runs."""

from __future__ import annotations

import importlib.util
import json
import pickle

import numpy as np
import pytest

import marine_env
from marine_env.rewards import TERMS
from scripts import bench_vector

KW = dict(n_agents=4, scenario="random", current="time_varying", gamma=0.3, noise="uniform",
          eps=0.1, max_cycles=120)
PER_AGENT = ("h_ij_max", "h_R", "h_phi", "h_c", "h_max", "V", "collision", "fov_violation",
             "nearest_distance", "goal_reached", "action_clipped")


def _same(batched, single, what: str) -> None:
    """Bit-identical: dtype, shape and bytes (so -0.0 != 0.0 and NaN == NaN of one pattern)."""
    batched, single = np.asarray(batched), np.asarray(single, dtype=np.asarray(batched).dtype)
    assert batched.shape == single.shape, f"{what}: shape {batched.shape} vs {single.shape}"
    assert batched.tobytes() == single.tobytes(), f"{what}:\n{batched}\nvs\n{single}"


def _stack(per_agent: dict, agents: list[str]) -> np.ndarray:
    return np.stack([per_agent[a] for a in agents])


def _compare_step(out, b: int, env, step: tuple, where: str) -> None:
    """Scenario ``b`` of the batched step ``out`` against the single env's ``step``; the
    single env is reset where its episode ended, as the batched one autoresets."""
    obs, rewards, terms, truncs, info = step
    agents = env.possible_agents
    _same(out.rewards[b], [rewards[a] for a in agents], f"{where} rewards")
    _same(out.terminations[b], [terms[a] for a in agents], f"{where} terminations")
    _same(out.truncations[b], [truncs[a] for a in agents], f"{where} truncations")
    for key in PER_AGENT:
        _same(out.infos[key][b], [info[a][key] for a in agents], f"{where} {key}")
    _same(out.infos["h_ij"][b], _stack({a: info[a]["h_ij"] for a in agents}, agents),
          f"{where} h_ij")
    _same(out.infos["goal_time"][b], [np.nan if info[a]["goal_time"] is None
                                      else info[a]["goal_time"] for a in agents],
          f"{where} goal_time")
    for name in TERMS:
        _same(out.infos["reward_terms"][name][b], [info[a]["reward_terms"][name]
                                                   for a in agents], f"{where} {name}")
    _same(out.infos["t"][b], info[agents[0]]["t"], f"{where} t")
    done = all(truncs.values())
    assert out.infos["_final"][b] == done, where
    if done:
        _same(out.infos["final_obs"][b], _stack(obs, agents), f"{where} final_obs")
        obs, _ = env.reset()
    _same(out.observations[b], _stack(obs, agents), f"{where} observations")


def _run_both(num_envs: int, steps: int, seed: int, **kwargs) -> int:
    """Step ``vector_env(num_envs, seed)`` and ``num_envs`` single envs reset with
    ``seed + b`` with the same random actions (some outside the box); returns the resets."""
    venv = marine_env.vector_env(num_envs, seed=seed, **kwargs)
    singles = [marine_env.parallel_env(**kwargs) for _ in range(num_envs)]
    obs, info = venv.reset()
    for b, env in enumerate(singles):
        first, first_info = env.reset(seed=seed + b)
        _same(obs[b], _stack(first, env.possible_agents), f"reset {b} observations")
        _same(info["V"][b], [first_info[a]["V"] for a in env.possible_agents], f"reset {b} V")
    rng = np.random.default_rng(seed)
    n, resets = singles[0].config.n_agents, 0
    for t in range(steps):
        actions = rng.uniform(-1.2, 1.2, (num_envs, n, 2)).astype(np.float32)
        out = venv.step(actions)
        resets += int(out.infos["_final"].sum())
        for b, env in enumerate(singles):
            step = env.step(dict(zip(env.agents, actions[b])))
            _compare_step(out, b, env, step, f"step {t} scenario {b}")
            _same(venv.states[b], env.state().reshape(n, 6), f"step {t} scenario {b} states")
            _same(venv.x_hat[b], env.x_hat, f"step {t} scenario {b} x_hat")
    return resets


def test_64_scenarios_equal_64_single_envs_bit_for_bit_for_200_steps():
    resets = _run_both(64, 200, seed=300, **KW)
    assert resets == 64  # every scenario ended its first episode at step 120


@pytest.mark.parametrize("current,noise,n_agents", [
    ("field", "weighted", 4), ("adversarial", "bias", 3), ("constant", "adversarial", 4),
    ("none", "none", 1), ("adversarial", "uniform", 16)])
def test_every_current_and_noise_model_is_equal_bit_for_bit(current, noise, n_agents):
    kwargs = dict(KW, n_agents=n_agents, current=current, noise=noise, gamma=0.5, eps=0.3,
                  max_cycles=25)
    assert _run_both(4, 60, seed=11, **kwargs) == 8


def test_episodes_of_different_lengths_autoreset_each_on_its_own_step():
    """The random scenario's T_bar (so its episode length) differs per seed: every scenario
    resets at its own step and goes on equal to the single env's next episode."""
    kwargs = dict(n_agents=3, scenario="random", dt=0.25)
    venv = marine_env.vector_env(3, seed=40, **kwargs)
    venv.reset()
    assert len(set(venv._rows.steps_total)) > 1
    longest = int(max(venv._rows.steps_total))
    assert _run_both(3, longest + 2, seed=40, **kwargs) == 3


def test_the_tree_neighbour_search_at_large_n_is_equal():
    kwargs = dict(n_agents=64, scenario="random", noise="uniform", eps=0.2, max_cycles=3)
    assert _run_both(2, 4, seed=5, **kwargs) == 2


# -- seeding ----------------------------------------------------------------------------------
def test_seeds_int_list_and_none():
    first = marine_env.vector_env(3, seed=8, **KW).reset()[0]
    listed = marine_env.vector_env(3, seed=[8, 9, 10], **KW).reset()[0]
    np.testing.assert_array_equal(first, listed)
    venv = marine_env.vector_env(3, **KW)
    np.testing.assert_array_equal(venv.reset(seed=8)[0], first)
    again = venv.reset()[0]  # the next episode of each stream
    assert not np.array_equal(again, first)
    unseeded = marine_env.vector_env(3, **KW).reset()[0]
    assert len({unseeded[b].tobytes() for b in range(3)}) == 3


@pytest.mark.parametrize("seed,match", [([1, 2], "expected 3 seeds"), (-1, "-1 is not an int"),
                                        ("a", "'a' is not"), ([1, 2.5, 3], "2.5 is not"),
                                        (True, "True is not")])
def test_a_bad_seed_is_an_error_naming_it(seed, match):
    with pytest.raises(ValueError, match=match):
        marine_env.vector_env(3, seed=seed, **KW)
    with pytest.raises(ValueError, match=match):
        marine_env.vector_env(3, **KW).reset(seed=seed)


# -- validation -------------------------------------------------------------------------------
def test_bad_actions_are_errors_naming_the_value_and_change_nothing():
    venv = marine_env.vector_env(2, seed=0, **KW)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 4, 2)))
    venv.reset()
    states = venv.states
    with pytest.raises(ValueError, match=r"shape \(4, 2\), expected \(2, 4, 2\)"):
        venv.step(np.zeros((4, 2)))
    bad = np.zeros((2, 4, 2))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1, 3\] = \[nan, 0.0\]"):
        venv.step(bad)
    with pytest.raises(TypeError, match="dtype bool"):
        venv.step(np.zeros((2, 4, 2), dtype=bool))
    with pytest.raises(TypeError, match="dtype <U1"):
        venv.step(np.full((2, 4, 2), "a"))
    np.testing.assert_array_equal(venv.states, states)
    out = venv.step(np.full((2, 4, 2), 3.0))  # clipped, counted
    np.testing.assert_array_equal(out.infos["action_clipped"], 2)


@pytest.mark.parametrize("kwargs,match", [(dict(num_envs=0), "num_envs=0"),
                                          (dict(num_envs=2.0), "num_envs=2.0"),
                                          (dict(num_envs=2, render_mode="human"), "render")])
def test_bad_arguments_are_errors_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        marine_env.vector_env(**kwargs)


def test_spaces_follow_gymnasium_vector_api():
    venv = marine_env.vector_env(5, seed=0, **KW)
    single = marine_env.parallel_env(**KW)
    assert venv.single_action_space == single.action_space("vessel_0")
    assert venv.single_observation_space == single.observation_space("vessel_0")
    assert venv.action_space.shape == (5, 4, 2)
    obs, _ = venv.reset()
    assert venv.observation_space.contains(obs)
    assert venv.metadata["autoreset_mode"].value == "SameStep"


def test_a_scenario_leaving_the_finite_numbers_is_an_error_naming_it_state_untouched():
    kwargs = dict(vessel=marine_env.VesselParams(tau_u_max=1e12), max_time=1.0)
    venv = marine_env.vector_env(3, seed=2, **kwargs)
    venv.reset()
    states, x_hat = venv.states, venv.x_hat
    push = np.zeros((3, 4, 2))
    push[1, :, 0] = 1.0
    with pytest.raises(marine_env.NonFiniteStateError, match="scenario 1: .*vessel_0") as err:
        venv.step(push)
    assert err.value.agents == [f"vessel_{i}" for i in range(4)]
    np.testing.assert_array_equal(venv.states, states)
    np.testing.assert_array_equal(venv.x_hat, x_hat)
    np.testing.assert_array_equal(venv.time, 0.0)
    out = venv.step(np.zeros((3, 4, 2)))
    single = marine_env.parallel_env(**kwargs)
    single.reset(seed=3)
    obs, *_ = single.step({a: np.zeros(2) for a in single.agents})
    _same(out.observations[1], _stack(obs, single.possible_agents), "after the error")


def test_the_bench_script_runs_and_writes_its_json(tmp_path):
    argv = ["--out", str(tmp_path), "--quick", "--no-progress", "--num-envs", "2",
            "--rounds", "1", "--steps", "5", "--warmup", "2"]
    assert bench_vector.main(argv) == 0
    result = json.loads((tmp_path / "bench_vector.json").read_text())
    vmas = {("vmas", 2)} if importlib.util.find_spec("vmas") is not None else set()
    assert {(r["kind"], r["num_envs"]) for r in result["results"]} == {
        ("vector", 2), ("loop", 2), ("vector+shield", 2), ("loop+shield", 2)} | vmas
    assert all(r["vector_over_loop"] > 0 for r in result["ratios"])
    assert {r["shielded"] for r in result["ratios"]} == {False, True}


def test_a_pickled_vector_env_continues_bit_for_bit():
    kw = dict(n_agents=3, scenario="random", current="time_varying", gamma=0.3, noise="uniform",
              eps=0.1, max_cycles=40)
    venv = marine_env.vector_env(4, seed=7, **kw)
    venv.reset()
    actions = np.random.default_rng(4).uniform(-1, 1, (90, 4, 3, 2))
    for t in range(30):
        venv.step(actions[t])
    twin = pickle.loads(pickle.dumps(venv))
    for t in range(30, 90):  # across an autoreset
        step, other = venv.step(actions[t]), twin.step(actions[t])
        np.testing.assert_array_equal(step.observations, other.observations)
        np.testing.assert_array_equal(venv.states, twin.states)
