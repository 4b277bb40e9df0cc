"""Vessel dynamics: the compiled RK4 kernel against an independent high-accuracy integrator, exact
rest, dissipation of the drag, kernel vs numpy derivative, parameter validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from marine_env import physics
from marine_env.disturbances import Current
from marine_env.physics import CURRENT_IDS, integrate_step, pack_vessel
from marine_env.safety import BarrierLayout
from marine_env.scenarios import SCENARIOS
from marine_env.vessel import (
    DEFAULT_VESSEL,
    PAPER_AS_PRINTED,
    VesselParams,
    derivative,
    rk4_step,
)

# Tolerance of the compiled RK4 (h = 0.01 s, 500 sub-steps) against DOP853 at rtol = atol = 1e-10
# over 5 s: the RK4 global error is O(h^4) ~ 1e-8 for this smooth, slow model.
RK4_VS_REFERENCE_TOL = 1e-6


def _kernel_args(n_agents: int):
    """Barrier bookkeeping the kernel also fills (irrelevant for the currents tested here)."""
    layout = BarrierLayout(n_agents)
    geo = np.concatenate([[1.0, 22.0, np.pi / 3], np.zeros(2 * n_agents)])
    worst = np.full(layout.n_barriers, -np.inf)
    return layout, geo, worst


def _integrate_kernel(states, tau, params, model, gamma, direction, phase, t0, dt, substeps):
    n = states.shape[0]
    layout, geo, worst = _kernel_args(n)
    return integrate_step(np.ascontiguousarray(states, dtype=np.float64),
                          np.ascontiguousarray(tau, dtype=np.float64), pack_vessel(params),
                          CURRENT_IDS[model], float(gamma), float(direction),
                          np.asarray(phase, dtype=np.float64), geo, layout.pairs, float(t0),
                          float(dt), int(substeps), worst)


def _random_states(rng, n, pos=5.0, vel=1.0):
    states = np.empty((n, 6))
    states[:, :2] = rng.uniform(-pos, pos, (n, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, n)
    states[:, 3:5] = rng.uniform(-vel, vel, (n, 2))
    states[:, 5] = rng.uniform(-vel, vel, n)
    return states


def _reference(states0, tau, current_fn, params, t_end):
    """DOP853 solution of the numpy model ``vessel.derivative`` (independent of the kernel)."""
    n = states0.shape[0]

    def rhs(t, y):
        s = y.reshape(n, 6)
        return derivative(s, tau, current_fn(t, s), params).ravel()

    sol = solve_ivp(rhs, (0.0, t_end), states0.ravel(), method="DOP853", rtol=1e-10, atol=1e-10)
    assert sol.success, sol.message
    return sol.y[:, -1].reshape(n, 6)


def test_rk4_matches_dop853_constant_control_constant_current(rng):
    n, gamma, direction = 3, 0.4, 0.7
    states0 = _random_states(rng, n)
    tau = rng.uniform(-1, 1, (n, 2)) * DEFAULT_VESSEL.tau_max
    w = gamma * np.array([np.cos(direction), np.sin(direction)])

    def const_current(_t, s):
        return np.tile(w, (s.shape[0], 1))

    t_end = 5.0
    expected = _reference(states0, tau, const_current, DEFAULT_VESSEL, t_end)
    got = _integrate_kernel(states0, tau, DEFAULT_VESSEL, "constant", gamma, direction,
                            np.zeros(2), 0.0, t_end, 500)
    err = np.abs(got - expected).max()
    assert err < RK4_VS_REFERENCE_TOL, f"RK4 kernel off DOP853 by {err:.3e}"
    # the motion is not trivial: the state moved by much more than the tolerance
    assert np.abs(expected - states0).max() > 1.0


def test_rk4_env_step_chain_matches_dop853(rng):
    """The kernel chained as the env uses it (t0 advancing, several calls) stays on the reference
    also for the time- and space-varying currents (which read t and the sub-step state)."""
    n, gamma = 2, 0.5
    states0 = _random_states(rng, n)
    tau = rng.uniform(-1, 1, (n, 2)) * DEFAULT_VESSEL.tau_max
    for model in ("constant", "time_varying", "field"):
        current = Current(model, gamma, SCENARIOS["head_on"]().safety)
        current.reset(np.random.default_rng(3))
        expected = _reference(states0, tau, current, DEFAULT_VESSEL, 5.0)
        s, dt = states0.copy(), 0.05
        for k in range(100):
            s = _integrate_kernel(s, tau, DEFAULT_VESSEL, model, gamma, current.direction,
                                  current.phase, k * dt, dt, 5)
        err = np.abs(s - expected).max()
        assert err < RK4_VS_REFERENCE_TOL, f"{model}: RK4 kernel off DOP853 by {err:.3e}"


def test_kernel_matches_numpy_rk4_step(rng):
    n = 4
    states = _random_states(rng, n)
    tau = rng.uniform(-1, 1, (n, 2)) * DEFAULT_VESSEL.tau_max
    current = Current("field", 0.3, SCENARIOS["paper"]().safety)
    current.reset(np.random.default_rng(0))
    expected = rk4_step(states, tau, current, 1.3, 0.02, DEFAULT_VESSEL)
    got = _integrate_kernel(states, tau, DEFAULT_VESSEL, "field", 0.3, current.direction,
                            current.phase, 1.3, 0.02, 1)
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("params", [DEFAULT_VESSEL, PAPER_AS_PRINTED])
def test_rest_stays_exactly_at_rest(rng, params):
    n = 3
    states = np.zeros((n, 6))
    states[:, :2] = rng.uniform(-5, 5, (n, 2))
    states[:, 2] = rng.uniform(-np.pi, np.pi, n)
    s = states.copy()
    for k in range(200):
        s = _integrate_kernel(s, np.zeros((n, 2)), params, "none", 0.0, 0.0, np.zeros(2),
                              k * 0.05, 0.05, 2)
    assert np.array_equal(s, states)


def _kinetic_energy(s, p):
    return 0.5 * (p.m11 * s[:, 3] ** 2 + p.m22 * s[:, 4] ** 2 + p.m33 * s[:, 5] ** 2)


@pytest.mark.parametrize("seed", range(5))
def test_drag_only_dissipates(seed):
    rng = np.random.default_rng(seed)
    p = DEFAULT_VESSEL
    n = 4
    s = _random_states(rng, n, vel=1.5)
    energy = _kinetic_energy(s, p)
    e0 = energy.copy()
    for k in range(400):  # 20 s at the env's dt with its default sub-steps
        s = _integrate_kernel(s, np.zeros((n, 2)), p, "none", 0.0, 0.0, np.zeros(2),
                              k * 0.05, 0.05, 2)
        new = _kinetic_energy(s, p)
        assert np.all(new <= energy * (1 + 1e-12)), f"energy grew at step {k}: {energy} -> {new}"
        energy = new
    assert np.all(energy < e0)  # and it really dissipated


def test_numba_derivative_matches_numpy(rng):
    for params in (DEFAULT_VESSEL, PAPER_AS_PRINTED):
        for _ in range(20):
            n = int(rng.integers(1, 6))
            s = _random_states(rng, n, pos=20.0, vel=3.0)
            tau = rng.uniform(-1, 1, (n, 2)) * params.tau_max
            w = rng.uniform(-1, 1, (n, 2))
            out = np.empty((n, 6))
            physics.derivative_kernel(s, tau, w, pack_vessel(params), out)
            np.testing.assert_allclose(out, derivative(s, tau, w, params), rtol=1e-12,
                                       atol=1e-12)


def test_numpy_derivative_is_the_model():
    """Hand-computed case: the case-study equations at one state."""
    p = DEFAULT_VESSEL
    psi, u, v, r = 0.3, 0.8, -0.2, 0.1
    s = np.array([[1.0, 2.0, psi, u, v, r]])
    tau, w = np.array([[3.0, 0.4]]), np.array([[0.1, -0.05]])
    expected = [
        u * np.cos(psi) - v * np.sin(psi) + 0.1,
        u * np.sin(psi) + v * np.cos(psi) - 0.05,
        r,
        (p.m22 * v * r + p.x_u * u + p.x_uu * abs(u) * u + 3.0) / p.m11,
        (-p.m11 * u * r + p.y_v * v + p.y_vv * abs(v) * v) / p.m22,
        ((p.m11 - p.m22) * u * v + p.n_r * r + p.n_rr * abs(r) * r + 0.4) / p.m33,
    ]
    np.testing.assert_allclose(derivative(s, tau, w, p)[0], expected, rtol=1e-14)


@pytest.mark.parametrize("field,value", [
    ("m11", 0.0), ("m22", -1.0), ("m33", np.nan), ("tau_u_max", 0.0), ("tau_r_max", np.inf),
    ("x_u", 1.0), ("x_uu", 0.1), ("y_v", np.nan), ("y_vv", 2.0), ("n_r", 1e-3), ("n_rr", np.inf),
])
def test_vessel_params_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        VesselParams(**{field: value})


def test_default_and_paper_as_printed_differ_only_in_m33():
    diff = {f.name for f in dataclasses.fields(VesselParams)
            if getattr(DEFAULT_VESSEL, f.name) != getattr(PAPER_AS_PRINTED, f.name)}
    assert diff == {"m33"}
    assert DEFAULT_VESSEL.m33 == 1.536
    assert PAPER_AS_PRINTED.m33 == 1536.0


def test_terminal_speeds_balance_drag():
    p = DEFAULT_VESSEL
    u, r = p.terminal_speeds()
    assert u > 0 and r > 0
    assert p.x_u * u + p.x_uu * u * u + p.tau_u_max == pytest.approx(0.0, abs=1e-9)
    assert p.n_r * r + p.n_rr * r * r + p.tau_r_max == pytest.approx(0.0, abs=1e-9)


# BUG (marine_env/vessel.py, VesselParams.__post_init__, lines ~38-47): a non-numeric value makes
# ``np.isfinite`` raise numpy's TypeError, which does not name the field. Expected: ValueError
# naming the field, like every other bad value.
@pytest.mark.parametrize("field,value", [("m11", "5.5"), ("x_u", None)])
def test_vessel_params_non_numeric_raises_value_error(field, value):
    try:
        VesselParams(**{field: value})
    except ValueError as err:
        assert field in str(err)
    except Exception as err:  # noqa: BLE001 - the bug: any other exception type
        pytest.fail(f"BUG: VesselParams({field}={value!r}) raised {type(err).__name__}: {err} "
                    f"(expected ValueError naming VesselParams.{field})")
    else:
        pytest.fail(f"BUG: VesselParams accepted {field}={value!r}")
