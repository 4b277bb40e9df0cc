"""The decentralized strategy: equal to centralized where no pair row is active, the neighbour
bound, the split guarantee, the fallback's report, and the Shield's API, replay and pickling."""

from __future__ import annotations

import copy
import pickle
from dataclasses import replace

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import marine_env
from agents import RandomPolicy
from marine_env.safety import BarrierLayout, SafetySpec, first_level_barrier
from marine_env.vessel import VesselParams, rk4_step
from shields import FilterModel, SafetyFilter, Shield, ShieldConfig
from shields.rows.lipschitz import SafetyDomain
from shields.strategies.decentralized import NeighbourLayout, split_budget, split_weights
from shields.strategies.neighbour_bound import (
    active_pairs,
    bow_gap,
    pair_radius,
    speed_and_yaw_bounds,
    speed_bounds,
)

VESSEL = VesselParams()


def _model(n: int, gamma: float = 0.5, eps: float = 0.1, seed: int = 0) -> FilterModel:
    env = marine_env.parallel_env(n_agents=n, scenario="random", gamma=gamma,
                                  current="adversarial", eps=eps, noise="uniform")
    env.reset(seed=seed)
    return FilterModel.from_env(env)


def _spread(model: FilterModel, gap: float) -> FilterModel:
    """The same scenario with agent i (start, goal, point of interest) moved by (gap i, 0)."""
    s = model.scenario
    shift = np.zeros((s.n_agents, 2))
    shift[:, 0] = gap * np.arange(s.n_agents)
    states = s.initial_states.copy()
    states[:, :2] += shift
    return replace(model, scenario=replace(s, initial_states=states, goals=s.goals + shift,
                                           poi=s.poi + shift))


def test_mode_is_validated():
    with pytest.raises(ValueError, match="mode='ring'"):
        ShieldConfig(mode="ring")
    assert ShieldConfig().mode == "centralized"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_equals_centralized_where_no_pair_row_is_active(seed):
    """Agents 60 m apart: centralized carries pair rows whose multipliers vanish;
    decentralized drops them, and both give the same actions, CLF slacks and own-barrier
    gains. (The paper's h_ij: the bow-point rows' first level has a drift term of order
    ``l D`` at D = 60 m, which their slack gains absorb at a small but not vanishing price.)"""
    model = _spread(_model(4, seed=seed), 60.0)
    # the paper's CLF row: the sampled row's epigraph variables (weight 1e-4) part the two
    # solvers' answers by up to 4e-5 (measured), an accuracy matter, not a decentralization one
    options = {"calibration.seed": seed, "barrier.pair_lead": 0.0, "goal.row": "paper"}
    central = SafetyFilter(model, ShieldConfig.from_options(options))
    local = SafetyFilter(model, ShieldConfig.from_options({**options, "mode": "decentralized"}))
    rng = np.random.default_rng(seed)
    compared = 0
    for _ in range(20):
        x_hat = model.scenario.initial_states.copy()
        x_hat[:, :2] += rng.uniform(-2, 2, size=(4, 2))
        x_hat[:, 2:] += rng.uniform(-0.3, 0.3, size=(4, 4)) * [1, 1, 0.3, 1]
        proposal = rng.uniform(-1, 1, size=(4, 2))
        a_c, rep_c = central.filter(x_hat, proposal)
        a_d, rep_d = local.filter(x_hat, proposal)
        assert local.layout.n_pairs == 0 and central.layout.n_pairs == 6
        assert rep_c.fallback == rep_d.fallback == "none"
        # the pair rows' multipliers w_k delta_k / |h_bar_hat| (stationarity in delta_k): a
        # row that moves the actions has one of order 1 or more
        multiplier = (central.config.qp.cbf_slack_weight * rep_c.delta_cbf[:6]
                      / np.abs(rep_c.h_bar_hat[:6]))
        if np.any(multiplier > 1e-5):  # some pair row active: not this test's case
            continue
        compared += 1  # (multipliers below 1e-5 move the actions by as much: 2.8e-6 measured)
        np.testing.assert_allclose(a_d, a_c, atol=1e-5)
        np.testing.assert_allclose(rep_d.delta_clf, rep_c.delta_clf, atol=2e-5)
        # gains at a weakly active bound (zero multiplier): the block solver's interior point
        # ends ~sqrt(mu) inside it (measured up to 1.1e-4) where daqp lands on it; the actions
        # and CLF slacks above match to 1e-6 and 2e-5
        np.testing.assert_allclose(rep_d.delta_cbf, rep_c.delta_cbf[6:], atol=5e-4)
        np.testing.assert_allclose(rep_d.h_bar_hat, rep_c.h_bar_hat[6:])
    assert compared >= 10


