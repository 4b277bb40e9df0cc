"""The env's info against independent computations (barriers over every sub-step, CLF, rewards),
the bound with a current, reset info and spaces, the observation layout, collisions."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.disturbances import CURRENTS
from marine_env.safety import BarrierLayout, barrier_values
from marine_env.vessel import DEFAULT_VESSEL, rk4_step

INFO_KEYS = {"h_ij", "h_ij_max", "h_R", "h_phi", "h_c", "h_max", "V", "collision", "fov_violation",
             "nearest_distance", "goal_reached", "goal_time", "action_clipped", "reward_terms",
             "t"}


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
