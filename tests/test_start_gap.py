"""``shields.start_gap.robust_start_gap``: a start distance inside the shield's robust pair sets
for every estimate in each vessel's 6-D eps-ball (``marine_env.disturbances.EstimationNoise``),
held against an adversarial search over the 12-D ball, not far from the least such distance,
non-decreasing in eps for a fixed config, and end to end on the random scenario's first step."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

import marine_env
from shields import Shield, ShieldConfig
from shields.start_gap import (
    ball_bound,
    heading_grid,
    pair_row_value,
    pair_values,
    rest_states,
    robust_start_gap,
    shield_core,
)

HEAD_ON = (0.0, np.pi)


@pytest.fixture(scope="module")
def gap():
    return robust_start_gap(0.5, 0.2)


def worst_estimate(core, x: np.ndarray, eps: float, rng: np.random.Generator,
                   n_samples: int = 300, n_starts: int = 3) -> float:
    """The largest pair row value ``max(h_hat, h_bar_hat)`` found over the estimates ``x_hat``
    within ``eps`` of ``x`` per vessel (6-D each, 12-D in all): seeded samples on and inside
    the balls, then Nelder-Mead from the best ``n_starts`` on the balls parametrized as
    ``eps z / max(1, |z|)``."""
    def estimate(z):
        z = z.reshape(2, 6)
        return x + eps * z / np.maximum(1.0, np.linalg.norm(z, axis=1, keepdims=True))

    def value(z):
        return pair_row_value(estimate(z), core)

    directions = rng.standard_normal((n_samples, 2, 6))
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)
    directions *= rng.uniform(0.8, 1.0, (n_samples, 2, 1))  # most of a ball's volume
    values = np.array([value(z) for z in directions])
    best = float(values.max())
    for start in np.argsort(values)[-n_starts:]:
        result = minimize(lambda z: -value(z), directions[start].ravel(), method="Nelder-Mead",
                          options={"maxiter": 2400, "xatol": 1e-8, "fatol": 1e-12})
        best = max(best, -float(result.fun))
    return best


@pytest.mark.parametrize("eps", [0.2, 0.5])
def test_no_estimate_in_the_eps_ball_leaves_the_pair_row_at_the_gap(eps):
    """At the gap, for the heading pairs whose bound is largest and the bows facing each other,
    the adversarial search over the 12-D ball finds no estimate with a positive pair row value;
    the bound is above every value found. Where the QP enforces the whole local margin, 0.5 m
    closer the search finds one for the facing bows (the gap is near the least); above eps 0.25
    the QP's share of it falls (``shields.resolved``) and the gap, the whole bound's, is wider
    than the QP's set needs."""
    gap = robust_start_gap(0.5, eps)
    core = shield_core(0.5, eps)
    headings = heading_grid(12)
    bound = ball_bound(gap, headings, core)
    assert bound.max() <= 0.0
    rng = np.random.default_rng(7)
    for k in list(np.argsort(bound)[-3:]) + [len(headings) - 1]:
        found = worst_estimate(core, rest_states(gap, *headings[k]), eps, rng)
        assert found <= min(bound[k], 0.0), (headings[k], found, bound[k])
    if core.resolved.margin_share == 1.0:
        assert worst_estimate(core, rest_states(gap - 0.5, *HEAD_ON), eps, rng) > 0.0


def test_speed_errors_toward_each_other_are_covered():
    """The surge speeds' estimates off by eps toward each other (the vessels at rest): a
    position-only gap (the row at ``x_hat = x`` plus ``2 eps``) starts outside the row there,
    the gap starts inside."""
    eps = 0.2
    core = shield_core(0.5, eps)
    gap = robust_start_gap(0.5, eps)
    low, high = 0.5, 20.0  # the least distance d of pair_values(d) <= 0 (at x_hat = x)
    while high - low > 1e-3:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if pair_values(mid, np.array([HEAD_ON]), core)[0] > 0.0 else \
            (low, mid)
    position_only = high + 2 * eps  # a gap for position errors alone
    for distance, outside in ((position_only, True), (gap, False)):
        x_hat = rest_states(distance, *HEAD_ON)
        x_hat[0, 3] = x_hat[1, 3] = eps  # headings 0 and pi: both surge toward the other
        assert (pair_row_value(x_hat, core) > 0.0) == outside


