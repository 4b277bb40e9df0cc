"""The bow-point pair barrier (``ShieldConfig.pair_lead``, ``marine_env.safety._lead_pair``):
it implies the paper's ``h_ij``, its eps-ball bound holds where it is hardest to hold, and the
shield with it leaves the env's true-state safety (the paper's ``h_ij``) as it is."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import marine_env
from marine_env.safety import (
    PAIR,
    BarrierLayout,
    SafetySpec,
    barrier_values,
    upper_bound_and_radius,
)
from shields import Shield
from shields.config import ShieldConfig

LEAD = 0.5
SPEC = SafetySpec(goals=np.zeros((2, 2)), poi=np.full((2, 2), 50.0), fov_radius=80.0,
                  fov_half_angle=1.0, safety_distance=1.0, goal_level=0.1, c1=0.3, c2=0.5,
                  goal_blend_radius=0.5)
LAYOUT = BarrierLayout(2)


def _pair(states, spec):
    return barrier_values(states, spec, LAYOUT)[LAYOUT.kind == PAIR][0]


def test_bow_point_barrier_implies_the_paper_pair_barrier_and_is_tight_head_on():
    rng = np.random.default_rng(0)
    lead = replace(SPEC, pair_lead=LEAD)
    for _ in range(2000):
        s = np.zeros((2, 6))
        s[1, :2] = rng.uniform(-4, 4, 2)
        s[:, 2] = rng.uniform(-np.pi, np.pi, 2)
        if _pair(s, lead) <= 0.0:
            assert _pair(s, SPEC) <= 0.0
    # bow to bow on the line, d_s + 4 l apart: the bow points are d_s + 2 l apart (boundary)
    s = np.zeros((2, 6))
    s[1, 0], s[1, 2] = 1.0 + 4 * LEAD, np.pi
    assert _pair(s, lead) == pytest.approx(0.0, abs=1e-12)
    s[:, 2] = np.pi, 0.0  # stern to stern: the centres' distance is what counts
    assert _pair(s, lead) < _pair(s, SPEC)


@pytest.mark.parametrize("eps", [0.05, 0.2, 0.5])
def test_eps_ball_bound_holds_at_the_ball_s_corners(eps):
    """Every true state within eps of the estimate (6-vector ball per agent), with the error
    put where it hurts most (positions toward each other, headings turning the bows in)."""
    rng = np.random.default_rng(int(eps * 100))
    lead = replace(SPEC, pair_lead=LEAD)
    worst_gap = np.inf
    for _ in range(400):
        x_hat = np.zeros((2, 6))
        x_hat[1, :2] = rng.uniform(-4, 4, 2)
        x_hat[:, 2] = rng.uniform(-np.pi, np.pi, 2)
        bound = upper_bound_and_radius(x_hat, eps, lead, LAYOUT)[0][0]
        for _ in range(30):
            err = rng.normal(size=(2, 6))
            err[:, 3:] = 0.0
            if rng.uniform() < 0.5:  # corner: all of eps on x, y and psi
                err /= np.linalg.norm(err, axis=1, keepdims=True)
                err *= eps
            else:
                err *= eps * rng.uniform() / np.linalg.norm(err, axis=1, keepdims=True)
            value = _pair(x_hat + err, lead)
            assert value <= bound + 1e-9
            worst_gap = min(worst_gap, bound - value)
    assert worst_gap < 0.2 * eps  # not a blanket bound


def test_config_checks_the_lead():
    with pytest.raises(ValueError, match="pair_lead"):
        ShieldConfig(pair_lead=-0.1)
    with pytest.raises(ValueError, match="pair_lead"):
        ShieldConfig(pair_lead=float("nan"))


def test_shield_with_bow_points_judges_safety_on_the_paper_barrier():
    """The shield's rows use the bow points; the env's true-state h_ij (info) stays the paper's."""
    env = Shield(marine_env.parallel_env(n_agents=2, scenario="head_on"), pair_lead=LEAD)
    assert env.core.spec.pair_lead == LEAD and env.unwrapped.scenario.safety.pair_lead == 0.0
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, _, _, _, infos = env.step({a: np.ones(2, np.float32) for a in env.agents})
    base = env.unwrapped
    x = base._states
    expected = 1.0 - np.hypot(*(x[0, :2] - x[1, :2])) ** 2
    assert infos["vessel_0"]["h_ij_max"] == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_backstop_takes_the_paper_row_only_where_the_bow_points_are_out_and_it_is_in(mode):
    """``pair_backstop``: each pair's columns are the bow-point row's, except where that row is
    out of its set at x_hat and the paper's row is inside its own: there the paper row's."""
    def shield(**options):
        env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", current="adversarial",
                                             gamma=0.5, noise="uniform", eps=0.1),
                     mode=mode, **options)
        env.reset(seed=41)
        return env.core
    core, bow = shield(pair_backstop=True), shield(pair_backstop=False)
    paper = shield(pair_lead=0.0)
    assert core.spec.pair_lead == LEAD and paper.spec.pair_lead == 0.0
    rng = np.random.default_rng(7)
    counts = {"bow": 0, "paper": 0, "both out": 0}
    for _ in range(60):
        x = core.model.scenario.initial_states.copy()
        x[1:, :2] = x[0, :2] + rng.uniform(-3.5, 3.5, size=(3, 2))  # crowd agent 0
        x[:, 2] = rng.uniform(-np.pi, np.pi, 4)
        x[:, 3:] = rng.uniform(-0.3, 0.3, size=(4, 3))
        lay = core.strategy.layout(x)
        assert bow.strategy.layout(x).n_pairs == lay.n_pairs
        got = core.rows(x, lay)
        ref_bow, ref_paper = bow.rows(x, lay), paper.rows(x, lay)
        for k in np.flatnonzero(lay.kind == PAIR):
            out = ref_bow[0].h_bar_hat[k] > 0 or ref_bow[3]["h_hat"][k] > 0
            inside = ref_paper[0].h_bar_hat[k] <= 0 and ref_paper[3]["h_hat"][k] <= 0
            ref = ref_paper if out and inside else ref_bow
            counts["paper" if out and inside else "both out" if out else "bow"] += 1
            for value, expected in ((got[0].cbf_rhs, ref[0].cbf_rhs),
                                    (got[0].h_bar_hat, ref[0].h_bar_hat),
                                    (got[0].cbf_lg, ref[0].cbf_lg),
                                    (got[3]["h_hat"], ref[3]["h_hat"]),
                                    (got[3]["certified_margin"], ref[3]["certified_margin"])):
                np.testing.assert_array_equal(value[k], expected[k])
        np.testing.assert_array_equal(got[0].cbf_rhs[lay.kind != PAIR],
                                      ref_bow[0].cbf_rhs[lay.kind != PAIR])
    assert min(counts.values()) > 0, counts  # all three cases met


def test_backstop_switched_pair_starts_inside_the_paper_row_on_a_dense_start():
    """A dense random start (N = 16) puts pairs inside the paper's set but within the bow
    points' wider span; the backstop gives them the paper's row, so the first QP needs no
    elastic relaxation where the bow-point rows alone do."""
    def first(**options):
        env = Shield(marine_env.parallel_env(n_agents=16, scenario="random", gamma=0.5,
                                             current="adversarial"), **options)
        env.reset(seed=20003)
        lay = env.core.layout
        _, report = env.filter(np.zeros((16, 2)))
        pairs = lay.kind == PAIR
        return report, int(np.sum((report.h_bar_hat > 0) & pairs))
    with_backstop, out_with = first(pair_backstop=True)
    without, out_without = first(pair_backstop=False)
    assert out_without > 0 and out_with < out_without
    assert with_backstop.fallback == "none"