def _pair_h_bar_over_step(x_true, tau, current, dt, gamma, gain, spec, substeps=10):
    """Largest true h_bar of the pair over the held step (RK4, constant input and current)."""
    layout = BarrierLayout(2)
    states, worst = x_true.copy(), -np.inf
    for k in range(substeps + 1):
        worst = max(worst, first_level_barrier(states, gamma, gain, spec, layout)[0])
        if k < substeps:
            states = rk4_step(states, tau, lambda t, s: current, 0.0, dt / substeps, VESSEL)
    return worst


def _ball(rng, eps, size):
    direction = rng.normal(size=size)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    return eps * rng.uniform(0, 1, size=(*size[:-1], 1)) ** (1 / 6) * direction


@pytest.mark.parametrize("lead", [0.0, 0.5])  # the paper's h_ij; the bow-point pair barrier
@pytest.mark.parametrize("gamma,eps,gain", [(0.0, 0.0, 1.0), (0.5, 0.2, 1.0), (0.5, 0.1, 2.0)])
def test_neighbour_bound_never_drops_a_pair_whose_barrier_becomes_active(gamma, eps, gain, lead):
    """Randomized: two agents at the edge of the bound (just outside the radius), fast, headed
    at each other or anywhere; true states in the eps-ball, inputs in the box (corners
    favoured), currents |w| <= gamma pushing them together. Every dropped pair keeps h_bar < 0
    over the step; pairs well inside the radius do reach h_bar >= 0 (the bound is not vacuous)."""
    rng = np.random.default_rng(7)
    dt, sigma, d_s = 0.05, 1e-2, 1.0
    domain = SafetyDomain.for_vessel(VESSEL)
    spec = SafetySpec(goals=np.zeros((2, 2)), poi=np.full((2, 2), 100.0), fov_radius=22.0,
                      fov_half_angle=1.0, safety_distance=d_s, goal_level=0.1, c1=0.3, c2=0.5,
                      goal_blend_radius=0.5, pair_lead=lead)
    dropped, inside_hits = 0, 0
    for trial in range(300):
        x_hat = np.zeros((2, 6))
        x_hat[:, 3:] = rng.uniform(-1, 1, size=(2, 3)) * domain.speed_bounds
        speeds, yaw = speed_and_yaw_bounds(x_hat, eps, dt, VESSEL)
        assert np.array_equal(speeds, speed_bounds(x_hat, eps, dt, VESSEL))
        radius = pair_radius(speeds.sum(), gamma, gain, d_s, sigma, eps, dt, lead, yaw.sum())
        inside = trial % 3 == 0
        gap = radius * (rng.uniform(0.2, 0.5) if inside else 1.0 + rng.uniform(1e-3, 0.05))
        x_hat[0, 2] = 0.0 if trial % 2 else rng.uniform(-np.pi, np.pi)  # at b, or anywhere
        x_hat[1, 2] = np.pi if trial % 2 else rng.uniform(-np.pi, np.pi)
        # agent 1 on the x axis with the bow points' distance |Delta_hat| = gap
        c = lead * np.array([np.cos(x_hat[0, 2]) - np.cos(x_hat[1, 2]),
                             np.sin(x_hat[0, 2]) - np.sin(x_hat[1, 2])])
        x_hat[1, 0] = c[0] + np.sqrt(gap**2 - c[1] ** 2)
        assert np.isclose(bow_gap(x_hat, np.array([0]), np.array([1]), lead)[0], gap)
        pairs = active_pairs(x_hat, eps, dt, VESSEL, gamma, gain, d_s, sigma, lead)
        assert len(pairs) == (1 if inside else 0)
        worst = -np.inf
        for _ in range(8):
            x_true = x_hat + _ball(rng, eps, (2, 6))
            tau = np.where(rng.uniform(size=(2, 2)) < 0.5,
                           np.sign(rng.normal(size=(2, 2))), rng.uniform(-1, 1, (2, 2)))
            tau = tau * VESSEL.tau_max
            tau[0, 0], tau[1, 0] = (VESSEL.tau_u_max,) * 2 if trial % 2 else tau[:, 0]
            toward = x_true[1, :2] - x_true[0, :2]
            toward /= np.linalg.norm(toward)
            current = gamma * np.stack([toward, -toward]) * rng.uniform(0.5, 1.0)
            worst = max(worst, _pair_h_bar_over_step(x_true, tau, current, dt, gamma, gain,
                                                     spec))
        if inside:
            inside_hits += worst >= 0.0
        else:
            dropped += 1
            assert worst < 0.0, (trial, x_hat, worst)
    assert dropped >= 150 and inside_hits >= 10


