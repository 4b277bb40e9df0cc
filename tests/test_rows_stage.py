"""The fused rows stage (``shields.rows.stage``) against its kernels called one by one."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.physics import pack_vessel
from marine_env.safety import upper_bound_and_radius
from shields import Shield
from shields.rows.clf import clf_rows
from shields.rows.lipschitz import reach_level
from shields.rows.margins import MARGIN_CODES, local_view_margins, row_margins
from shields.rows.rd2 import barrier_terms, clf_terms


@pytest.mark.parametrize("options", [
    {"clf_row": "paper"},
    {"clf_row": "sampled", "margin": "full"},
    {"clf": False, "sampled_data": False},
    {"mode": "decentralized"},
    {"view_munk": True},
])
def test_fused_rows_equal_the_kernels_one_by_one(options):
    env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", current="adversarial",
                                         gamma=0.5, noise="uniform", eps=0.2), **options)
    env.reset(seed=31)
    core = env.core
    m, c, spec = core.model, core.resolved, core.spec
    rng = np.random.default_rng(5)
    for _ in range(25):
        x = env.unwrapped.x_hat.copy()
        x[:, :2] += rng.uniform(-3.0, 3.0, size=(4, 2))
        x[:, 2:] += rng.uniform(-1.0, 1.0, size=(4, 4)) * [3.0, 1.0, 0.3, 1.0]
        lay = core.strategy.layout(x)
        step = core.rows(x, lay)
        rows, terms, clf = step.qp, step.terms, step.clf
        ref = barrier_terms(x, spec, lay, m.vessel, m.gamma, core.gain, c.sigma)
        h_hat, radius = upper_bound_and_radius(x, m.eps, spec, lay)
        level = reach_level(x, m.eps, m.dt, m.vessel, core.domain)
        agent_cell = core.bounds.speed_cell(level, clamp=True)
        cell = np.maximum(agent_cell[lay.agent_a], agent_cell[lay.agent_b])
        rhs, h_bar_hat, certified, s, margin, paper_margin, paper_hat = row_margins(
            ref.h_bar, ref.lf_h_bar, ref.push_h_bar, ref.grad_norm, lay.kind, radius, cell,
            core.bounds.tables, core.bounds.finite_bins, core.bounds.bin_width, m.eps, m.dt,
            MARGIN_CODES[c.margin], c.margin_share, c.sampled_data)
        if c.sampled_data:
            local_view_margins(x, lay.kind, lay.agent_a, spec.poi, spec.fov_half_angle, m.gamma,
                               spec.view_decel, spec.view_munk, pack_vessel(m.vessel),
                               np.asarray(m.vessel.tau_max, dtype=np.float64), m.dt,
                               c.lipschitz_safety, m.eps, rhs, margin, certified, paper_margin)
        ref_clf = clf_terms(x, spec, m.vessel, m.gamma)
        for name in ref.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(terms, name), getattr(ref, name), err_msg=name)
        for name in ref_clf.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(clf, name), getattr(ref_clf, name), err_msg=name)
        np.testing.assert_array_equal(rows.cbf_rhs, rhs)
        np.testing.assert_array_equal(rows.h_bar_hat, h_bar_hat)
        np.testing.assert_array_equal(step.certified_margin, certified)
        np.testing.assert_array_equal(step.paper_margin, paper_margin)
        np.testing.assert_array_equal(step.paper_h_bar_hat, paper_hat)
        np.testing.assert_array_equal(step.s, s)
        np.testing.assert_array_equal(step.qp_margin, margin)
        np.testing.assert_array_equal(step.h_hat, h_hat)
        np.testing.assert_array_equal(step.in_domain, level <= 1.0)
        g1, g2 = c.fxt_exponents  # the CLF row (eq. C2), computed in the stage
        clf_rhs, v_hat = clf_rows(ref_clf, spec.goal_level, m.eps, c.fxt_gain, g1, g2)
        np.testing.assert_array_equal(rows.v_hat, v_hat)
        np.testing.assert_array_equal(step.clf_rhs, clf_rhs)
        if c.clf_row == "paper" or not c.clf:  # the sampled row moves its right-hand side
            np.testing.assert_array_equal(rows.clf_rhs, clf_rhs)
