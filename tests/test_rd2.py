"""Every analytic derivative of the shield against central finite differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from marine_env.safety import (
    BarrierLayout,
    SafetySpec,
    barrier_geometry,
    clf_geometry,
    configurations,
    wrap_angle,
)
from marine_env.vessel import DEFAULT_VESSEL, drift
from shields.rows.rd2 import barrier_terms, clf_terms

STEP = 1e-6


def make_spec(n: int, rng: np.random.Generator) -> SafetySpec:
    return SafetySpec(goals=rng.uniform(-8, 8, (n, 2)), poi=rng.uniform(-10, 10, (n, 2)),
                      fov_radius=20.0, fov_half_angle=np.pi / 3, safety_distance=1.0,
                      goal_level=0.1, c1=0.3, c2=0.5, goal_blend_radius=0.5)


def random_states(n: int, rng: np.random.Generator, spec: SafetySpec) -> np.ndarray:
    states = np.empty((n, 6))
    states[:, 0:2] = rng.uniform(-8, 8, (n, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, n)
    states[:, 3:6] = rng.normal(0.0, 0.7, (n, 3))
    # keep away from the point of interest, where the bearing is singular
    close = np.linalg.norm(states[:, 0:2] - spec.poi, axis=1) < 1.0
    states[close, 0] += 3.0
    return states


def fd_joint(fn, states: np.ndarray) -> np.ndarray:
    """d fn / d states by central differences: (K, N, 6)."""
    n = states.shape[0]
    out = None
    for i in range(n):
        for c in range(6):
            delta = np.zeros_like(states)
            delta[i, c] = STEP
            col = (fn(states + delta) - fn(states - delta)) / (2 * STEP)
            if out is None:
                out = np.zeros((col.shape[0], n, 6))
            out[:, i, c] = col
    return out


def scatter(grad_ab: np.ndarray, layout: BarrierLayout) -> np.ndarray:
    """(K, 12) slot gradients -> (K, N, 6) joint gradients."""
    out = np.zeros((layout.n_barriers, layout.n_agents, 6))
    k = np.arange(layout.n_barriers)
    out[k, layout.agent_a] += grad_ab[:, :6]
    out[k, layout.agent_b] += grad_ab[:, 6:] * layout.has_b[:, None]
    return out


@pytest.mark.parametrize("lead", [0.0, 0.6])  # the paper's h_ij; the bow-point pair barrier
@pytest.mark.parametrize("seed", range(25))
def test_barrier_gradient_and_hessian(seed, lead):
    rng = np.random.default_rng(seed)
    n = 4
    spec = replace(make_spec(n, rng), pair_lead=lead)
    layout = BarrierLayout(n)
    states = random_states(n, rng, spec)
    h, grad, hess = barrier_geometry(states, spec, layout)
    q = configurations(states, layout)

    # gradients and Hessians in q, by perturbing the configuration of each barrier's agents
    for c in range(6):
        slot = 0 if c < 3 else 1
        agents = layout.agent_a if slot == 0 else layout.agent_b
        col = [0, 1, 2][c % 3]
        for k in range(layout.n_barriers):
            if slot == 1 and not layout.has_b[k]:
                continue
            up_k, down_k = states.copy(), states.copy()
            up_k[agents[k], col] += STEP
            down_k[agents[k], col] -= STEP
            h_up, g_up, _ = barrier_geometry(up_k, spec, layout)
            h_dn, g_dn, _ = barrier_geometry(down_k, spec, layout)
            assert (h_up[k] - h_dn[k]) / (2 * STEP) == pytest.approx(grad[k, c], abs=1e-5,
                                                                     rel=1e-5)
            np.testing.assert_allclose((g_up[k] - g_dn[k]) / (2 * STEP), hess[k, :, c],
                                       atol=1e-4, rtol=1e-4)
    assert q.shape == (layout.n_barriers, 6)


def test_view_barrier_across_the_angle_wrap():
    """Heading near +pi and bearing near -pi: the wrapped error is small and h_phi smooth."""
    spec = SafetySpec(goals=np.zeros((1, 2)), poi=np.array([[-10.0, -1e-3]]), fov_radius=20.0,
                      fov_half_angle=np.pi / 3, safety_distance=1.0, goal_level=0.1, c1=0.3,
                      c2=0.5, goal_blend_radius=0.5)
    layout = BarrierLayout(1)
    for psi in (np.pi - 1e-4, -np.pi + 1e-4, np.pi):
        states = np.array([[0.0, 0.0, psi, 0.5, 0.1, 0.2]])
        h, grad, _ = barrier_geometry(states, spec, layout)
        e = wrap_angle(np.arctan2(-1e-3, -10.0) - psi)
        assert abs(e) < 1e-3
        assert h[1] == pytest.approx(e**2 - spec.fov_half_angle**2)  # [h_R, h_phi] for N=1
        fd = fd_joint(lambda s: barrier_geometry(s, spec, layout)[0], states)
        np.testing.assert_allclose(fd[1, 0, :3], grad[1, :3], atol=1e-6)


@pytest.mark.parametrize("decel,lead,munk,uniform", [
    (0.0, 0.0, 0.0, False), (0.98, 0.0, 0.0, False), (0.98, 0.6, 0.0, False),
    (0.98, 0.0, 1.37, False), (0.0, 0.0, 0.0, True), (0.98, 0.6, 0.0, True)])
@pytest.mark.parametrize("seed", range(40))
def test_h_bar_gradient_and_lie_derivatives(seed, decel, lead, munk, uniform):
    """``decel``: the paper's first level or the braking view barrier; ``lead``: the paper's
    ``h_ij`` or the bow-point pair barrier; ``munk``: the braking deceleration's Munk share;
    ``uniform``: one current for every vessel (the pair rows' common-drift terms)."""
    rng = np.random.default_rng(100 + seed)
    n = 3
    spec = replace(make_spec(n, rng), view_decel=decel, pair_lead=lead, view_munk=munk,
                   uniform_current=uniform)
    layout = BarrierLayout(n)
    states = random_states(n, rng, spec)
    gamma, gain, sigma = rng.uniform(0, 0.6), rng.uniform(0.5, 3), 1e-2
    terms = barrier_terms(states, spec, layout, DEFAULT_VESSEL, gamma, gain, sigma)

    def h_bar(s):
        return barrier_terms(s, spec, layout, DEFAULT_VESSEL, gamma, gain, sigma).h_bar

    joint = scatter(terms.grad_h_bar, layout)
    np.testing.assert_allclose(fd_joint(h_bar, states), joint, atol=2e-5, rtol=1e-5)
    # L_f h_bar: derivative along the drift
    f = drift(states, DEFAULT_VESSEL)
    lf = (h_bar(states + STEP * f) - h_bar(states - STEP * f)) / (2 * STEP)
    np.testing.assert_allclose(terms.lf_h_bar, lf, atol=2e-5, rtol=1e-5)
    # L_g h_bar: derivative along each input column, per agent slot
    for slot, agents in ((0, layout.agent_a), (1, layout.agent_b)):
        for j, (col, gain_j) in enumerate(((3, 1 / DEFAULT_VESSEL.m11),
                                           (5, 1 / DEFAULT_VESSEL.m33))):
            for k in range(layout.n_barriers):
                if slot == 1 and not layout.has_b[k]:
                    continue
                d = np.zeros_like(states)
                d[agents[k], col] = STEP * gain_j
                fd = (h_bar(states + d)[k] - h_bar(states - d)[k]) / (2 * STEP)
                assert terms.lg_h_bar[k, 2 * slot + j] == pytest.approx(fd, abs=2e-5, rel=1e-5)
    # the current's worst case is gamma * sum_a |d h_bar / d p_a|; one current for both
    # vessels of a pair: gamma * |d h_bar / d p_a + d h_bar / d p_b|
    rows = np.arange(layout.n_barriers)
    g_a = joint[rows, layout.agent_a, :2]
    g_b = layout.has_b[:, None] * joint[rows, layout.agent_b, :2]
    expected = gamma * (np.linalg.norm(g_a, axis=1) + np.linalg.norm(g_b, axis=1))
    if uniform:
        expected = np.where(layout.has_b, gamma * np.linalg.norm(g_a + g_b, axis=1), expected)
    np.testing.assert_allclose(terms.push_h_bar, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("lead", [0.0, 0.6])
def test_uniform_current_pair_first_level_bounds_every_common_drift(lead):
    """With one current ``w`` at both vessels, ``h_dot + k h <= h_bar`` for every ``|w| <=
    gamma``, tight to ``gamma sigma`` (a common drift does not move the pair together); the
    independent-current term is larger by about ``2 gamma |dh/dp|``. At corners: the current
    along the pair's line and the vessels at speed toward each other."""
    rng = np.random.default_rng(3)
    spec = replace(make_spec(2, rng), pair_lead=lead)
    common = replace(spec, uniform_current=True)
    layout = BarrierLayout(2)
    pair = np.flatnonzero(layout.has_b)[0]
    gamma, gain, sigma = 0.5, 1.0, 1e-2
    for _ in range(200):
        states = random_states(2, rng, spec)
        states[1, :2] = states[0, :2] + rng.uniform(-3, 3, 2)
        if rng.uniform() < 0.5:  # head-on at full speed
            line = states[1, :2] - states[0, :2]
            states[0, 2] = np.arctan2(line[1], line[0])
            states[1, 2] = states[0, 2] + np.pi
            states[:, 3] = 1.4
        h_bar = barrier_terms(states, common, layout, DEFAULT_VESSEL, gamma, gain, sigma).h_bar
        wide = barrier_terms(states, spec, layout, DEFAULT_VESSEL, gamma, gain, sigma).h_bar
        h, grad, _ = barrier_geometry(states, spec, layout)
        q_grad = grad[pair]
        for angle in np.linspace(-np.pi, np.pi, 16, endpoint=False):
            w = gamma * np.array([np.cos(angle), np.sin(angle)])
            p_dot = np.stack([states[:, 3] * np.cos(states[:, 2]) - states[:, 4]
                              * np.sin(states[:, 2]) + w[0],
                              states[:, 3] * np.sin(states[:, 2]) + states[:, 4]
                              * np.cos(states[:, 2]) + w[1]], axis=1)
            q_dot = np.array([*p_dot[0], states[0, 5], *p_dot[1], states[1, 5]])
            assert q_grad @ q_dot + gain * h[pair] <= h_bar[pair] + 1e-9
        assert h_bar[pair] <= q_grad @ (q_dot - np.r_[w, 0, w, 0]) + gain * h[pair] \
            + gamma * sigma + 1e-9
        assert wide[pair] >= h_bar[pair] + gamma * (2 * np.linalg.norm(q_grad[:2]) - sigma) - 1e-9


@pytest.mark.parametrize("seed", range(40))
def test_clf_gradient_and_lie_derivatives(seed):
    rng = np.random.default_rng(200 + seed)
    n = 4
    spec = make_spec(n, rng)
    states = random_states(n, rng, spec)
    if seed % 4 == 0:  # near the goal point, where the bearing is undefined
        states[:, 0:2] = spec.goals + rng.normal(0, 1e-2, (n, 2))
    if seed % 4 == 1:  # goal almost straight ahead, across the heading wrap
        states[:, 2] = np.arctan2(*(spec.goals - states[:, 0:2]).T[::-1]) + np.pi - 1e-3
        states[:, 2] = wrap_angle(states[:, 2] + np.pi)
    value, grad = clf_geometry(states, spec)
    fd = fd_joint(lambda s: clf_geometry(s, spec)[0], states)
    np.testing.assert_allclose(fd[np.arange(n), np.arange(n)], grad, atol=1e-5, rtol=1e-5)
    terms = clf_terms(states, spec, DEFAULT_VESSEL, 0.3)
    f = drift(states, DEFAULT_VESSEL)
    lf = (clf_geometry(states + STEP * f, spec)[0]
          - clf_geometry(states - STEP * f, spec)[0]) / (2 * STEP)
    np.testing.assert_allclose(terms.lf_v, lf, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(terms.lg_v[:, 0], grad[:, 3] / DEFAULT_VESSEL.m11)
    np.testing.assert_allclose(terms.lg_v[:, 1], grad[:, 5] / DEFAULT_VESSEL.m33)
    assert np.all(value >= 0)


def test_clf_vanishes_only_at_the_goal_at_rest():
    rng = np.random.default_rng(7)
    spec = make_spec(2, rng)
    states = np.zeros((2, 6))
    states[:, 0:2] = spec.goals
    value, grad = clf_geometry(states, spec)
    np.testing.assert_allclose(value, 0.0, atol=1e-15)
    np.testing.assert_allclose(grad, 0.0, atol=1e-12)
    states[0, 0] += 0.5
    assert clf_geometry(states, spec)[0][0] > 0.1
