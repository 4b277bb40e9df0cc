"""The env at scale: the reach bound and the limited pair lists (``marine_env.reach``) against
brute force, the limited true-state report against the full one on random dense states, the
budget check and its fallback, the O(N log N) critical direction, start margin and observation
neighbours against full evaluations, the large scenarios."""

from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest

import marine_env
from marine_env import observations as obs_module
from marine_env import reach
from marine_env.disturbances import CURRENTS, CriticalDirection
from marine_env.physics import (
    CURRENT_IDS,
    current_velocity,
    current_velocity_near,
    integrate_step_near,
    pack_vessel,
)
from marine_env.safety import BarrierLayout, barrier_geometry, barrier_values, first_level_barrier
from marine_env.scenarios import SCENARIOS
from marine_env.vessel import DEFAULT_VESSEL


def _dense_states(rng, n, spacing=1.6, speed=1.4):
    """N vessels in a square with about ``spacing`` m between neighbours (many pairs within d_s
    = 1 m), random headings and body speeds up to ``speed``."""
    side = spacing * np.sqrt(n)
    states = np.zeros((n, 6))
    states[:, :2] = rng.uniform(-side / 2, side / 2, (n, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, n)
    states[:, 3] = rng.uniform(-0.3, speed, n)
    states[:, 4] = rng.uniform(-0.3, 0.3, n)
    states[:, 5] = rng.uniform(-1.0, 1.0, n)
    if n > 3:  # an isolated vessel and a coincident pair: the edge cases of the lists
        states[0, :2] = side * 3.0
        states[2, :2] = states[1, :2]
    return states


def _brute_lists(positions, budget, d_s):
    """Every pair within r_i of either agent (reach docstring), by all pairwise distances."""
    n = len(positions)
    dist = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    masked = np.where(dist > reach.COINCIDENT, dist, np.inf)
    nearest = masked.argmin(axis=1)
    d0 = np.where(np.isfinite(masked.min(axis=1)), masked.min(axis=1), 0.0)
    rho_max = budget.max()
    radius = np.maximum(d0 + 2 * budget + budget[nearest] + rho_max, d_s + budget + rho_max)
    i, j = np.triu_indices(n, k=1)
    keep = dist[i, j] <= np.maximum(radius[i], radius[j]) + 1e-9
    return np.stack([i[keep], j[keep]], axis=1)


@pytest.mark.parametrize("seed", range(6))
def test_report_pairs_equal_brute_force(seed):
    rng = np.random.default_rng(seed)
    for n in (2, 3, 17, 90):
        states = _dense_states(rng, n, spacing=rng.uniform(0.8, 4.0))
        budget = reach.displacement_budget(states, DEFAULT_VESSEL, 0.5, 0.05)
        lists = reach.report_pairs(states[:, :2], budget, 1.0)
        expected = _brute_lists(states[:, :2], budget, 1.0)
        assert np.array_equal(lists.pairs, expected)
        for a in range(n):  # the CSR rows are each agent's partners, ascending
            partners = np.sort(np.concatenate([expected[expected[:, 0] == a, 1],
                                               expected[expected[:, 1] == a, 0]]))
            assert np.array_equal(lists.idx[lists.ptr[a]:lists.ptr[a + 1]], partners)


def _budget_flags(states, tau, gamma, dt, substeps, model="constant"):
    """The kernel's check (every RK4 stage and sub-step within budget) for the reach budget and
    for a tenth of it."""
    n = len(states)
    lists = reach.full_pairs(n)
    budget = reach.displacement_budget(states, DEFAULT_VESSEL, gamma, dt)
    flags = []
    for scale in (1.0, 0.1):
        worst = np.full(len(lists.pairs) + 3 * n, -np.inf)
        geo = np.concatenate([[1.0, 22.0, np.pi / 3, 2.0], np.zeros(2 * n)])
        _, ok = integrate_step_near(states, tau, pack_vessel(DEFAULT_VESSEL), CURRENT_IDS[model],
                                    gamma, 0.3, np.zeros(2), geo, lists.pairs, lists.ptr,
                                    lists.idx, scale * budget, 0.0, dt, substeps, worst)
        flags.append(ok)
    return flags


def test_reach_budget_holds_and_its_check_can_fail():
    rng = np.random.default_rng(11)
    for trial in range(200):
        n = 8
        states = _dense_states(rng, n, speed=2.0)  # beyond the top speed (1.4 m/s) too
        tau = rng.choice([-1.0, 1.0], size=(n, 2)) * DEFAULT_VESSEL.tau_max
        gamma = rng.uniform(0.0, 1.0)
        dt = rng.choice([0.05, 0.1, 0.2])
        within, tenth = _budget_flags(states, tau, gamma, dt, int(rng.integers(1, 5)))
        assert within, trial
        assert not tenth, trial  # the check is not vacuous: a tenth of the budget is exceeded


def _place(env, states):
    """Put the env at ``states`` (true state, estimate, goal distances) mid-episode."""
    base = env.unwrapped
    base._states = states.copy()
    base._dist = base._goal_distance(base._states)
    base._observe()


def _scenario_env(n, current, limit, seed):
    env = marine_env.parallel_env(n_agents=n, scenario="random", current=current, gamma=0.5,
                                  max_time=50.0)
    env.reset(seed=seed)
    env.unwrapped.limit_pairs = limit
    return env


@pytest.mark.parametrize("current", ["none", "adversarial", "field"])
def test_limited_report_equals_full_report_on_dense_states(current):
    rng = np.random.default_rng(CURRENTS.index(current))
    checked_collision = checked_unlisted = False
    for trial in range(12):
        n = int(rng.integers(24, 80))
        envs = [_scenario_env(n, current, limit, seed=100 + trial) for limit in (False, True)]
        states = _dense_states(rng, n, spacing=rng.uniform(1.0, 3.0))
        for env in envs:
            _place(env, states)
        for _ in range(3):
            actions = {a: rng.uniform(-1, 1, 2) for a in envs[0].agents}
            (o_f, r_f, _, _, i_f), (o_l, r_l, _, _, i_l) = (env.step(actions) for env in envs)
            assert np.array_equal(envs[0].state(), envs[1].state())  # the current too
            assert r_f == r_l
            for agent in envs[0].agents:
                assert np.array_equal(o_f[agent], o_l[agent])
                full, lim = i_f[agent], i_l[agent]
                assert full.keys() == lim.keys()
                for key in full:
                    if key != "h_ij":
                        assert full[key] == lim[key], (key, full[key], lim[key])
                listed = np.isfinite(lim["h_ij"])
                assert np.array_equal(lim["h_ij"][listed], full["h_ij"][listed])
                assert np.all(full["h_ij"][~listed] < 0.0)  # only inactive pairs left out
                checked_unlisted |= bool((~listed).any())
                checked_collision |= full["collision"]
        assert envs[1].unwrapped.pair_fallbacks == 0
    assert checked_collision and checked_unlisted


def test_budget_failure_falls_back_to_every_pair(monkeypatch):
    rng = np.random.default_rng(5)
    n = 40
    envs = [_scenario_env(n, "adversarial", limit, seed=7) for limit in (False, True)]
    states = _dense_states(rng, n)
    for env in envs:
        _place(env, states)
    monkeypatch.setattr(importlib.import_module("marine_env.env"), "displacement_budget",
                        lambda *args: np.full(n, 1e-6))  # far too small: the check must fail
    actions = {a: rng.uniform(-1, 1, 2) for a in envs[0].agents}
    _, _, _, _, full = envs[0].step(actions)
    with pytest.warns(RuntimeWarning, match="reach budget"):
        _, _, _, _, limited = envs[1].step(actions)
    assert envs[1].unwrapped.pair_fallbacks == 1
    assert np.array_equal(envs[0].state(), envs[1].state())
    for agent in full:
        assert np.array_equal(full[agent]["h_ij"], limited[agent]["h_ij"])
        assert full[agent]["nearest_distance"] == limited[agent]["nearest_distance"]


def test_adversarial_current_on_lists_equals_all_agents():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(2, 60))
        states = _dense_states(rng, n, spacing=rng.uniform(0.8, 3.0))
        poi = rng.uniform(-10, 10, (n, 2))
        geo = np.concatenate([[1.0, 8.0, np.pi / 3, 2.0], poi.ravel()])
        budget = reach.displacement_budget(states, DEFAULT_VESSEL, 0.5, 0.05)
        lists = reach.report_pairs(states[:, :2], budget, 1.0)
        args = (CURRENT_IDS["adversarial"], 0.5, 0.0, np.zeros(2), geo, 0.0, states)
        full, near = np.empty((n, 2)), np.empty((n, 2))
        current_velocity(*args, full)
        current_velocity_near(*args, near, lists.ptr, lists.idx)
        assert np.array_equal(full, near)