def test_speed_bound_holds_over_the_step():
    rng = np.random.default_rng(3)
    domain = SafetyDomain.for_vessel(VESSEL)
    for _ in range(200):
        x = np.zeros((1, 6))
        x[0, 3:] = rng.uniform(-1, 1, 3) * domain.speed_bounds
        bound = speed_bounds(x, 0.0, 0.05, VESSEL)[0]
        tau = np.sign(rng.normal(size=(1, 2))) * VESSEL.tau_max
        states = x.copy()
        for _ in range(10):
            states = rk4_step(states, tau, lambda t, s: np.zeros((1, 2)), 0.0, 0.005, VESSEL)
            assert np.hypot(states[0, 3], states[0, 4]) <= bound
        assert bound < np.hypot(*x[0, 3:5]) + 1.0  # a bound, not a blanket


def test_split_guarantee_on_two_agent_rows():
    """Random pair rows: whenever both halves hold, the joint row holds with the convex
    combination of the gains; and both half rows are feasible within the box iff the joint row
    is."""
    rng = np.random.default_rng(11)
    tau_max, gain_max = VESSEL.tau_max, 20.0
    for _ in range(2000):
        lg = rng.normal(size=(1, 4)) * rng.choice([0.0, 0.1, 1.0, 10.0], size=(1, 4))
        b, h_bar = rng.normal() * 5.0, -abs(rng.normal())
        w = split_weights(lg, tau_max)[0]
        assert 0.0 <= w <= 1.0
        tau = rng.uniform(-1, 1, size=(2, 2)) * tau_max
        d = rng.uniform(0, gain_max, size=2)
        half_a = lg[0, :2] @ tau[0] + d[0] * w * h_bar <= w * b
        half_b = lg[0, 2:] @ tau[1] + d[1] * (1 - w) * h_bar <= (1 - w) * b
        delta = w * d[0] + (1 - w) * d[1]
        assert 0.0 <= delta <= gain_max
        if half_a and half_b:
            assert lg[0, :2] @ tau[0] + lg[0, 2:] @ tau[1] + delta * h_bar <= b + 1e-9
        # feasibility at the best gain (gain_max inside the set) and the best inputs
        reach_a, reach_b = np.abs(lg[0, :2]) @ tau_max, np.abs(lg[0, 2:]) @ tau_max
        budget = b - gain_max * h_bar
        joint = -(reach_a + reach_b) <= budget
        assert joint == ((-reach_a <= w * budget) and (-reach_b <= (1 - w) * budget))


