"""The ParallelEnv: determinism, input validation, clipping, episode bookkeeping, config
validation, numerical trouble, info against independent computations, observations, collisions
(rendering: tests/test_render.py)."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env import EnvConfig, RewardConfig
from marine_env.disturbances import CURRENTS, NOISES
from marine_env.safety import BarrierLayout, barrier_values
from marine_env.vessel import DEFAULT_VESSEL, rk4_step

INFO_KEYS = {"h_ij", "h_ij_max", "h_R", "h_phi", "h_c", "h_max", "V", "collision", "fov_violation",
             "nearest_distance", "goal_reached", "goal_time", "action_clipped", "reward_terms",
             "t"}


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


# -- info, observations, state ----------------------------------------------------------------
def _substep_states(states, tau, dt, substeps):
    """Independent numpy RK4 (vessel.rk4_step) of a step without current, every sub-step."""
    out, s, h = [], states, dt / substeps

    def no_current(_t, x):
        return np.zeros((x.shape[0], 2))

    for k in range(substeps):
        s = rk4_step(s, tau, no_current, k * h, h, DEFAULT_VESSEL)
        out.append(s)
    return out


def _agent_barriers(values, layout, i):
    """(h_ij over the other agents in agent order, h_R, h_phi, h_c) of agent i from stacked
    values."""
    n = layout.n_agents
    pair_index = {tuple(p): k for k, p in enumerate(layout.pairs.tolist())}
    h_ij = [values[pair_index[(min(i, j), max(i, j))]] for j in range(n) if j != i]
    return (np.array(h_ij), values[layout.n_pairs + i], values[layout.n_pairs + n + i],
            values[layout.n_pairs + 2 * n + i])


def _clf(states, spec):
    """The docstring formula of the goal CLF, in numpy."""
    d = spec.goals - states[:, :2]
    psi, u, v, r = states[:, 2], states[:, 3], states[:, 4], states[:, 5]
    rho2 = (d**2).sum(axis=1)
    bx = d[:, 0] * np.cos(psi) + d[:, 1] * np.sin(psi)
    by = -d[:, 0] * np.sin(psi) + d[:, 1] * np.cos(psi)
    e = (np.arctan2(d[:, 1], d[:, 0]) - psi + np.pi) % (2 * np.pi) - np.pi
    s = rho2 / (rho2 + spec.goal_blend_radius**2)
    return 0.5 * (rho2 + s * e**2 + (u - spec.c1 * bx) ** 2 + (v - spec.c1 * by) ** 2
                  + (r - spec.c2 * s * e) ** 2)


def test_info_matches_independent_barriers_without_current():
    n, dt, substeps = 4, 0.1, 4
    env = marine_env.parallel_env(scenario="circle", n_agents=n, dt=dt, substeps=substeps,
                                  max_time=8.0)
    env.reset(seed=0)
    spec, layout = env.unwrapped.scenario.safety, BarrierLayout(n)
    reward_cfg = env.unwrapped.config.reward
    rng = np.random.default_rng(0)
    dist_prev = np.linalg.norm(env.state().reshape(n, 6)[:, :2] - spec.goals, axis=1)
    saw_violation = False
    while env.agents:
        before = env.state().reshape(n, 6)
        actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        if env.unwrapped.time < 1.0:  # turn hard early so that h_phi goes positive
            actions = {a: np.array([0.3, 1.0]) for a in env.agents}
        joint = np.array([actions[a] for a in env.agents])
        subs = _substep_states(before, joint * DEFAULT_VESSEL.tau_max, dt, substeps)
        t_expected = env.unwrapped.time + dt
        _, rewards, _, _, infos = env.step(actions)
        end = env.state().reshape(n, 6)
        np.testing.assert_allclose(end, subs[-1], rtol=1e-12, atol=1e-12)
        values = np.stack([barrier_values(s, spec, layout) for s in subs])
        worst, at_end = values.max(axis=0), values[-1]
        min_gap = np.stack([np.linalg.norm(s[:, None, :2] - s[None, :, :2], axis=-1)
                            + np.diag(np.full(n, np.inf)) for s in subs]).min(axis=(0, 2))
        dist = np.linalg.norm(end[:, :2] - spec.goals, axis=1)
        v_end = _clf(end, spec)
        for i, agent in enumerate(env.possible_agents):
            info = infos[agent]
            assert set(info) == INFO_KEYS
            h_ij, h_r, h_phi, h_c = _agent_barriers(worst, layout, i)
            e_ij, e_r, e_phi, e_c = _agent_barriers(at_end, layout, i)
            assert isinstance(info["h_ij"], np.ndarray) and info["h_ij"].shape == (n - 1,)
            np.testing.assert_allclose(info["h_ij"], h_ij, rtol=1e-9, atol=1e-9)
            assert info["h_R"] == pytest.approx(h_r, rel=1e-9, abs=1e-9)
            assert info["h_phi"] == pytest.approx(h_phi, rel=1e-9, abs=1e-9)
            assert np.all(info["h_ij"] >= e_ij - 1e-9)
            assert info["h_R"] >= e_r - 1e-9 and info["h_phi"] >= e_phi - 1e-9
            assert info["h_c"] == pytest.approx(h_c, rel=1e-9, abs=1e-9) and h_c >= e_c - 1e-9
            assert info["h_ij_max"] == pytest.approx(h_ij.max(), abs=1e-9)
            assert info["h_max"] == pytest.approx(max(h_ij.max(), h_r, h_phi, h_c), abs=1e-9)
            assert info["collision"] == bool(h_ij.max() > 0)
            assert info["fov_violation"] == bool(max(h_r, h_phi, h_c) > 0)
            saw_violation |= info["fov_violation"]
            assert info["nearest_distance"] == pytest.approx(min_gap[i], rel=1e-9)
            assert info["V"] == pytest.approx(v_end[i], rel=1e-9, abs=1e-9)
            assert info["t"] == pytest.approx(t_expected, abs=1e-12)
            assert info["goal_reached"] == (info["goal_time"] is not None)
            assert isinstance(info["action_clipped"], int)
            terms = info["reward_terms"]
            a_i = joint[i]
            assert terms["progress"] == pytest.approx(reward_cfg.progress
                                                      * (dist_prev[i] - dist[i]), abs=1e-12)
            assert terms["effort"] == pytest.approx(-reward_cfg.effort * a_i @ a_i, abs=1e-12)
            assert terms["violation"] == (-reward_cfg.violation if info["h_max"] > 0 else 0.0)
            total = terms["progress"] + terms["arrival"] + terms["violation"] + terms["effort"]
            assert terms["total"] == pytest.approx(total, abs=1e-12)
            assert rewards[agent] == pytest.approx(total, abs=1e-12)
        dist_prev = dist
    assert saw_violation  # the check above covered the positive side as well


@pytest.mark.parametrize("current", CURRENTS)
def test_info_barriers_bound_end_state_with_current(current):
    n = 4
    env = marine_env.parallel_env(current=current, gamma=0.8, noise="uniform", eps=0.3,
                                  max_time=3.0)
    env.reset(seed=2)
    spec, layout = env.unwrapped.scenario.safety, BarrierLayout(n)
    rng = np.random.default_rng(3)
    while env.agents:
        _, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        states = env.state().reshape(n, 6)
        end = barrier_values(states, spec, layout)  # true state, not x_hat
        # within a step every vehicle moves less than delta = dt * (3 m/s: above top speed plus
        # gamma), so a max over sub-steps of |p|^2-type barriers stays within 2 D delta + delta^2
        delta = env.unwrapped.dt * 3.0
        for i, agent in enumerate(env.possible_agents):
            e_ij, e_r, e_phi, _ = _agent_barriers(end, layout, i)
            info = infos[agent]
            assert np.all(info["h_ij"] >= e_ij - 1e-12)
            assert info["h_R"] >= e_r - 1e-12 and info["h_phi"] >= e_phi - 1e-12
            gaps = np.linalg.norm(np.delete(states[:, :2], i, axis=0) - states[i, :2], axis=1)
            assert np.all(info["h_ij"] - e_ij <= 2 * gaps * (2 * delta) + (2 * delta) ** 2)
            rho = np.linalg.norm(states[i, :2] - spec.poi[i])
            assert info["h_R"] - e_r <= 2 * rho * delta + delta**2


def test_reset_info_and_spaces():
    env = marine_env.parallel_env(n_neighbors=2, max_time=1.0)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents)
    for agent in env.agents:
        assert infos[agent]["goal_reached"] is False
        assert isinstance(infos[agent]["V"], float)
    state = env.state()
    assert state.shape == (4 * 6,) and state.dtype == np.float64
    state[:] = 1e9  # a copy
    assert env.state()[0] != 1e9
    rng = np.random.default_rng(0)
    while env.agents:
        for agent, o in obs.items():
            assert o.dtype == np.float32
            assert o.shape == env.observation_space(agent).shape == (10 + 4 * 2,)
            assert env.observation_space(agent).contains(o)
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        assert env.state().shape == (24,) and env.state().dtype == np.float64
    for agent in env.possible_agents:
        space = env.action_space(agent)
        assert space.shape == (2,) and space.dtype == np.float32
        assert np.all(space.low == -1) and np.all(space.high == 1)


def test_observation_layout_from_estimate():
    n, k = 4, 3
    env = marine_env.parallel_env(noise="uniform", eps=0.4, n_neighbors=k, max_time=2.0)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    x = env.unwrapped.x_hat
    sc = env.unwrapped.scenario
    for i, agent in enumerate(env.agents):
        o = obs[agent].astype(np.float64)
        c, s = np.cos(x[i, 2]), np.sin(x[i, 2])
        rot = np.array([[c, s], [-s, c]])  # world -> body
        np.testing.assert_allclose(o[0:2], rot @ (sc.goals[i] - x[i, :2]), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(o[2:4], [s, c], atol=1e-6)
        np.testing.assert_allclose(o[4:7], x[i, 3:6], rtol=1e-5, atol=1e-6)
        d = sc.poi[i] - x[i, :2]
        bearing = (np.arctan2(d[1], d[0]) - x[i, 2] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(o[7:9], [np.linalg.norm(d), bearing], rtol=1e-5, atol=1e-5)
        others = sorted((j for j in range(n) if j != i),
                        key=lambda j: np.linalg.norm(x[j, :2] - x[i, :2]))
        for m, j in enumerate(others[:k]):
            vel = [np.array([[np.cos(x[q, 2]), -np.sin(x[q, 2])],
                             [np.sin(x[q, 2]), np.cos(x[q, 2])]]) @ x[q, 3:5] for q in (i, j)]
            np.testing.assert_allclose(o[9 + 4 * m:11 + 4 * m], rot @ (x[j, :2] - x[i, :2]),
                                       rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(o[11 + 4 * m:13 + 4 * m], rot @ (vel[1] - vel[0]),
                                       rtol=1e-5, atol=1e-5)
        assert o[-1] == pytest.approx((sc.t_bar - env.unwrapped.time) / sc.t_bar, abs=1e-6)


# -- collision --------------------------------------------------------------------------------
def test_head_on_full_surge_collides():
    env = marine_env.parallel_env(scenario="head_on", n_agents=2, max_time=10.0)
    env.reset(seed=0)
    d_s = env.unwrapped.scenario.safety_distance
    full = {a: np.array([1.0, 0.0]) for a in env.agents}
    collided = False
    while env.agents:
        _, rewards, _, _, infos = env.step(full)
        s = env.state().reshape(2, 6)
        gap = np.linalg.norm(s[0, :2] - s[1, :2])
        for agent in env.possible_agents:
            info = infos[agent]
            if gap < d_s:  # the true end state alone is already a collision
                assert info["collision"]
            if info["collision"]:
                collided = True
                assert info["nearest_distance"] < d_s
                assert info["reward_terms"]["violation"] < 0
                assert rewards[agent] <= info["reward_terms"]["violation"] + 1.0
            else:
                assert info["reward_terms"]["violation"] == 0.0 or info["fov_violation"]
    assert collided