def _critical_full_layout(states, spec):
    """The critical barrier's own-configuration gradient over the full layout (every pair)."""
    n = len(states)
    layout = BarrierLayout(n)
    h, grad, _ = barrier_geometry(states, spec, layout)
    out = np.empty((n, 3))
    for i in range(n):
        best, pick = -np.inf, np.zeros(3)
        for k in layout.of_agent[i]:
            own = grad[k, 3:6] if layout.has_b[k] and layout.agent_b[k] == i else grad[k, 0:3]
            if np.linalg.norm(own[:2]) > 1e-9 and h[k] > best:
                best, pick = h[k], own
        out[i] = pick
    return out


def test_critical_direction_equals_full_layout():
    rng = np.random.default_rng(8)
    spec = SCENARIOS["circle_swap"](n_agents=40, np_random=rng).safety
    for _ in range(10):
        states = _dense_states(rng, 40, spacing=rng.uniform(0.5, 4.0))
        expected = _critical_full_layout(states, spec)
        np.testing.assert_array_equal(CriticalDirection(spec, BarrierLayout(40))(states),
                                      expected)


def test_start_margin_equals_full_layout():
    rng = np.random.default_rng(4)
    spec = SCENARIOS["circle_swap"](n_agents=120, np_random=rng).safety
    for _ in range(10):
        states = _dense_states(rng, 120, spacing=rng.uniform(1.0, 6.0))
        gamma, gain = rng.uniform(0, 1), rng.uniform(0.5, 3)
        layout = BarrierLayout(120)
        expected = max(barrier_values(states, spec, layout).max(),
                       first_level_barrier(states, gamma, gain, spec, layout).max())
        assert reach.start_margin(states, spec, gamma, gain) == expected


