"""shields.rows.clf and the CLF parts of shields.rows.rd2: the sampled-data FxT-CLF row."""

import re
from dataclasses import replace

import numpy as np
import pytest

import marine_env
from agents import ZeroPolicy, metrics
from marine_env.physics import integrate_step, pack_vessel
from marine_env.safety import clf_geometry
from marine_env.scenarios import paper
from marine_env.vessel import DEFAULT_VESSEL as VESSEL
from marine_env.vessel import drift, input_matrix
from shields import Shield
from shields.config import ShieldConfig
from shields.resolved import resolve
from shields.rows.clf import clf_rows, fixed_time_clf_rows, row_value
from shields.rows.rd2 import clf_terms

SPEC = paper().safety


def _states(seed):
    rng = np.random.default_rng(seed)
    x = paper().initial_states.copy()
    x[:, :2] += rng.uniform(-6.0, 6.0, (4, 2))
    x[:, 2] += rng.uniform(-1.0, 1.0, 4)
    x[:, 3:] = rng.uniform(-0.8, 0.8, (4, 3))
    return x


def _v_dot(x, tau):
    _, grad = clf_geometry(x, SPEC)
    return np.sum(grad * (drift(x, VESSEL) + np.einsum("nij,nj->ni", input_matrix(x, VESSEL),
                                                        tau)), axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_second_order_terms_match_finite_differences(seed):
    """lg2_V (the tau-linear part of V_ddot) and the drift's own-velocity terms, against central
    differences of V_dot along the flow and of the drift."""
    x, h = _states(seed), 1e-6
    terms = clf_terms(x, SPEC, VESSEL, 0.0)

    def v_ddot(tau):
        flow = drift(x, VESSEL) + np.einsum("nij,nj->ni", input_matrix(x, VESSEL), tau)
        return (_v_dot(x + h * flow, tau) - _v_dot(x - h * flow, tau)) / (2 * h)

    for c, (col, mass) in enumerate(((3, VESSEL.m11), (5, VESSEL.m33))):
        unit = np.zeros((4, 2))
        unit[:, c] = 1.0
        np.testing.assert_allclose(terms.lg2_v[:, c], (v_ddot(unit) - v_ddot(-unit)) / 2,
                                   rtol=1e-5, atol=1e-7)
        quadratic = (v_ddot(unit) + v_ddot(-unit)) / 2 - v_ddot(0 * unit)
        np.testing.assert_allclose(quadratic, 1.0 / mass**2, rtol=1e-4)  # unit Hessian in u, r
        np.testing.assert_allclose(terms.drift_nu[:, c], drift(x, VESSEL)[:, col])
        step = np.zeros_like(x)
        step[:, col] = 1e-6
        rate = (drift(x + step, VESSEL)[:, col] - drift(x - step, VESSEL)[:, col]) / 2e-6
        np.testing.assert_allclose(terms.damping_nu[:, c], -rate, rtol=1e-6, atol=1e-8)


def _held(x, tau, horizon, dt=0.05):
    """The true state after holding ``tau`` for ``horizon`` s (no current), the env's RK4."""
    vp, geo, none = pack_vessel(VESSEL), np.zeros(4 + 2 * len(x)), np.zeros((0, 2), np.int64)
    for _ in range(int(round(horizon / dt))):
        x = integrate_step(x, tau, vp, 0, 0.0, 0.0, np.zeros(2), geo, none, 0.0, dt, 2,
                           np.full(3 * len(x), -np.inf))
    return x


@pytest.mark.parametrize("horizon, bound", [(0.05, 0.01), (1.0, 0.45), (4.0, 3.0)])
def test_sampled_row_predicts_what_a_held_input_does(horizon, bound):
    """The row's tau-dependent part (lg tau + 1/2 q a^2) against the true change of V over the
    horizon with the input held, less the change with no input, over 80 agent samples: the median
    relative error is small for a short horizon and within ``bound`` at H = 4 s (measured 0.002,
    0.34, 2.3). The second-order term of the motion the thrust causes is averaged over the damped
    response ``phi_c(t) g tau``: its undamped Taylor form ``H/2`` overstated it, 0.50 at 1 s and
    8.6 at 4 s (the surge's damping rate is 1-1.5 /s), so the row credited a small thrust with
    the decrease of a large one."""
    rng = np.random.default_rng(5)
    errors = []
    for _ in range(20):
        x = paper().initial_states.copy()
        x[:, :2] += rng.uniform(-6, 6, (4, 2))
        x[:, 2] += rng.uniform(-1, 1, 4)
        x[:, 3] = rng.uniform(0.0, 1.0, 4)
        x[:, 4:] = rng.uniform(-0.3, 0.3, (4, 2))
        terms = clf_terms(x, SPEC, VESSEL, 0.0)
        rows = fixed_time_clf_rows(terms, SPEC.goal_level, 0.0, 0.1, 1.5, 0.5, "sampled", horizon,
                                   VESSEL.tau_max, VESSEL.input_gain)
        a = rng.uniform(-1, 1, (4, 2))
        true = (clf_geometry(_held(x, a * VESSEL.tau_max, horizon), SPEC)[0]
                - clf_geometry(_held(x, 0 * a, horizon), SPEC)[0]) / horizon
        predicted = (row_value(rows, terms, a, VESSEL.tau_max)
                     - row_value(rows, terms, 0 * a, VESSEL.tau_max))
        errors.append(np.abs(predicted - true) / (np.abs(true) + 1e-3))
    assert np.median(np.concatenate(errors)) < bound


def test_sampled_row_tends_to_the_paper_row_as_the_horizon_vanishes():
    terms = clf_terms(_states(3), SPEC, VESSEL, 0.3)
    args = (SPEC.goal_level, 0.1, 0.1, 1.5, 0.5)
    paper_row = fixed_time_clf_rows(terms, *args)
    sampled = fixed_time_clf_rows(terms, *args, "sampled", 1e-7, VESSEL.tau_max,
                                  VESSEL.input_gain)
    np.testing.assert_allclose(sampled.lg, paper_row.lg, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(sampled.rhs, paper_row.rhs, atol=1e-6)
    assert np.all(sampled.curvature < 1e-5) and paper_row.curvature is None
    np.testing.assert_array_equal(paper_row.rhs, clf_rows(terms, *args)[0])
    with pytest.raises(ValueError, match="clf_row"):
        fixed_time_clf_rows(terms, *args, "quadratic")


def test_the_qp_answer_meets_the_exact_quadratic_row():
    """The tangent cuts plus their gap margin imply the quadratic row: the applied action meets
    it with the slack the QP chose, at every step where no fallback acted."""
    env = Shield(marine_env.parallel_env(current="constant", gamma=0.3, max_time=6.0),
                 clf_row="sampled")
    observations, _ = env.reset(seed=1)
    core, checked = env.core, 0
    while env.agents:
        x_hat = env.unwrapped.x_hat.copy()
        clf = env.rows(x_hat).clf
        c, m = core.resolved, core.model
        goal = fixed_time_clf_rows(clf, SPEC.goal_level, m.eps, c.fxt_gain, *c.fxt_exponents,
                                   "sampled", c.clf_horizon, m.action_scale,
                                   m.vessel.input_gain, c.clf_grid)
        paper_rhs, _ = clf_rows(clf, SPEC.goal_level, m.eps, c.fxt_gain, *c.fxt_exponents)
        observations, _, _, _, _ = env.step(ZeroPolicy().predict(observations))
        report = env.last_report
        if report.fallback != "none":
            continue
        lhs = row_value(goal, clf, report.applied, m.action_scale)
        bound = report.delta_clf * goal.v_hat + paper_rhs + clf.lf_v + clf.push_v
        assert np.all(lhs <= bound + 1e-5 * (1 + np.abs(bound)))
        checked += 1
    assert checked > 100


def test_sampled_row_ends_the_limit_cycle_of_the_paper_row():
    """gamma = 0.3, constant current, exact estimate: the paper's row flips the surge between the
    bounds on a large share of the agent-steps; the sampled row does not."""
    chatter = {}
    for row in ("paper", "sampled"):
        env = Shield(marine_env.parallel_env(current="constant", gamma=0.3, max_time=20.0),
                     clf_row=row)
        observations, _ = env.reset(seed=2)
        applied = []
        while env.agents:
            observations, _, _, _, _ = env.step(ZeroPolicy().predict(observations))
            applied.append(env.last_report.applied.copy())
        chatter[row] = metrics.chatter_fraction(np.array(applied))
    assert chatter["paper"] > 0.2
    assert chatter["sampled"] < 0.05


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_the_default_row_is_sampled_up_to_eps_0_25_centralized_and_the_papers_else(mode):
    """``goal.row=None`` (the default) keys the row on the declared ``eps`` and the mode: the QP
    carries the sampled row's tangent cuts and its right-hand side at eps <= 0.25 in
    centralized mode, none of them above or in decentralized mode."""
    def row_at(config, eps):
        return resolve(config, eps=eps, dt=0.1, t_bar=10.0, h_bar_gain=1.0,
                       uniform_current=False).clf_row

    assert ShieldConfig().goal.row is None
    assert row_at(ShieldConfig(), 0.25) == "sampled"
    assert row_at(ShieldConfig(), 0.3) == "paper"
    assert row_at(ShieldConfig(mode="decentralized"), 0.0) == "paper"
    assert row_at(ShieldConfig(goal={"row": "paper"}), 0.0) == "paper"
    assert row_at(ShieldConfig(mode="decentralized", goal={"row": "sampled"}), 0.2) == "sampled"
    low = "sampled" if mode == "centralized" else "paper"
    for eps, row in ((0.0, low), (0.2, low), (0.5, "paper")):
        env = Shield(marine_env.parallel_env(eps=eps, noise="uniform" if eps else "none"),
                     mode=mode)
        env.reset(seed=3)
        core = env.core
        assert core.resolved.clf_row == row
        assert (core.structure.n_cut_rows > 0) == (row == "sampled")
        forced = Shield(marine_env.parallel_env(eps=eps, noise="uniform" if eps else "none"),
                        mode=mode, clf_row=row)
        forced.reset(seed=3)
        for _ in range(5):
            actions = {a: np.zeros(2) for a in env.agents}
            env.step(actions)
            forced.step(actions)
            np.testing.assert_array_equal(env.last_report.applied, forced.last_report.applied)
    sampled = Shield(marine_env.parallel_env(eps=0.2, noise="uniform"), mode=mode,
                     clf_row="sampled")  # forced, in either mode
    sampled.reset(seed=3)
    assert sampled.core.resolved.clf_row == "sampled" and sampled.core.structure.n_cut_rows > 0


@pytest.mark.parametrize("options", [{"goal.row": "linear"}, {"goal.horizon": 0.0},
                                     {"goal.horizon": np.nan}, {"goal.grid": 1},
                                     {"goal.grid": 2.5}, {"goal.grid": True}])
def test_bad_clf_options_raise(options):
    with pytest.raises(ValueError, match=re.escape(f"ShieldConfig.{next(iter(options))}=")):
        ShieldConfig.from_options(options)


def _holding_station(rho, w):
    """Vessels at rest over ground a distance ``rho`` from agent 0's goal, facing it, against a
    current ``w`` straight away from the goal: water-relative surge ``w``, no sway or yaw."""
    n = len(rho)
    spec = replace(SPEC, goals=np.repeat(SPEC.goals[:1], n, axis=0),
                   poi=np.repeat(SPEC.poi[:1], n, axis=0))
    x = np.zeros((n, 6))
    x[:, 0] = spec.goals[0, 0] - rho
    x[:, 1] = spec.goals[0, 1]
    x[:, 3] = w
    return clf_geometry(x, spec)


@pytest.mark.parametrize("w", [0.15, 0.3, 0.5])
def test_the_reach_bounds_of_the_readme_hold_for_the_clf_of_the_code(w):
    """The figures the README gives for the reach under a current, from the CLF as coded: the
    least V over station-keeping states is w^2 / (2 (1 + c1^2)) at rho = c1 w / (1 + c1^2) (the
    holding bound), and the CLF's own equilibrium (velocity errors zero, u = c1 rho = w) lies at
    V = 1/2 (w / c1)^2 with dV/du = 0 there (no row linear in tau asks for more)."""
    c1 = SPEC.c1
    rho = np.linspace(0.6, 1.4, 4001) * c1 * w / (1 + c1**2)
    v, _ = _holding_station(rho, w)
    assert np.argmin(v) not in (0, len(v) - 1)
    np.testing.assert_allclose(v.min(), w**2 / (2 * (1 + c1**2)), rtol=1e-6)
    np.testing.assert_allclose(rho[np.argmin(v)], c1 * w / (1 + c1**2), rtol=1e-3)
    v_eq, grad = _holding_station(np.array([w / c1]), w)
    np.testing.assert_allclose(v_eq, 0.5 * (w / c1) ** 2, rtol=1e-9)
    np.testing.assert_allclose(grad[:, 3:], 0.0, atol=1e-12)
