"""The ParallelEnv: determinism, input validation, clipping, episode bookkeeping, config
validation, numerical trouble (info and observations: tests/test_env_info.py; at scale:
tests/test_env_scale.py; rendering: tests/test_render.py)."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env import EnvConfig, RewardConfig
from marine_env.disturbances import CURRENTS, NOISES


def _assert_identical(a, b, path="") -> None:
    """Bit-identical nested comparison (dicts, arrays, floats, bools, None)."""
    assert type(a) is type(b), f"{path}: {type(a)} vs {type(b)}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_identical(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{path}[{k}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b, equal_nan=True), path
    elif isinstance(a, float):
        assert a == b or (a != a and b != b), f"{path}: {a!r} vs {b!r}"
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


def _zero_actions(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


# -- determinism ------------------------------------------------------------------------------
DETERMINISM_CASES = ([("paper", c, "uniform") for c in CURRENTS]
                     + [("random", "adversarial", nz) for nz in NOISES])


@pytest.mark.parametrize("scenario,current,noise", DETERMINISM_CASES)
def test_same_seed_same_actions_bit_identical(scenario, current, noise):
    kwargs = dict(scenario=scenario, current=current, noise=noise, gamma=0.5, eps=0.5,
                  max_time=12.0)  # 240 steps
    envs = [marine_env.parallel_env(**kwargs) for _ in range(2)]
    resets = [env.reset(seed=7) for env in envs]
    _assert_identical(resets[0], resets[1], "reset")
    act_rngs = [np.random.default_rng(99), np.random.default_rng(99)]
    steps = 0
    while envs[0].agents:
        outs = []
        for env, rng in zip(envs, act_rngs, strict=True):
            actions = {a: rng.uniform(-1.2, 1.2, 2).astype(np.float32) for a in env.agents}
            outs.append(env.step(actions))
        _assert_identical(outs[0], outs[1], f"step {steps}")
        assert np.array_equal(envs[0].state(), envs[1].state())
        assert np.array_equal(envs[0].x_hat, envs[1].x_hat)
        steps += 1
    assert steps >= 200 and not envs[1].agents


def test_reset_with_seed_replays_and_other_seed_differs():
    env = marine_env.parallel_env(scenario="random", current="field", noise="uniform",
                                  gamma=0.5, eps=0.5, max_time=2.0)

    def episode(seed):
        out = [env.reset(seed=seed)]
        rng = np.random.default_rng(1)
        while env.agents:
            out.append(env.step({a: rng.uniform(-1, 1, 2) for a in env.agents}))
        return out, env.state()

    first, s1 = episode(3)
    again, s2 = episode(3)
    _assert_identical(first, again)
    assert np.array_equal(s1, s2)
    _, s3 = episode(4)
    assert not np.array_equal(s1, s3)


# -- bad input --------------------------------------------------------------------------------
def _bad_cases():
    z = np.zeros(2, dtype=np.float32)
    base = {f"vessel_{i}": z for i in range(4)}
    return {
        "shape3": ({**base, "vessel_1": np.zeros(3)}, ["vessel_1", "shape"]),
        "shape12": ({**base, "vessel_1": np.zeros((1, 2))}, ["vessel_1", "shape"]),
        "scalar": ({**base, "vessel_2": 0.5}, ["vessel_2", "shape"]),
        "string": ({**base, "vessel_2": "abc"}, ["vessel_2", "string"]),
        "string_list": ({**base, "vessel_2": ["0.5", "0.1"]}, ["vessel_2", "string"]),
        "bytes_list": ({**base, "vessel_1": [b"1", b"0"]}, ["vessel_1", "bytes"]),
        "bool_array": ({**base, "vessel_0": np.array([True, False])}, ["vessel_0", "bool"]),
        "bool_in_list": ({**base, "vessel_3": [True, 0.5]}, ["vessel_3", "bool"]),
        "complex": ({**base, "vessel_1": np.array([0.5 + 1j, 0.0])}, ["vessel_1", "complex"]),
        "complex_list": ({**base, "vessel_1": [0.5 + 1j, 0.0]}, ["vessel_1", "complex"]),
        "datetime": ({**base, "vessel_2": np.array([1, 2], dtype="datetime64[s]")},
                     ["vessel_2", "datetime64"]),
        "timedelta": ({**base, "vessel_2": np.array([10**12, 0], dtype="timedelta64[s]")},
                      ["vessel_2", "timedelta64"]),
        "huge_int": ({**base, "vessel_0": [10**400, 0]}, ["vessel_0", "too large"]),
        "none": ({**base, "vessel_3": None}, ["vessel_3", "None"]),
        "object": ({**base, "vessel_3": object()}, ["vessel_3", "object"]),
        "object_array": ({**base, "vessel_0": np.array([object(), object()])},
                         ["vessel_0", "object"]),
        "nan": ({**base, "vessel_3": np.array([np.nan, 0.0])}, ["vessel_3", "NaN"]),
        "inf": ({**base, "vessel_0": np.array([0.0, -np.inf])}, ["vessel_0", "inf"]),
        "missing": ({k: v for k, v in base.items() if k != "vessel_2"},
                    ["vessel_2", "missing"]),
        "unknown": ({**base, "boat_7": z}, ["boat_7", "unknown"]),
        "not_a_dict": ([z] * 4, ["dict"]),
    }


@pytest.mark.parametrize("case", list(_bad_cases()))
def test_bad_actions_rejected_env_unchanged(case):
    actions, words = _bad_cases()[case]
    kwargs = dict(noise="uniform", eps=0.3, current="time_varying", gamma=0.4, max_time=2.0)
    env, ref = marine_env.parallel_env(**kwargs), marine_env.parallel_env(**kwargs)
    env.reset(seed=5)
    ref.reset(seed=5)
    env.step(_zero_actions(env))
    ref.step(_zero_actions(ref))
    state, x_hat, agents = env.state(), env.x_hat, list(env.agents)
    for _ in range(2):  # rejected twice in a row
        with pytest.raises((ValueError, TypeError)) as err:
            env.step(actions)
        for word in words:
            assert word in str(err.value), (word, str(err.value))
        assert np.array_equal(env.state(), state)
        assert np.array_equal(env.x_hat, x_hat)
        assert env.agents == agents
    # the next valid step works and is the one a never-disturbed env takes (time, RNG untouched)
    good = {a: np.array([0.7, -0.3], dtype=np.float32) for a in env.agents}
    _assert_identical(env.step(good), ref.step(good))
    assert np.array_equal(env.state(), ref.state())


def test_out_of_range_actions_clipped_and_counted():
    env, ref = marine_env.parallel_env(max_time=2.0), marine_env.parallel_env(max_time=2.0)
    env.reset(seed=0)
    ref.reset(seed=0)
    actions = {"vessel_0": np.array([2.0, -3.0]), "vessel_1": np.array([0.5, 1.5]),
               "vessel_2": np.array([-1.0, 1.0]), "vessel_3": np.array([0.2, -0.2])}
    clipped = {a: np.clip(v, -1, 1) for a, v in actions.items()}
    _, rew, _, _, info = env.step(actions)
    _, rew_ref, _, _, info_ref = ref.step(clipped)
    assert [info[a]["action_clipped"] for a in env.agents] == [2, 1, 0, 0]
    assert [info_ref[a]["action_clipped"] for a in ref.agents] == [0, 0, 0, 0]
    assert np.array_equal(env.state(), ref.state())  # the clipped action is what is applied
    assert rew == rew_ref


def test_step_before_reset_and_after_end_raise():
    env = marine_env.parallel_env(max_time=0.2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(2) for a in env.possible_agents})
    with pytest.raises(RuntimeError):
        env.state()
    env.reset(seed=0)
    n_steps = 0
    while env.agents:
        _, _, term, trunc, _ = env.step(_zero_actions(env))
        n_steps += 1
    assert n_steps == round(0.2 / env.dt)
    assert all(trunc.values()) and not any(term.values())
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(2) for a in env.possible_agents})
    env.reset(seed=0)  # and reset revives it
    env.step(_zero_actions(env))


# -- configuration ----------------------------------------------------------------------------
@pytest.mark.parametrize("name,value", [
    ("dt", -1.0), ("dt", 0.0), ("dt", np.inf), ("substeps", 0), ("substeps", 1.5),
    ("substeps", True), ("scenario", "nope"), ("gamma", np.nan), ("gamma", -0.1),
    ("eps", -1.0), ("eps", "0.1"), ("n_agents", 0), ("n_agents", 2.0), ("current", "storm"),
    ("noise", "gauss"), ("render_mode", "ansi"), ("max_time", 0.0), ("t_bar", -5.0),
    ("vessel", "yacht"), ("n_neighbors", -1), ("h_bar_gain", 0.0), ("reward", {"arrival": 1}),
])
def test_env_config_rejects_bad_values(name, value):
    with pytest.raises(ValueError, match=name):
        EnvConfig(**{name: value})
    with pytest.raises(ValueError, match=name):
        marine_env.parallel_env(**{name: value})


@pytest.mark.parametrize("name", ["progress", "arrival", "violation", "effort"])
def test_reward_config_rejects_negative(name):
    with pytest.raises(ValueError, match=f"reward.{name}"):
        RewardConfig(**{name: -1.0})


@pytest.mark.parametrize("name,value", [
    ("dt", True), ("gamma", np.True_), ("n_agents", True), ("n_agents", np.float64(4.0)),
    ("substeps", np.bool_(True)), ("scenario", ["paper"]), ("current", None),
    ("vessel", ["default"]), ("max_cycles", 1.0), ("eps", 1 + 0j),
])
def test_env_config_rejects_bools_and_non_numbers(name, value):
    with pytest.raises(ValueError, match=name):
        EnvConfig(**{name: value})


def test_env_config_accepts_numpy_scalars_as_python_numbers():
    cfg = EnvConfig(n_agents=np.int64(4), dt=np.float32(0.05), substeps=np.int32(2),
                    gamma=np.float64(0.3), eps=np.float16(0.0), max_time=np.int64(2),
                    n_neighbors=np.uint8(3), scenario=np.str_("paper"),
                    reward=RewardConfig(arrival=np.float32(5.0), effort=np.int64(0)))
    assert type(cfg.n_agents) is int and type(cfg.substeps) is int and type(cfg.dt) is float
    assert type(cfg.max_time) is float and type(cfg.reward.arrival) is float
    assert type(cfg.scenario) is str
    assert cfg.dt == float(np.float32(0.05))
    env = marine_env.parallel_env(config=cfg)
    env.reset(seed=np.int64(4))
    ref = marine_env.parallel_env(config=cfg)
    ref.reset(seed=4)
    assert np.array_equal(env.state(), ref.state()) and np.array_equal(env.x_hat, ref.x_hat)
    env.step(_zero_actions(env))


def test_constructor_and_reset_arguments_checked():
    with pytest.raises(TypeError, match="config"):
        marine_env.parallel_env(config="x")
    with pytest.raises(TypeError, match="either config or keyword"):
        marine_env.parallel_env(config=EnvConfig(), dt=0.1)
    env = marine_env.parallel_env(max_time=1.0)
    for seed, error in (("a", TypeError), (1.5, TypeError), (True, TypeError), (-1, ValueError)):
        with pytest.raises(error, match="seed"):
            env.reset(seed=seed)
    with pytest.raises(TypeError, match="options"):
        env.reset(seed=0, options=[1])


# -- numerical trouble ------------------------------------------------------------------------
@pytest.mark.parametrize("params", [dict(tau_u_max=1e12), dict(m11=1e-12)])
def test_integration_leaving_finite_numbers_is_an_error_state_untouched(params):
    """An unstable parameter set gives NaN/inf after one step; the env must say so, naming the
    agents and the parameters, and keep its state: a later stable step is the one a fresh env
    takes."""
    vessel = marine_env.VesselParams(**params)
    env, ref = (marine_env.parallel_env(vessel=vessel, max_time=1.0) for _ in range(2))
    env.reset(seed=2)
    ref.reset(seed=2)
    state, x_hat = env.state(), env.x_hat
    push = {a: np.array([1.0, 0.0]) for a in env.agents}
    for _ in range(2):
        with pytest.raises(FloatingPointError) as err:
            env.step(push)
        assert isinstance(err.value, marine_env.NonFiniteStateError)
        message = str(err.value)
        assert "vessel_0" in message and "VesselParams(" in message
        assert err.value.agents == env.agents
        for name, value in params.items():
            assert f"{name}={value!r}" in message
        assert np.array_equal(env.state(), state) and np.array_equal(env.x_hat, x_hat)
        assert env.time == 0.0
    _assert_identical(env.step(_zero_actions(env)), ref.step(_zero_actions(ref)))


def test_torch_tensors_are_read_as_numbers():
    torch = pytest.importorskip("torch")  # the rl extra
    env, ref = marine_env.parallel_env(max_time=1.0), marine_env.parallel_env(max_time=1.0)
    env.reset(seed=1)
    ref.reset(seed=1)
    values = np.array([[0.3, -0.2], [1.5, 0.1], [-0.7, 0.0], [0.25, 0.5]])
    tensors = {a: torch.tensor(v, requires_grad=True) for a, v in zip(env.agents, values)}
    tensors["vessel_2"] = torch.tensor([-7, 0])  # int tensor: clipped like the int array
    arrays = {a: v for a, v in zip(ref.agents, values)}
    arrays["vessel_2"] = np.array([-7, 0])
    _assert_identical(env.step(tensors), ref.step(arrays))
    with pytest.raises(TypeError, match="vessel_1.*complex"):
        env.step({**tensors, "vessel_1": torch.tensor([0.5 + 1j, 0.0])})


def test_torch_is_not_imported_by_the_env():
    import subprocess
    import sys

    code = ("import sys, numpy as np, marine_env\n"
            "env = marine_env.parallel_env(max_time=0.2); env.reset(seed=0)\n"
            "env.step({a: [0.1, 0.2] for a in env.agents})\n"
            "try:\n    env.step({a: 'x' for a in env.agents})\nexcept TypeError:\n    pass\n"
            "assert 'torch' not in sys.modules, 'torch imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
