"""Bounds over the estimation error's eps-ball, checked against an adversarial search over it.

The shield only sees an estimate ``x_hat`` with ``|x - x_hat| <= eps`` per agent (the 6-D ball
of ``marine_env.disturbances.EstimationNoise``; Garg & Panagou, "Robust control barrier and
control Lyapunov functions with fixed-time convergence guarantees", ACC 2021, where the
measurement error is bounded by eps). Each test searches the ball for the true state that
breaks a bound the shield relies on: samples on its surface, then a local maximization from the
best of them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

import marine_env
from marine_env.safety import (
    ANGLE,
    KEEP,
    PAIR,
    RANGE,
    BarrierLayout,
    barrier_upper_bound,
    barrier_values,
    clf_geometry,
)
from marine_env.scenarios import paper
from marine_env.vessel import DEFAULT_VESSEL as VESSEL
from shields.certificate import certificate
from shields.config import ShieldConfig
from shields.filter import FilterModel, SafetyFilter
from shields.rows.clf import clf_rows
from shields.rows.lipschitz import SafetyDomain, reach_level
from shields.rows.rd2 import clf_terms

SPEC = paper().safety
GAMMA, DT = 0.5, 0.05


def worst_over_ball(value, x_hat: np.ndarray, eps: float, rng: np.random.Generator,
                    agents, dims=slice(0, 6), n_samples: int = 300, n_starts: int = 3) -> float:
    """``max value(x)`` over the true states ``x`` whose rows ``agents`` lie within ``eps`` of
    ``x_hat``'s (each its own ball, in the coordinates ``dims``; the other rows as estimated):
    the largest of surface samples, then Nelder-Mead from the best ``n_starts`` of them on the
    ball parametrized as ``eps z / max(1, |z|)``."""
    agents = list(agents)
    width = len(range(6)[dims])

    def state(z):
        z = z.reshape(len(agents), width)
        x = x_hat.copy()
        for k, a in enumerate(agents):
            x[a, dims] += eps * z[k] / max(1.0, float(np.linalg.norm(z[k])))
        return x

    directions = rng.standard_normal((n_samples, len(agents), width))
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)
    values = np.array([value(state(z)) for z in directions])
    best = float(values.max())
    for start in np.argsort(values)[-n_starts:]:
        result = minimize(lambda z: -value(state(z)), directions[start].ravel(),
                          method="Nelder-Mead", options={"maxiter": 400, "xatol": 1e-7,
                                                         "fatol": 1e-12})
        best = max(best, -float(result.fun))
    return best


def near_boundary_states(kind: int, n: int, eps: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` joint states of the paper's agents 0 and 1 with agent 0 (and for ``h_ij`` agent 1)
    placed where barrier ``kind`` of agent 0 is within a few eps of its boundary; speeds random
    (the barriers do not depend on them)."""
    x = np.zeros((n, 2, 6))
    x[:, :, 3:] = rng.uniform(-1.0, 1.0, (n, 2, 3))
    poi = SPEC.poi[0]
    bearing = rng.uniform(-np.pi, np.pi, n)
    if kind == ANGLE:  # heading off the bearing by about alpha, at ranges down to 1.5 eps
        rho = rng.uniform(1.5 * eps, 4.0, n)
        off = rng.choice([-1.0, 1.0], n) * (SPEC.fov_half_angle + rng.uniform(-3, 1, n) * eps)
    elif kind == RANGE:
        rho = SPEC.fov_radius + rng.uniform(-3.0, 1.0, n) * eps
        off = rng.uniform(-1.0, 1.0, n)
    else:  # KEEP
        rho = SPEC.keep_off + rng.uniform(-1.0, 3.0, n) * eps
        off = rng.uniform(-1.0, 1.0, n)
    x[:, 0, 0] = poi[0] - rho * np.cos(bearing)
    x[:, 0, 1] = poi[1] - rho * np.sin(bearing)
    x[:, 0, 2] = bearing + off
    gap = SPEC.safety_distance + rng.uniform(-1.0, 3.0, n) * eps  # agent 1 near agent 0
    x[:, 1, 0] = x[:, 0, 0] + gap * np.cos(bearing + 1.0)
    x[:, 1, 1] = x[:, 0, 1] + gap * np.sin(bearing + 1.0)
    x[:, 1, 2] = rng.uniform(-np.pi, np.pi, n)
    return x


TWO = BarrierLayout(2, pair_list=((0, 1),))
TWO_SPEC = replace(SPEC, goals=SPEC.goals[:2], poi=SPEC.poi[:2])