def test_budget_split_adds_up_keeps_feasibility_and_prices_like_the_joint_row():
    """Random pair rows and proposals: the two budgets add up to the joint one; both half rows
    are feasible within the box (at the best gain) iff the joint row is; and where the row is
    the only one and the box does not bind, the two agents' own least-squares answers are the
    joint row's (centralized) answer."""
    rng = np.random.default_rng(12)
    tau_max, gain_max, recovery = VESSEL.tau_max, 20.0, 1.0
    pairs = np.array([[0, 1]])
    matched = 0
    for _ in range(2000):
        lg = rng.normal(size=(1, 4)) * rng.choice([0.0, 0.1, 1.0, 10.0], size=(1, 4))
        b = np.array([rng.normal() * 5.0])
        h_bar = np.array([-abs(rng.normal()) * rng.choice([0.0, 1.0])])
        proposal = rng.uniform(-1, 1, size=(2, 2))
        w = split_weights(lg, tau_max)
        first = split_budget(lg, b, h_bar, tau_max, proposal, pairs, w, gain_max, recovery)[0]
        second = b[0] - first
        l_a, l_b = lg[0, :2] * tau_max, lg[0, 2:] * tau_max
        room = -gain_max * h_bar[0]
        reach_a, reach_b = np.abs(l_a).sum(), np.abs(l_b).sum()
        joint = -(reach_a + reach_b) <= b[0] + room + 1e-9
        halves = (-reach_a <= first + w[0] * room + 1e-9
                  and -reach_b <= second + (1 - w[0]) * room + 1e-9)
        assert joint == halves
        if h_bar[0] == 0.0:  # the gain term aside: each agent's own projection
            a = [p - max(0.0, (lg_i @ p - budget) / (lg_i @ lg_i)) * lg_i if lg_i @ lg_i > 0
                 else p for p, lg_i, budget in ((proposal[0], l_a, first),
                                                (proposal[1], l_b, second))]
            excess = l_a @ proposal[0] + l_b @ proposal[1] - b[0]
            nu = max(0.0, excess / (l_a @ l_a + l_b @ l_b)) if l_a @ l_a + l_b @ l_b else 0.0
            central = [proposal[0] - nu * l_a, proposal[1] - nu * l_b]
            if all(np.all(np.abs(c) <= 1.0) for c in central) and halves:
                np.testing.assert_allclose(np.concatenate(a), np.concatenate(central),
                                           atol=1e-9)
                matched += 1
    assert matched > 100


def _close_pair_model(gap: float, speed: float):
    model = _model(2, gamma=0.0, eps=0.0, seed=1)
    states = model.scenario.initial_states.copy()
    states[1, :2] = states[0, :2] + [gap, 0.0]
    states[0, 2], states[1, 2] = 0.0, np.pi
    states[:, 3] = speed
    # each point of interest 8 m dead ahead, so the view rows start satisfied
    poi = states[:, :2] + 8.0 * np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], axis=1)
    model = replace(model, scenario=replace(model.scenario, poi=poi))
    return model, states


def test_filter_meets_the_joint_pair_row_when_both_comply():
    """Two vessels closing head on: both half rows hold, so the joint row holds at the applied
    actions with the reported gain."""
    for gap, speed in ((4.0, 0.8), (3.0, 0.6), (2.0, 0.3)):
        model, x_hat = _close_pair_model(gap, speed)
        core = SafetyFilter(model, ShieldConfig(mode="decentralized", clf=False))
        applied, report = core.filter(x_hat, np.array([[1.0, 0.0], [1.0, 0.0]]))
        # the pair's halves hold (agent 0 faces away from its point of interest here, so its
        # own braking-form view row h_phi is relaxed: no business of the split)
        assert core.layout.n_pairs == 1 and report.relaxed_cbf[0] == 0.0
        step = core.rows(x_hat, core.layout)
        rows, terms = step.qp, step.terms
        tau = applied * model.action_scale
        joint = terms.lg_h_bar[0, :2] @ tau[0] + terms.lg_h_bar[0, 2:] @ tau[1]
        assert joint + report.delta_cbf[0] * rows.h_bar_hat[0] <= rows.cbf_rhs[0] + 1e-6
        assert applied[0, 0] < 1.0 and applied[1, 0] < 1.0  # both brake their share


