"""``ShieldConfig.gain_centre`` (``shields.solve.qp.centre_gains``): a slack gain's cost centred on
the
least gain that meets its row for every input in the box, so that rows far from their boundary
price no input."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from shields import Shield
from shields.config import ShieldConfig
from shields.solve.qp import centre_gains


def test_centre_meets_the_row_for_every_input_in_the_box_up_to_the_cap():
    rng = np.random.default_rng(0)
    tau_max = np.array([20.0, 3.0])
    for _ in range(200):
        k = 5
        lg = rng.normal(size=(k, 4))
        rhs = rng.normal(0.0, 30.0, k)
        h_bar_hat = -rng.uniform(1.0, 400.0, k)
        has_b = rng.uniform(size=k) < 0.5
        weight, cap = 0.1, rng.uniform(0.5, 20.0)
        q = np.zeros(3 + k)
        centre_gains(q, 3, lg, rhs, h_bar_hat, tau_max, has_b, weight, cap)
        assert np.all(q[:3] == 0.0)
        centre = -q[3:] / weight
        assert np.all((centre >= 0.0) & (centre <= cap + 1e-12))
        for m in range(k):
            corners = [np.array([s0, s1, s2, s3]) for s0 in (-1, 1) for s1 in (-1, 1)
                       for s2 in (-1, 1) for s3 in (-1, 1)]
            worst = max(lg[m, 0] * tau_max[0] * c[0] + lg[m, 1] * tau_max[1] * c[1]
                        + has_b[m] * (lg[m, 2] * tau_max[0] * c[2] + lg[m, 3] * tau_max[1] * c[3])
                        for c in corners)
            meets = worst + centre[m] * h_bar_hat[m] <= rhs[m] + 1e-9
            needed = (worst - rhs[m]) / -h_bar_hat[m]
            assert meets == (needed <= cap + 1e-12) or needed <= 0.0
            if needed <= 0.0:
                assert centre[m] == 0.0  # the row holds at delta = 0: nothing to centre


def test_rows_outside_their_set_are_left_alone():
    q = np.zeros(2)
    centre_gains(q, 0, np.ones((2, 4)), np.zeros(2), np.array([0.5, 0.0]), np.ones(2),
                 np.array([True, False]), 0.1, 5.0)
    assert np.all(q == 0.0)


def _first_yaw(**options):
    env = Shield(marine_env.parallel_env(scenario="paper"), clf_row="sampled", **options)
    env.reset(seed=0)
    applied, report = env.filter(np.zeros((4, 2)))
    pairs = env.core.layout.kind == 0
    assert np.all(report.h_bar_hat[pairs] < -50.0)  # every pair far from its boundary
    return applied[:, 1]


def test_far_bow_point_rows_price_the_yaw_only_with_the_cost_centred_at_zero():
    """The paper scenario's first step (README, "Why the baseline left the bow points"): with
    the cost at 0 the bow-point rows, far from their boundary, buy yaw that the paper's h_ij
    rows do not; centred, both give the same (no) yaw."""
    plain, bow = _first_yaw(pair_lead=0.0), _first_yaw(pair_lead=0.5)
    assert np.max(np.abs(bow - plain)) > 1e-3
    plain_c, bow_c = _first_yaw(pair_lead=0.0, gain_centre=5.0), \
        _first_yaw(pair_lead=0.5, gain_centre=5.0)
    np.testing.assert_allclose(bow_c, plain_c, atol=1e-6)


def test_config_checks_the_centre():
    with pytest.raises(ValueError, match="gain_centre"):
        ShieldConfig(gain_centre=-1.0)