@pytest.mark.parametrize("kind", [ANGLE, PAIR, RANGE, KEEP], ids=["h_phi", "h_ij", "h_R", "h_c"])
@pytest.mark.parametrize("eps", [0.05, 0.2, 0.5])
def test_barrier_upper_bound_covers_the_eps_ball(kind, eps):
    """``barrier_upper_bound(x_hat, eps)`` is at least the true barrier at every state within eps
    of ``x_hat`` (each agent's own ball): what makes ``h_hat <= 0`` in the certificate mean the
    true state is safe (Garg & Panagou 2021, the robust CBF condition on the estimate). For
    ``h_phi`` the bearing of the point of interest moves by up to ``asin(eps / rho)`` and the
    heading by eps; the search runs over near-boundary states down to ``rho = 1.5 eps``, where
    the bearing's share is largest."""
    rng = np.random.default_rng(20210 + int(100 * eps) + 7 * kind)
    m = int(np.flatnonzero((TWO.kind == kind) & (TWO.agent_a == 0))[0])
    agents = (0, 1) if kind == PAIR else (0,)
    worst_gap = -np.inf
    for x_hat in near_boundary_states(kind, 25, eps, rng):
        bound = barrier_upper_bound(x_hat, eps, TWO_SPEC, TWO)[m]
        assert np.isfinite(bound)
        true = worst_over_ball(lambda x: barrier_values(x, TWO_SPEC, TWO)[m], x_hat, eps, rng,
                               agents, dims=slice(0, 3), n_samples=150, n_starts=2)
        worst_gap = max(worst_gap, true - bound)
        assert true <= bound + 1e-9 * (1.0 + abs(bound)), (x_hat, true, bound)
    print(f"largest true value over the ball less the bound: {worst_gap:.3g}")


def test_a_pair_is_certified_only_where_both_vessels_stay_in_the_domain():
    """The certificate of a barrier needs every state that *each* of its agents can reach within
    the step inside the declared domain D, where the Lipschitz constants of its row were
    calibrated (``shields.certificate``, condition 1): for a pair barrier that is both vessels,
    since either one's motion moves ``h_ij``. Random joint states of four vessels with speeds
    straddling D's bounds, every other condition of the certificate met: a barrier is
    certified exactly where all of its agents' reach levels (``reach_level``) are within D."""
    rng = np.random.default_rng(7)
    layout = BarrierLayout(4)
    domain = SafetyDomain.for_vessel(VESSEL)
    eps, k, n = 0.1, layout.n_barriers, layout.n_agents
    tau = np.zeros((n, 2))
    mixed = 0
    for _ in range(200):
        states = np.zeros((n, 6))
        states[:, 3:] = domain.speed_bounds * rng.uniform(-1.3, 1.3, (n, 3)) * rng.uniform(
            0.0, 1.0, (n, 1))
        in_domain = reach_level(states, eps, DT, VESSEL, domain) <= 1.0
        out = np.empty(k, dtype=np.bool_)
        certificate(np.full(k, -1.0), np.zeros((k, 4)), np.full(k, 0.1), np.full(k, 0.1),
                    np.full(k, -0.5), np.full(k, -1.0), np.full(k, 1.0), tau, in_domain,
                    layout.agent_a, layout.agent_b, layout.has_b, DT, out)
        both = in_domain[layout.agent_a] & in_domain[layout.agent_b]
        np.testing.assert_array_equal(out, both)
        pairs = layout.kind == PAIR
        mixed += int(np.sum(pairs & (in_domain[layout.agent_a] != in_domain[layout.agent_b])))
    assert mixed > 50  # pairs with one vessel inside D and one outside were drawn


def clf_excess(x_hat: np.ndarray, eps: float, rng: np.random.Generator) -> tuple[float, float]:
    """Agent 0's largest ``V(x) - goal_level - V_hat(x_hat)`` over the eps-ball (6-D) of its
    state, and the ball's margin ``eps |dV/dX|`` at ``x_hat``."""
    terms = clf_terms(x_hat, SPEC, VESSEL, GAMMA)
    _, v_hat = clf_rows(terms, SPEC.goal_level, eps, 1.0, 0.5, 2.0)
    true = worst_over_ball(lambda x: clf_geometry(x, SPEC)[0][0], x_hat, eps, rng, (0,),
                           n_samples=100, n_starts=2)
    return true - SPEC.goal_level - v_hat[0], eps * terms.grad_norm[0]


