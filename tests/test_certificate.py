"""The certificate and the row margins on hand-built inputs, and the reach of one step."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.safety import ANGLE, PAIR
from marine_env.vessel import DEFAULT_VESSEL, derivative
from shields.certificate import certificate
from shields.rows.lipschitz import SPEED_EDGES, SafetyDomain, reach_level
from shields.rows.margins import MARGIN_CODES, row_margins

ONE = np.array([0])


def certify(lf=-1.0, lg=(0.1, 0.0, 0.0, 0.0), push=0.2, margin=0.3, s=-0.5, h_hat=-1.0, dk=1.0,
            tau=(2.0, 0.0), in_domain=True, dt=0.05):
    """One single-agent barrier: row = lf + push + margin + lg . tau <= -dk s."""
    out = np.empty(1, dtype=bool)
    certificate(np.array([lf]), np.array([lg], float), np.array([push]), np.array([margin]),
                np.array([s]), np.array([h_hat]), np.array([dk]), np.array([tau], float),
                np.array([in_domain]), ONE, ONE, np.array([False]), dt, out)
    return out[0]


def test_certificate_accepts_a_step_that_meets_every_condition():
    # row = -1 + 0.2 + 0.3 + 0.2 = -0.3 <= -dk s = 0.5
    assert certify()


@pytest.mark.parametrize("change", [
    {"tau": (20.0, 0.0)},  # row = 1.5 > 0.5: the applied action breaks the row
    {"margin": 1.2},  # the same with the margin: row = 0.6 > 0.5
    {"h_hat": 1e-3},  # the eps-ball leaves {h <= 0}
    {"s": 1e-3},  # h_bar + l eps > 0
    {"dk": -0.1},  # a negative gain
    {"dk": 21.0},  # dk dt > 1
    {"in_domain": False},  # the step can leave the declared domain
])
def test_certificate_rejects_each_broken_condition(change):
    assert not certify(**change)


def test_certificate_row_is_an_inequality_not_an_equality():
    # row exactly at the bound (within tolerance) passes, 1e-3 beyond it fails
    assert certify(margin=1.1)  # row = 0.5 = -dk s
    assert not certify(margin=1.101)


def margins(eps=0.1, dt=0.05, mode="paper", sampled=True, cell=0, radius=3.0, grad_norm=2.0,
            first_bin=0, curvature=3.0, pair=False, share=1.0):
    tables = np.zeros((4, 4, 2, 4))
    tables[0], tables[1], tables[2], tables[3] = 5.0, 7.0, 40.0, curvature  # l_h_bar, l_row, M, H
    tables[:, :, -1, :] = np.inf
    tables[:, :, :, -1] = np.inf
    tables[:, :, :, :first_bin] = np.inf  # radii below the calibrated domain
    finite = np.empty((2, 4, 2), dtype=np.int64)
    finite[0], finite[1] = first_bin, 2
    finite[:, :, -1] = 3
    return row_margins(np.array([-1.0]), np.array([0.5]), np.array([0.25]),
                       np.array([grad_norm]), np.array([PAIR if pair else ANGLE]),
                       np.array([radius]), np.array([cell]), tables, finite, 2.0, eps, dt,
                       MARGIN_CODES[mode], share, sampled)


def test_paper_margin_shifts_h_bar_by_the_local_gradient_and_adds_half_m_dt():
    rhs, h_bar_hat, certified, s, margin, paper_margin, paper_hat = margins()
    assert h_bar_hat[0] == pytest.approx(-1.0 + 0.1 * 2.0)
    assert paper_margin[0] == margin[0] and paper_hat[0] == h_bar_hat[0]
    assert margin[0] == pytest.approx(0.5 * 40.0 * 0.05)
    assert rhs[0] == pytest.approx(-0.5 - 0.25 - 1.0)
    assert certified[0] == pytest.approx(7.0 * 0.1 + 1.0) and s[0] == pytest.approx(-0.5)


@pytest.mark.parametrize("mode", ["paper", "full", "local"])
def test_below_the_calibrated_radii_the_qp_keeps_the_nearest_bins_margins(mode):
    """A pair at contact sits in bins the calibration cannot fill (below 0.8 d_s, widened by a
    step's motion): nothing is certified there, but the QP's margins are those of the first
    calibrated bin, not 0 (the held step's drift let a pair creep into contact)."""
    near = margins(mode=mode, radius=1.0, first_bin=2)  # bin 0: inf in the tables
    calibrated = margins(mode=mode, radius=4.0, first_bin=2)  # bin 2
    assert np.isinf(near[2][0]) and np.isfinite(calibrated[2][0])  # certified margin
    assert near[4][0] == pytest.approx(calibrated[4][0]) and near[4][0] > 0  # QP margin
    assert near[1][0] == pytest.approx(calibrated[1][0])  # h_bar_hat
    assert near[0][0] == pytest.approx(calibrated[0][0])  # rhs


def test_full_margin_uses_the_lipschitz_constants():
    rhs, h_bar_hat, _, _, margin, *_ = margins(mode="full")
    assert h_bar_hat[0] == pytest.approx(-1.0 + 5.0 * 0.1)
    assert margin[0] == pytest.approx(7.0 * 0.1 + 1.0)
    _, _, _, _, margin, *_ = margins(mode="full", sampled=False)
    assert margin[0] == pytest.approx(0.7)


@pytest.mark.parametrize("pair", [False, True])
def test_local_margin_shifts_h_bar_by_the_smaller_of_its_two_ball_bounds(pair):
    """``local``: ``min(l_h_bar eps, eps |grad| + c H eps^2)`` with ``c = 1`` for a pair (its
    joint displacement is up to ``sqrt(2) eps``) and ``1/2`` for one agent, in ``h_bar_hat``
    and in the certificate's ``s``; the row margin is ``full``'s."""
    c = 1.0 if pair else 0.5
    _, h_bar_hat, certified, s, margin, paper_margin, paper_hat = margins(mode="local", pair=pair)
    assert paper_margin[0] == pytest.approx(1.0) and paper_hat[0] == pytest.approx(-0.8)
    taylor = 0.1 * 2.0 + c * 3.0 * 0.01
    assert h_bar_hat[0] == pytest.approx(-1.0 + taylor) and s[0] == pytest.approx(-1.0 + taylor)
    assert margin[0] == pytest.approx(7.0 * 0.1 + 1.0) and certified[0] == pytest.approx(1.7)
    _, h_bar_hat, _, s, *_ = margins(mode="local", pair=pair, curvature=1e3)  # Taylor > l eps
    assert h_bar_hat[0] == pytest.approx(-0.5) and s[0] == pytest.approx(-0.5)


def test_a_share_of_the_local_margin_moves_the_qp_not_the_certificate():
    """``share`` in [0, 1] moves the QP's shift and row margin linearly from ``paper``'s (0) to
    ``local``'s (1); ``s`` and the certified margin stay the bounds."""
    paper, local = margins(mode="paper"), margins(mode="local")
    for share in (0.0, 0.4, 1.0):
        rhs, h_bar_hat, certified, s, margin, *_ = margins(mode="local", share=share)
        assert h_bar_hat[0] == pytest.approx(paper[1][0] + share * (local[1][0] - paper[1][0]))
        assert margin[0] == pytest.approx(paper[4][0] + share * (local[4][0] - paper[4][0]))
        assert certified[0] == local[2][0] and s[0] == local[3][0]


def test_outside_the_calibrated_cells_nothing_is_certified():
    _, _, certified, s, margin, *_ = margins(cell=1)  # the inf cell past the last edge
    assert np.isinf(certified[0]) and margin[0] == 0.0 and np.isinf(s[0])


def test_reach_level_bounds_the_speeds_of_one_step_at_the_corners():
    """From states at the corners of the speed box, under corner inputs and any current, the
    speed level after one step never exceeds the predicted reach level."""
    domain = SafetyDomain.for_vessel(DEFAULT_VESSEL)
    rng = np.random.default_rng(5)
    n, dt, eps = 4000, 0.05, 0.1
    states = np.zeros((n, 6))
    states[:, 2] = rng.uniform(-np.pi, np.pi, n)
    speeds = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], size=(n, 3)) * domain.speed_bounds * 0.8
    states[:, 3:6] = speeds
    tau = DEFAULT_VESSEL.tau_max * rng.choice([-1.0, 1.0], size=(n, 2))
    current = 0.5 * rng.standard_normal((n, 2))
    predicted = reach_level(states, eps, dt, DEFAULT_VESSEL, domain)
    x = states.copy()
    for _ in range(10):  # explicit Euler on 10 sub-steps (the env uses RK4; both fine here)
        x = x + dt / 10 * derivative(x, tau, current, DEFAULT_VESSEL)
    reached = ((np.abs(x[:, 3:6]) + eps) / domain.speed_bounds).max(axis=1)
    assert np.all(reached <= predicted)


def test_a_slow_vessel_gets_a_much_smaller_sampled_data_margin():
    from shields import Shield

    env = Shield(marine_env.parallel_env(scenario="random", gamma=0.5))
    env.reset(seed=0)
    rate = env.bounds.row_rate  # (kinds, cells, bins)
    assert rate.shape[1] == len(SPEED_EDGES)
    finite = np.isfinite(rate[:, 0]) & np.isfinite(rate[:, -1])
    assert np.all(rate[:, 0][finite] <= rate[:, -1][finite])
    assert np.median(rate[:, -1][finite] / rate[:, 0][finite]) > 5.0
