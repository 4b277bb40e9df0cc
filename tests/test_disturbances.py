"""Currents and estimation errors: bounds, the adversarial direction, reproducibility, and the
env's estimate x_hat staying within eps of the true state."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.disturbances import CURRENTS, NOISES, CriticalDirection, Current, EstimationNoise
from marine_env.safety import BarrierLayout, barrier_values
from marine_env.scenarios import SCENARIOS, Scenario


def _random_states(rng, n, half=15.0):
    s = np.empty((n, 6))
    s[:, :2] = rng.uniform(-half, half, (n, 2))
    s[:, 2] = rng.uniform(-4 * np.pi, 4 * np.pi, n)
    s[:, 3:] = rng.uniform(-2, 2, (n, 3))
    return s


@pytest.mark.parametrize("model", CURRENTS)
def test_currents_bounded_by_gamma(model):
    spec = SCENARIOS["paper"]().safety
    for seed in range(5):
        rng = np.random.default_rng(seed)
        for gamma in (0.0, 0.3, 1.0, 2.5):
            current = Current(model, gamma, spec)
            current.reset(rng)
            for _ in range(50):
                states = _random_states(rng, 4)
                t = float(rng.uniform(0, 500))
                w = current(t, states)
                assert w.shape == (4, 2)
                assert np.all(np.isfinite(w))
                norm = np.linalg.norm(w, axis=1)
                assert np.all(norm <= gamma + 1e-12), (model, gamma, norm)


def test_constant_current_has_magnitude_gamma_and_is_uniform():
    spec = SCENARIOS["paper"]().safety
    rng = np.random.default_rng(0)
    current = Current("constant", 0.7, spec)
    current.reset(rng)
    w1, w2 = current(0.0, _random_states(rng, 4)), current(33.0, _random_states(rng, 4))
    np.testing.assert_allclose(np.linalg.norm(w1, axis=1), 0.7, rtol=1e-12)
    np.testing.assert_array_equal(w1, w2)
    assert np.array_equal(Current("none", 0.7, spec)(1.0, _random_states(rng, 4)),
                          np.zeros((4, 2)))


@pytest.mark.parametrize("model", NOISES)
def test_noise_bounded_by_eps(model):
    n = 4
    spec = SCENARIOS["paper"]().safety
    layout = BarrierLayout(n)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        for eps in (0.0, 0.1, 0.5, 3.0):
            noise = EstimationNoise(model, eps, n, CriticalDirection(spec, layout))
            noise.reset(rng)
            for _ in range(50):
                sample = noise.sample(_random_states(rng, n), rng)
                assert sample.shape == (n, 6)
                norm = np.linalg.norm(sample, axis=1)
                assert np.all(norm <= eps * (1 + 1e-12)), (model, eps, norm)
                if model == "none" or eps == 0.0:
                    assert np.array_equal(sample, np.zeros((n, 6)))


@pytest.mark.parametrize("noise", NOISES)
def test_env_estimate_within_eps_of_true_state(noise):
    eps = 0.5
    env = marine_env.parallel_env(noise=noise, eps=eps, current="time_varying", gamma=0.3,
                                  max_time=5.0)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    moved = 0.0
    while True:
        err = np.linalg.norm(env.unwrapped.x_hat - env.state().reshape(-1, 6), axis=1)
        assert np.all(err <= eps * (1 + 1e-12)), err
        moved = max(moved, err.max())
        if not env.agents:
            break
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    if noise == "none":
        assert moved == 0.0
    else:
        assert moved > 0.1 * eps  # the noise is really applied


def _two_agent_scenario(p0, p1, psi0, psi1, poi0, poi1):
    states = np.zeros((2, 6))
    states[:, :2] = [p0, p1]
    states[:, 2] = [psi0, psi1]
    return Scenario(name="hand", initial_states=states, goals=np.array([[5.0, 0], [-5.0, 0]]),
                    poi=np.array([poi0, poi1]), fov_radius=10.0, fov_half_angle=np.pi / 3,
                    safety_distance=1.0), states


def test_adversarial_current_follows_pair_barrier_gradient():
    # Two agents 0.6 m apart (h_ij = 1 - 0.36 = 0.64 > 0), each 3 m from its point of interest
    # and looking straight at it (h_R = 9 - 100 < 0, h_phi = -alpha^2 < 0): the pair barrier is
    # the largest one of both agents.
    sc, states = _two_agent_scenario((0.0, 0.0), (0.6, 0.0), np.pi / 2, np.pi / 2,
                                     (0.0, 3.0), (0.6, 3.0))
    layout = BarrierLayout(2)
    h = barrier_values(states, sc.safety, layout)
    assert np.argmax(h) == 0 and h[0] == pytest.approx(1.0 - 0.36)
    gamma = 0.8
    w = Current("adversarial", gamma, sc.safety)(0.0, states)
    # grad_{p_i} (d^2 - |p_i - p_j|^2) = -2 (p_i - p_j): each is pushed toward the other
    np.testing.assert_allclose(w[0], [gamma, 0.0], atol=1e-12)
    np.testing.assert_allclose(w[1], [-gamma, 0.0], atol=1e-12)


def _numerical_position_gradient(states, sc, layout, barrier, agent, d=1e-6):
    grad = np.zeros(2)
    for k in range(2):
        plus, minus = states.copy(), states.copy()
        plus[agent, k] += d
        minus[agent, k] -= d
        grad[k] = (barrier_values(plus, sc.safety, layout)[barrier]
                   - barrier_values(minus, sc.safety, layout)[barrier]) / (2 * d)
    return grad


def test_adversarial_current_follows_view_barrier_gradients():
    # Agent 0: far from everything, point of interest 20 m away with R = 10 (h_R = 400 - 100).
    # Agent 1: looking 90 degrees away from its point of interest, which lies on a diagonal
    # (h_phi = (pi/2)^2 - alpha^2 > 0, its position gradient has two non-zero components).
    sc, states = _two_agent_scenario((-30.0, 0.0), (30.0, 0.0), 0.0, 3 * np.pi / 4,
                                     (-10.0, 0.0), (33.0, 3.0))
    layout = BarrierLayout(2)  # stacked: h_01, h_R[0], h_R[1], h_phi[0], h_phi[1]
    h = barrier_values(states, sc.safety, layout)
    assert np.argmax(h[[0, 1, 3]]) == 1  # agent 0: h_R dominates
    assert np.argmax(h[[0, 2, 4]]) == 2  # agent 1: h_phi dominates
    gamma = 0.9
    w = Current("adversarial", gamma, sc.safety)(0.0, states)
    # h_R gradient 2 (p - c) points away from the point of interest: (-1, 0)
    np.testing.assert_allclose(w[0], [-gamma, 0.0], atol=1e-12)
    # h_phi = e^2 - alpha^2, e = bearing - psi = -pi/2, d bearing / d p = (dy, -dx) / rho^2 with
    # (dx, dy) = c - p = (3, 3): gradient 2 e (3, -3) / 18, direction (-1, 1) / sqrt(2)
    np.testing.assert_allclose(w[1], gamma * np.array([-1.0, 1.0]) / np.sqrt(2), atol=1e-12)
    for agent, barrier in ((0, 1), (1, 4)):  # and the finite-difference gradient agrees
        g = _numerical_position_gradient(states, sc, layout, barrier, agent)
        np.testing.assert_allclose(w[agent], gamma * g / np.linalg.norm(g), atol=1e-6)


def test_adversarial_current_pair_gradient_finite_difference():
    sc, states = _two_agent_scenario((0.0, 0.0), (0.4, 0.3), 0.3, 1.0, (0.0, 3.0), (0.6, 3.0))
    layout = BarrierLayout(2)
    h = barrier_values(states, sc.safety, layout)
    assert np.argmax(h) == 0
    w = Current("adversarial", 0.5, sc.safety)(0.0, states)
    for agent in (0, 1):
        g = _numerical_position_gradient(states, sc, layout, 0, agent)
        np.testing.assert_allclose(w[agent], 0.5 * g / np.linalg.norm(g), atol=1e-6)


def test_adversarial_noise_hides_the_critical_barrier():
    sc, states = _two_agent_scenario((0.0, 0.0), (0.6, 0.0), np.pi / 2, np.pi / 2,
                                     (0.0, 3.0), (0.6, 3.0))
    layout = BarrierLayout(2)
    eps = 0.1
    noise = EstimationNoise("adversarial", eps, 2, CriticalDirection(sc.safety, layout))
    noise.reset(np.random.default_rng(0))
    n = noise.sample(states, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), eps, rtol=1e-12)
    # the estimate places them further apart than they are: pair barrier looks safer
    np.testing.assert_allclose(n[0, :2], [-eps, 0.0], atol=1e-12)
    np.testing.assert_allclose(n[1, :2], [eps, 0.0], atol=1e-12)
    assert barrier_values(states + n, sc.safety, layout)[0] < barrier_values(
        states, sc.safety, layout)[0]


@pytest.mark.parametrize("model", CURRENTS)
def test_current_seeded_reproducibility(model):
    spec = SCENARIOS["paper"]().safety
    states = _random_states(np.random.default_rng(9), 4)
    outs = []
    for _ in range(2):
        current = Current(model, 0.5, spec)
        current.reset(np.random.default_rng(77))
        outs.append(np.stack([current(t, states) for t in np.linspace(0, 50, 11)]))
    np.testing.assert_array_equal(outs[0], outs[1])
    other = Current(model, 0.5, spec)
    other.reset(np.random.default_rng(78))
    diff = np.stack([other(t, states) for t in np.linspace(0, 50, 11)])
    if model in ("constant", "time_varying", "field"):  # these depend on the draw
        assert not np.array_equal(diff, outs[0])


@pytest.mark.parametrize("model", NOISES)
def test_noise_seeded_reproducibility(model):
    n = 4
    spec = SCENARIOS["paper"]().safety
    states = _random_states(np.random.default_rng(9), n)

    def draw(seed):
        rng = np.random.default_rng(seed)
        noise = EstimationNoise(model, 0.4, n, CriticalDirection(spec, BarrierLayout(n)))
        noise.reset(rng)
        return np.stack([noise.sample(states, rng) for _ in range(5)])

    np.testing.assert_array_equal(draw(5), draw(5))
    if model in ("uniform", "bias"):
        assert not np.array_equal(draw(5), draw(6))