def test_clf_estimate_covers_the_eps_ball_to_first_order():
    """``V_hat = V(x_hat) - goal_level + eps |dV/dX|`` (the FxT-CLF row, eq. C2 of Garg &
    Panagou 2021, with the goal set shrunk by the estimation error) is at least
    ``V(x) - goal_level`` at every true state ``x`` of the eps-ball up to the ball's curvature:
    the excess of the worst true state over ``V_hat`` is a vanishing share of the ball's margin
    ``eps |dV/dX|`` as eps shrinks (here below a tenth of it at eps = 1e-3, and falling about
    in proportion to eps), so ``V_hat > 0`` while the estimate is farther than that from the
    goal set and the row keeps asking for the fixed-time decrease."""
    rng = np.random.default_rng(11)
    x = paper().initial_states.copy()
    shares = {}
    for eps in (4e-3, 1e-3):
        worst = 0.0
        for _ in range(8):
            x_hat = x.copy()
            x_hat[0, :2] = SPEC.goals[0] + rng.uniform(-3.0, 3.0, 2)
            x_hat[0, 2] = rng.uniform(-np.pi, np.pi)
            x_hat[0, 3:] = rng.uniform(-0.8, 0.8, 3)
            excess, margin = clf_excess(x_hat, eps, rng)
            worst = max(worst, excess / margin)
        shares[eps] = worst
    print(f"worst excess / eps |dV/dX|: {shares}")
    assert shares[1e-3] < 0.1, shares
    assert shares[1e-3] <= 0.5 * shares[4e-3] + 1e-6, shares


@pytest.mark.parametrize("kind", [ANGLE, PAIR, RANGE, KEEP], ids=["h_phi", "h_ij", "h_R", "h_c"])
@pytest.mark.parametrize("eps", [0.1, 0.2])
def test_local_margin_bounds_h_bar_over_the_eps_ball(kind, eps):
    """The default ``margin="local"`` claims ``h_bar(x) <= s = h_bar(x_hat) + min(l_h_bar eps,
    eps |dh_bar/dX| + c H eps^2)`` for every true state ``x`` within eps of ``x_hat`` (each
    agent's 6-D ball; ``shields.rows.margins.row_margins``): the rise of the RD2 barrier's first
    level that the certificate's ``s <= 0`` rests on. Searched at near-boundary states of every
    row kind, speeds with corners of the domain, wherever the constants are finite."""
    env = marine_env.parallel_env(scenario="paper", gamma=GAMMA, eps=eps, current="adversarial",
                                  noise="uniform")
    env.reset(seed=0)
    core = SafetyFilter(FilterModel.from_env(env), ShieldConfig(margin="local"))
    rng = np.random.default_rng(7100 + int(100 * eps) + kind)
    layout = core.model.layout
    m = int(np.flatnonzero((layout.kind == kind) & (layout.agent_a == 0))[0])
    agents = (0, 1) if kind == PAIR else (0,)
    rest = env.scenario.initial_states[2:] + np.array([60.0, 60.0, 0, 0, 0, 0])
    domain = SafetyDomain.for_vessel(VESSEL)
    checked, worst = 0, 0.0
    for pair in near_boundary_states(kind, 60, eps, rng):
        speeds = rng.uniform(-1.0, 1.0, (2, 3)) * domain.scaled(0.5).speed_bounds
        corner = rng.uniform(size=(2, 3)) < 0.5
        speeds[corner] = np.sign(speeds[corner]) * domain.scaled(0.5).speed_bounds[
            np.nonzero(corner)[1]]
        pair[:, 3:] = speeds
        x_hat = np.concatenate([pair, rest])
        step = core.rows(x_hat)
        if not (np.isfinite(step.s[m]) and step.in_domain[list(agents)].all()):
            continue
        true = worst_over_ball(lambda x: core.rows(x).h_bar[m], x_hat, eps, rng, agents,
                               n_samples=120, n_starts=2)
        rise, bound = true - step.h_bar[m], step.s[m] - step.h_bar[m]
        assert true <= step.s[m] + 1e-9 * (1.0 + abs(step.s[m])), (x_hat, true, step.s[m])
        worst = max(worst, rise / bound)
        checked += 1
    # near the keep-off disc the radius bins, widened by the ball and a step's motion, reach below
    # the domain's rho_min: fewer states there have finite constants
    assert checked >= (5 if kind == KEEP else 15), checked
    print(f"{checked} states; largest rise of h_bar over the ball / the local shift: {worst:.3f}")
