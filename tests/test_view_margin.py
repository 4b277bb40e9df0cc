"""The braking view rows' local sampled-data margin (``shields.rows.margins.view_step_change``)
bounds the row's excess over held steps of the true dynamics, where it is hardest to bound."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import ball_samples

import marine_env
from marine_env.physics import pack_vessel
from marine_env.safety import ANGLE
from marine_env.vessel import DEFAULT_VESSEL, derivative
from shields.rows.lipschitz import (
    SPEED_EDGES,
    SafetyDomain,
    barrier_radius,
    calibrate,
    reach_level,
    row_value,
    sample_domain,
)
from shields.rows.margins import view_step_change

GAMMA, GAIN, SIGMA, DT, SAFETY = 0.5, 2.0, 1e-2, 0.05, 1.5
VESSEL = DEFAULT_VESSEL
DECEL = 0.9 * VESSEL.tau_r_max / VESSEL.m33
MUNK = abs(VESSEL.m11 - VESSEL.m22) / VESSEL.tau_r_max


def local_margins(states, layout, spec, eps: float = 0.0) -> np.ndarray:
    """``view_step_change`` of every view barrier of ``layout`` (nan elsewhere)."""
    out = np.full(layout.n_barriers, np.nan)
    vp, tau_max = pack_vessel(VESSEL), np.asarray(VESSEL.tau_max, dtype=np.float64)
    for m in np.flatnonzero(layout.kind == ANGLE):
        a = layout.agent_a[m]
        out[m] = view_step_change(np.ascontiguousarray(states[a]), np.ascontiguousarray(
            spec.poi[a]), spec.fov_half_angle, GAMMA, spec.view_decel, spec.view_munk, vp,
            tau_max, DT, SAFETY, eps)
    return out


@pytest.mark.parametrize("munk", [0.0, MUNK], ids=["constant", "munk"])
@pytest.mark.parametrize("eps", [0.0, 0.2, 0.5])
def test_local_margin_bounds_the_rows_mean_excess_over_a_held_step(munk, eps):
    """Fresh estimates ``x_hat``, half of the speed components at the corners of each speed cell
    (the fast, turning corners are where the Munk row is steepest), the true state a point of
    the eps-ball around it (on its surface half of the time), inputs on the box's 3 x 3 grid, a
    current of |w| = gamma in a random direction, 20 RK1 sub-steps: the true row's mean change
    over the step from the estimate's, ``r(x(t)) - r(x_hat)``, is at most the local margin at
    ``x_hat``; and at ``eps = 0`` the Munk row's is below the table's ``1/2 M dt`` of the
    state's speed cell on most states in every cell (what it is for)."""
    spec = replace(marine_env.parallel_env().scenario.safety, view_decel=DECEL, view_munk=munk)
    domain = SafetyDomain.for_vessel(VESSEL)
    rng = np.random.default_rng(4242)
    bounds = calibrate(spec, VESSEL, GAMMA, GAIN, SIGMA, domain, 2000, 0, SAFETY, 0.0, DT)
    worst, below = 0.0, []
    for edge in SPEED_EDGES:
        states, layout, sampled = sample_domain(spec, domain.scaled(edge), 400, rng,
                                                corner_fraction=0.5)
        view = layout.kind == ANGLE
        n = states.shape[0]
        tau = VESSEL.tau_max * rng.choice([-1.0, 0.0, 1.0], size=(n, 2))
        angle = rng.uniform(-np.pi, np.pi, n)
        current = GAMMA * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        args = (sampled, layout, VESSEL, GAMMA, GAIN, SIGMA)
        r0 = row_value(states, tau, *args)
        x, mean = ball_samples(states, eps, rng), np.zeros(layout.n_barriers)
        for _ in range(20):
            x = x + DT / 20 * derivative(x, tau, current, VESSEL)
            mean += np.abs(row_value(x, tau, *args) - r0) / 20
        margin = local_margins(states, layout, sampled, eps)
        worst = max(worst, float(np.max(mean[view] / margin[view])))
        cell = bounds.speed_cell(reach_level(states, 0.0, DT, VESSEL, domain), clamp=True)
        _, _, rate, _ = bounds.per_barrier(layout.kind, barrier_radius(states, sampled, layout),
                                        cell[layout.agent_a])
        finite = view & np.isfinite(rate)
        below.append(float(np.mean(margin[finite] < 0.5 * rate[finite] * DT)))
    print(f"worst mean excess / local margin: {worst:.3f}; share below the table: {below}")
    assert worst <= 1.0, worst
    if munk and eps == 0.0:  # the constant row's table is cheap at slow speeds; the stage
        assert min(below) > 0.5, below  # takes the lower
