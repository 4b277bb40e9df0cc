"""The robust margins bound what they claim, on fresh samples of the eps-ball and of the domain."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ball_samples

import marine_env
from marine_env.safety import BarrierLayout, barrier_upper_bound, barrier_values
from marine_env.vessel import DEFAULT_VESSEL, derivative
from shields.rows.lipschitz import (
    SPEED_EDGES,
    SafetyDomain,
    barrier_radius,
    calibrate,
    h_bar_curvature,
    reach_level,
    row_value,
    sample_domain,
)
from shields.rows.rd2 import barrier_terms

GAMMA, GAIN, SIGMA, EPS, DT = 0.5, 2.0, 1e-2, 0.1, 0.05


@pytest.fixture(scope="module")
def setup():
    spec = marine_env.parallel_env().scenario.safety
    domain = SafetyDomain.for_vessel(DEFAULT_VESSEL)
    bounds = calibrate(spec, DEFAULT_VESSEL, GAMMA, GAIN, SIGMA, domain, 8000, 0, 1.5, EPS, DT)
    return spec, domain, bounds


def test_value_upper_bound_holds_on_the_ball():
    rng = np.random.default_rng(3)
    env = marine_env.parallel_env(scenario="random", n_agents=6)
    env.reset(seed=3)
    spec, layout = env.scenario.safety, env.layout
    for trial in range(300):
        x_hat = env.scenario.initial_states + rng.normal(0, 3, (6, 6)) * [1, 1, 1, 0.3, 0.3, 0.3]
        eps = rng.uniform(0.05, 0.8)
        bound = barrier_upper_bound(x_hat, eps, spec, layout)
        for _ in range(5):
            true = barrier_values(ball_samples(x_hat, eps, rng), spec, layout)
            assert np.all(true <= bound + 1e-9), trial


def test_calibrated_constants_bound_fresh_samples(setup):
    """|h_bar(x) - h_bar(x_hat)| <= l_h_bar eps and |r(x) - r(x_hat)| <= l_row eps on the ball."""
    spec, domain, bounds = setup
    rng = np.random.default_rng(99)  # not the calibration seed
    states, layout, sampled = sample_domain(spec, domain, 3000, rng)
    tau = DEFAULT_VESSEL.tau_max * rng.uniform(-1, 1, size=(states.shape[0], 2))
    perturbed = ball_samples(states, EPS, rng)
    # stay inside D: the constants are declared on D only
    keep_agents = domain.contains(perturbed, 0.0) & domain.contains(states, 0.0)
    keep = keep_agents[layout.agent_a] & keep_agents[layout.agent_b]
    l_h_bar, l_row, _, _ = bounds.per_barrier(layout.kind, barrier_radius(states, sampled, layout))
    args = (sampled, layout, DEFAULT_VESSEL, GAMMA, GAIN, SIGMA)
    h_bar_x = barrier_terms(perturbed, *args).h_bar
    h_bar_hat = barrier_terms(states, *args).h_bar
    r_x = row_value(perturbed, tau, *args)
    r_hat = row_value(states, tau, *args)
    finite = np.isfinite(l_row) & keep
    assert finite.sum() > 0.8 * layout.n_barriers * 0.5
    h_ratio = np.abs(h_bar_x - h_bar_hat)[finite] / (l_h_bar[finite] * EPS)
    r_ratio = np.abs(r_x - r_hat)[finite] / (l_row[finite] * EPS)
    print(f"largest change over the ball / the bound: h_bar {h_ratio.max():.3f}, "
          f"row {r_ratio.max():.3f}")
    assert np.all(h_ratio <= 1.0) and np.all(r_ratio <= 1.0)


def test_sampled_data_rate_bounds_the_row_along_the_motion(setup):
    spec, domain, bounds = setup
    rng = np.random.default_rng(5)
    states, layout, sampled = sample_domain(spec, domain, 2000, rng)
    tau = DEFAULT_VESSEL.tau_max * rng.choice([-1.0, 1.0], size=(states.shape[0], 2))
    angle = rng.uniform(-np.pi, np.pi, states.shape[0])
    current = GAMMA * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    args = (sampled, layout, DEFAULT_VESSEL, GAMMA, GAIN, SIGMA)
    # integrate 10 ms with Euler and compare the change of r with rate * time
    h = 1e-3
    x = states.copy()
    r0 = row_value(states, tau, *args)
    for _ in range(10):
        x = x + h * derivative(x, tau, current, DEFAULT_VESSEL)
    _, _, rate, _ = bounds.per_barrier(layout.kind, barrier_radius(states, sampled, layout))
    finite = np.isfinite(rate)
    change = np.abs(row_value(x, tau, *args) - r0)
    assert np.all(change[finite] <= rate[finite] * 10 * h * 1.05)


def test_outside_the_domain_nothing_is_bounded(setup):
    _, _, bounds = setup
    kind = np.array([0, 1, 2, 3])
    l_h_bar, l_row, rate, _ = bounds.per_barrier(kind, np.full(4, 1e3))
    assert np.all(np.isinf(l_h_bar)) and np.all(np.isinf(l_row)) and np.all(np.isinf(rate))
    layout = BarrierLayout(2)
    assert layout.n_barriers == 7


def test_local_rate_bounds_the_row_over_a_held_step_at_the_corners(setup):
    """Fresh samples with half of the speed components at the corners of each speed cell (where
    the rates peak), corner inputs, a random current: over a held step of DT the row moves by at
    most ``M dt`` with ``M`` the table of the cell that ``reach_level`` picks (ratio <= 1)."""
    spec, domain, bounds = setup
    rng = np.random.default_rng(2024)  # not the calibration seed
    worst = 0.0
    for edge in SPEED_EDGES:
        states, layout, sampled = sample_domain(spec, domain.scaled(edge), 1500, rng,
                                                corner_fraction=0.5)
        tau = DEFAULT_VESSEL.tau_max * rng.choice([-1.0, 1.0], size=(states.shape[0], 2))
        angle = rng.uniform(-np.pi, np.pi, states.shape[0])
        current = GAMMA * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        args = (sampled, layout, DEFAULT_VESSEL, GAMMA, GAIN, SIGMA)
        r0 = row_value(states, tau, *args)
        x = states.copy()
        for _ in range(20):
            x = x + DT / 20 * derivative(x, tau, current, DEFAULT_VESSEL)
        level = reach_level(states, 0.0, DT, DEFAULT_VESSEL, domain)
        cell = bounds.speed_cell(level)
        cell = np.maximum(cell[layout.agent_a], cell[layout.agent_b])
        radius = barrier_radius(states, sampled, layout)
        _, _, rate, _ = bounds.per_barrier(layout.kind, radius, cell)
        finite = np.isfinite(rate)  # the top cell's corners reach past D: nothing claimed there
        assert finite.sum() > (300 if edge == SPEED_EDGES[-1] else 1500)
        change = np.abs(row_value(x, tau, *args) - r0)
        ratio = change[finite] / (rate[finite] * DT)
        worst = max(worst, float(ratio.max()))
    print(f"worst ratio of the row change over a held step to M dt: {worst:.3f}")
    assert worst <= 1.0, worst


def test_curvature_table_bounds_fresh_corner_samples_of_every_speed_cell(setup):
    """``H`` (``LipschitzBounds.h_bar_curvature``) is at least the spectral norm of ``h_bar``'s
    Hessian at fresh samples of each speed cell, half of the speed components at the cell's
    corners, in the cell's own table (ratio <= 1); the largest ratio is printed."""
    spec, domain, bounds = setup
    rng = np.random.default_rng(4242)  # not the calibration seed
    worst = 0.0
    for c, edge in enumerate(SPEED_EDGES):
        states, layout, sampled = sample_domain(spec, domain.scaled(edge), 1500, rng,
                                                corner_fraction=0.5)
        curvature = h_bar_curvature(states, sampled, layout, DEFAULT_VESSEL, GAMMA, GAIN, SIGMA)
        *_, table = bounds.per_barrier(layout.kind, barrier_radius(states, sampled, layout),
                                       np.full(layout.n_barriers, c))
        finite = np.isfinite(table)
        assert finite.sum() > 0.5 * layout.n_barriers
        ratio = curvature[finite] / table[finite]
        worst = max(worst, float(ratio.max()))
    print(f"largest ratio of a fresh sample's curvature to H: {worst:.3f}")
    assert worst <= 1.0, worst
