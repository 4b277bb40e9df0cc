"""The bow-point pair barrier (``ShieldConfig.barrier.pair_lead``,
``marine_env.safety._lead_pair``): it implies the paper's ``h_ij``, its eps-ball bound holds
where it is hardest to hold, and the shield with it leaves the env's true-state safety (the
paper's ``h_ij``) as it is."""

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
def test_eps_ball_upper_bound_holds_at_the_ball_s_corners(eps):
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


def test_config_rejects_a_negative_or_nan_lead():
    with pytest.raises(ValueError, match=r"ShieldConfig\.barrier\.pair_lead"):
        ShieldConfig(barrier={"pair_lead": -0.1})
    with pytest.raises(ValueError, match=r"ShieldConfig\.barrier\.pair_lead"):
        ShieldConfig.from_options({"pair_lead": float("nan")})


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