def test_a_relaxed_half_row_moves_to_the_partner_and_the_rest_is_reported():
    """One agent's half row relaxed by e: the retry lowers the partner's share by e (not its
    own), and the pair reports what the two halves together still miss of the joint row."""
    model, x_hat = _close_pair_model(2.0, 0.8)
    core = SafetyFilter(model, ShieldConfig(mode="decentralized", clf=False))
    plan = core.strategy
    layout = plan.layout(x_hat)
    _, elastic = plan.structures(layout)
    rows = plan.qp_rows(core.rows(x_hat, layout).qp, layout)
    assert layout.n_pairs == 1
    z = np.zeros(elastic.n_vars)
    e0 = elastic.elastic_slice.start + elastic.n_clf_rows
    z[e0] = 0.4  # the first agent's half of the pair row relaxed
    again = plan.retry_rows(rows, z, elastic, layout)
    np.testing.assert_allclose(again.cbf_rhs - rows.cbf_rhs, [0.0, -0.4, 0.0, 0.0, 0.0, 0.0,
                                                              0.0, 0.0])
    plan.accept_retry(True)
    z[e0], z[e0 + 1] = 0.4, 0.1  # the partner absorbed 0.3 of it
    relaxed = plan.unpack(z, elastic, layout)[3]
    np.testing.assert_allclose(relaxed[0], 0.1)
    z[e0 + 1] = 0.0  # fully absorbed: the joint row holds
    assert plan.unpack(z, elastic, layout)[3][0] == 0.0
    z[e0], z[e0 + 1] = 0.0, 0.0  # nothing relaxed: no retry
    assert plan.retry_rows(rows, z, elastic, layout) is None


def test_neighbour_layout_matches_the_barrier_layout():
    pairs = np.array([[0, 2], [1, 2], [2, 4], [3, 4]])
    fast = NeighbourLayout(5, pair_array=pairs)
    slow = BarrierLayout(5, pair_list=tuple(map(tuple, pairs.tolist())))
    for a, b in zip(fast.of_agent, slow.of_agent):
        np.testing.assert_array_equal(a, b)
    assert fast.names == slow.names and fast != NeighbourLayout(5, pair_array=pairs)


def _env(**kwargs):
    options = dict(n_agents=4, scenario="random", gamma=0.5, current="adversarial", eps=0.1,
                   noise="uniform", max_time=6.0)
    options.update(kwargs)
    return Shield(marine_env.parallel_env(**options), mode="decentralized")


def test_parallel_api_of_the_decentralized_shield():
    parallel_api_test(_env(max_time=10.0), num_cycles=200)


def test_info_keys_are_those_of_centralized():
    infos = {}
    for mode in ("centralized", "decentralized"):
        env = Shield(marine_env.parallel_env(n_agents=4, scenario="random"), mode=mode)
        observations, _ = env.reset(seed=5)
        _, _, _, _, infos[mode] = env.step(RandomPolicy(5).predict(observations))
    for agent, info in infos["decentralized"].items():
        assert set(info) == set(infos["centralized"][agent])
        assert set(info["shield"]) == set(infos["centralized"][agent]["shield"])


def _run(env, seed, steps=60):
    observations, _ = env.reset(seed=seed)
    policy, trace = RandomPolicy(seed), []
    for _ in range(steps):
        if not env.agents:
            break
        observations, _, _, _, infos = env.step(policy.predict(observations))
        trace.append(env.state().copy())
    return np.array(trace)


def test_a_reused_decentralized_shield_replays_a_seed():
    env = _env()
    first = _run(env, 3)
    _run(env, 4)
    np.testing.assert_array_equal(_run(env, 3), first)


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy])
def test_a_stepped_decentralized_shield_pickles(clone):
    env = _env()
    _run(env, 2, steps=20)
    twin = clone(env)
    np.testing.assert_array_equal(_run(twin, 6), _run(env, 6))
