"""The braking view barrier (``shields.rows.rd2``): the mechanism it removes and its viability."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from marine_env.safety import BarrierLayout, SafetySpec, wrap_angle
from marine_env.vessel import DEFAULT_VESSEL, rk4_step
from shields import ShieldConfig
from shields.rows.rd2 import VIEW_LEAD, barrier_terms

ALPHA = np.pi / 3
DECEL = 0.9 * DEFAULT_VESSEL.tau_r_max / DEFAULT_VESSEL.m33  # ShieldConfig's default
LAYOUT = BarrierLayout(1)
ANGLE_ROW = 1  # [h_R, h_phi, h_c] for one agent


def spec(decel: float) -> SafetySpec:
    return SafetySpec(goals=np.zeros((1, 2)), poi=np.array([[10.0, 0.0]]), fov_radius=22.0,
                      fov_half_angle=ALPHA, safety_distance=1.0, goal_level=0.1, c1=0.3, c2=0.5,
                      goal_blend_radius=0.5, keep_off=2.0, view_decel=decel)


def view_h_bar(state, decel, gamma=0.0):
    return barrier_terms(state[None], spec(decel), LAYOUT, DEFAULT_VESSEL, gamma, 1.0,
                         1e-2).h_bar[ANGLE_ROW]


def heading_error(state):
    return wrap_angle(np.arctan2(-state[1], 10.0 - state[0]) - state[2])


def error_rate(state):
    """``e_dot = theta_dot - r`` (no current)."""
    dx, dy = 10.0 - state[0], -state[1]
    c, s = np.cos(state[2]), np.sin(state[2])
    xd, yd = state[3] * c - state[4] * s, state[3] * s + state[4] * c
    return (dy * xd - dx * yd) / (dx * dx + dy * dy) - state[5]


def peak_error_under_full_braking(state, seconds=4.0, dt=0.01):
    """Largest |e| reached when the yaw moment brakes the heading error's rate at its bound
    (``tau_r = sign(e_dot) tau_r_max`` raises ``r`` against it) until that rate changes sign."""
    x, peak = state[None].copy(), abs(heading_error(state))
    direction = np.sign(error_rate(state)) or 1.0
    tau = np.array([[0.0, direction * DEFAULT_VESSEL.tau_r_max]])
    still = lambda t, s: np.zeros((len(s), 2))  # noqa: E731
    for _ in range(int(seconds / dt)):
        x = rk4_step(x, tau, still, 0.0, dt, DEFAULT_VESSEL)
        peak = max(peak, abs(heading_error(x[0])))
        if np.sign(error_rate(x[0])) != direction:  # the turn has stopped
            return peak
    raise AssertionError(f"the turn did not stop within {seconds} s from {state}")


def test_braking_value_at_rest_is_the_angle_margin():
    """At rest ``e_stop = e``: ``h_bar = phi(e) - phi(alpha - b(gamma / rho))`` (rd2 docstring),
    computed here independently."""
    gamma, psi = 0.3, 0.4
    state = np.array([0.0, 0.0, psi, 0.0, 0.0, 0.0])
    s2, rho = 0.5**2, 10.0
    c = gamma / rho
    alpha_eff = ALPHA - c * np.sqrt(c * c + VIEW_LEAD**2) / (2 * DECEL)
    expected = np.sqrt(psi**2 + s2) - np.sqrt(alpha_eff**2 + s2)
    assert view_h_bar(state, DECEL, gamma) == pytest.approx(expected, rel=1e-12)


def test_paper_first_level_admits_a_spin_no_yaw_moment_can_stop():
    """A state the paper's first level misjudges (as a held-out PPO episode met it crossing
    ``e = 0``): POI dead ahead, surging at 1.1 m/s, sway -0.25 m/s, spinning at 2 rad/s.
    The paper's first level (``2 e e_dot + k (e^2 - alpha^2)``) calls it safe, yet braking at the
    yaw bound from there (against the Munk moment ``(m11 - m22) u v / m33``) overshoots the
    cone; the braking form rejects the state."""
    state = np.array([0.0, 0.0, 0.0, 1.1, -0.25, 2.0])
    assert view_h_bar(state, 0.0) < -1.0  # paper form: deep inside
    assert peak_error_under_full_braking(state) > ALPHA  # ... but not viable
    assert view_h_bar(state, DECEL) > 0.0  # braking form: outside


def test_states_the_braking_form_admits_can_be_stopped_inside_the_cone():
    """Viability: from random states in the cone with ``h_bar <= 0`` (moving away from the point
    at up to the yaw rates a vessel reaches), braking at the yaw bound keeps ``|e| <= alpha``."""
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 200:
        state = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-ALPHA, ALPHA),
                          rng.uniform(-0.3, 1.2), rng.uniform(-0.2, 0.2), rng.uniform(-2, 2)])
        if view_h_bar(state, DECEL) > 0.0 or abs(heading_error(state)) > ALPHA:
            continue
        checked += 1
        assert peak_error_under_full_braking(state) <= ALPHA, state


MUNK = abs(DEFAULT_VESSEL.m11 - DEFAULT_VESSEL.m22) / DEFAULT_VESSEL.tau_r_max  # the filter's


def test_munk_aware_braking_admits_only_states_it_can_stop():
    """Fast and sliding (|u| up to 1.4 m/s, |v| up to 0.4 m/s: a vessel reversing out of a
    pair row's recovery): the Munk moment ``(m11 - m22) u v`` takes up to
    half the yaw moment, and the constant deceleration admits states whose turn full braking
    cannot stop inside the cone; the Munk-aware deceleration (``view.munk``) admits none."""
    rng = np.random.default_rng(11)
    admitted, overshoot = {0.0: 0, MUNK: 0}, {0.0: 0, MUNK: 0}
    while admitted[MUNK] < 1500:
        state = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-ALPHA, ALPHA),
                          rng.uniform(-1.3, 1.4), rng.uniform(-0.4, 0.4), rng.uniform(-2, 2)])
        if abs(heading_error(state)) > ALPHA:
            continue
        over = peak_error_under_full_braking(state) > ALPHA
        for munk in admitted:
            sp = replace(spec(DECEL), view_munk=munk)
            if barrier_terms(state[None], sp, LAYOUT, DEFAULT_VESSEL, 0.0, 1.0,
                             1e-2).h_bar[ANGLE_ROW] <= 0.0:
                admitted[munk] += 1
                overshoot[munk] += over
    assert overshoot[0.0] >= 1  # the mechanism: constant braking is not viable here
    assert overshoot[MUNK] == 0
    assert admitted[MUNK] >= 0.85 * admitted[0.0]  # not a blanket: most states stay admitted


def test_munk_aware_braking_is_the_filter_option():
    from marine_env import parallel_env
    from shields import Shield
    on = Shield(parallel_env(noise="uniform", eps=0.2), view_munk=None)  # on at eps <= 0.25
    off = Shield(parallel_env())  # the default
    above = Shield(parallel_env(noise="uniform", eps=0.5), view_munk=None)
    forced = Shield(parallel_env(noise="uniform", eps=0.5), view_munk=True)
    assert on.core.spec.view_munk == pytest.approx(MUNK) and off.core.spec.view_munk == 0.0
    assert above.core.spec.view_munk == 0.0 and forced.core.spec.view_munk == pytest.approx(MUNK)
    with pytest.raises(ValueError, match=r"ShieldConfig\.view\.munk=1"):
        ShieldConfig(view={"munk": 1})


def test_view_barrier_options_are_validated():
    assert ShieldConfig().view.barrier == "braking"
    with pytest.raises(ValueError, match=r"ShieldConfig\.view\.barrier='cone'"):
        ShieldConfig(view={"barrier": "cone"})
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"ShieldConfig\.view\.decel="):
            ShieldConfig.from_options({"view_decel": bad})
    assert replace(spec(0.0), view_decel=1.0).view_decel == 1.0