@pytest.mark.parametrize("current,options", [
    ("adversarial", {}), ("constant", {}), ("adversarial", {"barrier.pair_lead": 0.5}),
    ("adversarial", {"margin": "full"})])
def test_the_bound_holds_at_sampled_estimates(current, options):
    """``ball_bound`` is above the pair row at seeded estimates of random rest starts, for a
    non-uniform and a uniform current, the bow-point row above eps = 0.25 and the full
    margin."""
    eps = 0.3
    core = shield_core(0.5, eps, current, ShieldConfig.from_options(options))
    rng = np.random.default_rng(11)
    for _ in range(40):
        distance = rng.uniform(2.0, 9.0)
        headings = rng.uniform(-np.pi, np.pi, (1, 2))
        bound = ball_bound(distance, headings, core)[0]
        x = rest_states(distance, *headings[0])
        z = rng.standard_normal((25, 2, 6))
        z *= eps * rng.uniform(0.0, 1.0, (25, 2, 1)) ** (1 / 6) / np.linalg.norm(
            z, axis=2, keepdims=True)
        assert max(pair_row_value(x + dz, core) for dz in z) <= bound


def test_without_estimation_error_the_gap_is_the_rows_at_the_true_state():
    """eps = 0: the ball is the true state, and the bound is the row's value: the gap is the
    least distance of the row at rest, within the bisection's tolerance."""
    core = shield_core(0.5, 0.0)
    gap = robust_start_gap(0.5, 0.0)
    headings = heading_grid(12)
    np.testing.assert_allclose(ball_bound(gap, headings, core), pair_values(gap, headings, core),
                               atol=1e-9)
    assert pair_values(gap - 2e-3, headings, core).max() > 0.0


def test_the_gap_does_not_decrease_with_eps_or_gamma():
    """The default shield's gap is non-decreasing in eps across the band where its automatic
    bow lead moves from 0.5 m to 0 (``shields.resolved.EPS_BLEND``, 0.25 to 0.5) and in gamma
    at the domain's corners; with the lead fixed, non-decreasing in eps as well."""
    gaps = [robust_start_gap(0.5, eps) for eps in (0.0, 0.25, 0.2501, 0.35, 0.5)]
    assert np.all(np.diff(gaps) >= 0.0), gaps
    by_gamma = [robust_start_gap(gamma, 0.5) for gamma in (0.0, 0.5, 1.0)]
    assert np.all(np.diff(by_gamma) >= 0.0), by_gamma
    fixed = ShieldConfig.from_options({"barrier.pair_lead": 0.5})
    gaps = [robust_start_gap(0.5, eps, config=fixed) for eps in (0.25, 0.35)]
    assert np.all(np.diff(gaps) >= 0.0), gaps


def test_random_starts_at_the_gap_begin_inside_every_pair_row(gap):
    """The dense random scenario with ``start_gap=gap``: no pair row outside its set at the
    first step (with the default gap about 40 of N = 64's pairs are)."""
    outside = {}
    for name, value in (("default", None), ("robust", gap)):
        env = Shield(marine_env.parallel_env(n_agents=64, scenario="random", gamma=0.5,
                                             current="adversarial", eps=0.2, noise="uniform",
                                             start_gap=value), mode="decentralized")
        env.reset(seed=3)
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
        outside[name] = {k for a in env.possible_agents
                         for k, v in infos[a]["shield"]["h_bar_hat"].items()
                         if k.startswith("h_ij") and v > 0.0}
    assert len(outside["default"]) > 10
    assert outside["robust"] == set()