def test_observation_neighbours_from_tree_equal_the_sort(monkeypatch):
    rng = np.random.default_rng(2)
    for n in (5, 70, 200):
        x_hat = _dense_states(rng, n)[:, :6]
        x_hat[2, :2] += 1e-3  # (ties have no order; keep the distances distinct)
        goals, poi = rng.uniform(-5, 5, (n, 2)), rng.uniform(-5, 5, (n, 2))
        outs = []
        for tree_min in (10**9, 0):
            monkeypatch.setattr(obs_module, "TREE_MIN_N", tree_min)
            outs.append(obs_module.observations(x_hat, goals, poi, 4, 0.5))
        np.testing.assert_array_equal(outs[0], outs[1])


@pytest.mark.parametrize("name,n", [("circle_swap", 64), ("circle_swap", 256), ("random", 64),
                                    ("random", 256)])
def test_large_scenarios_start_inside_every_safe_set(name, n):
    for seed in (0, 1):
        sc = SCENARIOS[name](n_agents=n, np_random=np.random.default_rng(seed), gamma=0.5)
        layout = BarrierLayout(n)
        h = barrier_values(sc.initial_states, sc.safety, layout)
        h_bar = first_level_barrier(sc.initial_states, 0.5, sc.h_bar_gain, sc.safety, layout)
        assert h.max() < 0 and h_bar.max() < 0
        assert sc.start_margin(0.5) == max(h.max(), h_bar.max())
        goals = sc.goals
        gaps = np.linalg.norm(goals[:, None] - goals[None], axis=-1) + np.eye(n) * 1e9
        assert gaps.min() >= 1.5 * sc.safety_distance


def test_env_at_n_1024_steps_with_the_same_info():
    env = marine_env.parallel_env(n_agents=1024, scenario="circle_swap", max_time=1.0)
    env.reset(seed=3)
    assert env.unwrapped.limit_pairs
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(3):
            _, _, _, _, infos = env.step({a: np.array([1.0, 0.3]) for a in env.agents})
    info = infos["vessel_5"]
    assert info["h_ij"].shape == (1023,)
    assert info["h_ij_max"] == np.max(info["h_ij"]) < 0
    assert not info["collision"] and np.isfinite(info["nearest_distance"])


@pytest.mark.parametrize("current", CURRENTS)
def test_speed_bound_is_above_the_motion(current):
    env = marine_env.parallel_env(n_agents=4, current=current, gamma=0.7, max_time=20.0)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    while env.agents:
        before = env.state().reshape(4, 6)
        bound = reach.speed_bound(before, DEFAULT_VESSEL, 0.7, env.unwrapped.dt)
        env.step({a: rng.choice([-1.0, 1.0], 2) for a in env.agents})
        moved = np.linalg.norm(env.state().reshape(4, 6)[:, :2] - before[:, :2], axis=1)
        assert np.all(moved <= bound * env.unwrapped.dt)
