"""Scenarios: every factory builds, random starts strictly inside every safe set, the paper's
crossing geometry, argument validation."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

import marine_env
from marine_env.scenarios import SCENARIOS, Scenario
from marine_env.vessel import DEFAULT_VESSEL

DEFAULT_N = {"paper": 4, "random": 4, "head_on": 2, "crossing": 2, "circle": 4, "circle_swap": 8}


def _build(name, n=None, seed=0, gamma=0.5):
    return SCENARIOS[name](n_agents=DEFAULT_N[name] if n is None else n,
                           np_random=np.random.default_rng(seed), vessel=DEFAULT_VESSEL,
                           gamma=gamma)


def _margin_at_rest(sc: Scenario, gamma: float) -> float:
    """Independent evaluation of max(h, h_bar) at a start at rest, from the barrier formulas:
    at rest L_f h = 0, so h_bar = gamma * sum_a |dh/dp_a| + k h."""
    p, psi, k = sc.initial_states[:, :2], sc.initial_states[:, 2], sc.h_bar_gain
    values = []
    for i, j in itertools.combinations(range(sc.n_agents), 2):
        dist = np.linalg.norm(p[i] - p[j])
        h = sc.safety_distance**2 - dist**2
        values += [h, gamma * 2 * (2 * dist) + k * h]
    for i in range(sc.n_agents):
        rho = np.linalg.norm(p[i] - sc.poi[i])
        h = rho**2 - sc.fov_radius**2
        values += [h, gamma * 2 * rho + k * h]
        d = sc.poi[i] - p[i]
        e = (np.arctan2(d[1], d[0]) - psi[i] + np.pi) % (2 * np.pi) - np.pi
        h = e**2 - sc.fov_half_angle**2
        values += [h, gamma * 2 * abs(e) / rho + k * h]
    return max(values)


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_builds_inside_safe_sets(name):
    for gamma in (0.0, 0.5, 1.0):
        sc = _build(name, gamma=gamma)
        n = DEFAULT_N[name]
        assert isinstance(sc, Scenario) and sc.n_agents == n
        assert sc.initial_states.shape == (n, 6) and sc.goals.shape == (n, 2)
        assert sc.poi.shape == (n, 2)
        assert np.all(sc.initial_states[:, 3:] == 0.0)  # at rest
        assert sc.start_margin(gamma) < 0
        assert sc.start_margin(gamma) == pytest.approx(_margin_at_rest(sc, gamma), abs=1e-9)
        assert not sc.initial_states.flags.writeable  # read-only geometry
        env = marine_env.parallel_env(scenario=name, n_agents=n, max_time=1.0)
        env.reset(seed=0)
        assert env.state().shape == (6 * n,)


@pytest.mark.parametrize("n", (2, 4, 8, 16))
def test_random_starts_strictly_inside_and_goals_apart(n):
    for seed in range(4):
        for gamma in (0.0, 0.5, 1.0):
            sc = _build("random", n=n, seed=seed, gamma=gamma)
            assert sc.n_agents == n
            margin = sc.start_margin(gamma)
            assert margin < 0
            assert margin == pytest.approx(_margin_at_rest(sc, gamma), abs=1e-9)
            gaps = [np.linalg.norm(sc.goals[i] - sc.goals[j])
                    for i, j in itertools.combinations(range(n), 2)]
            assert min(gaps) >= 3 * sc.safety_distance
            assert np.all(np.abs(sc.initial_states[:, :2]) <= sc.arena)
            assert np.all(np.abs(sc.goals) <= sc.arena)


def test_random_is_seeded():
    a, b, c = _build("random", seed=3), _build("random", seed=3), _build("random", seed=4)
    np.testing.assert_array_equal(a.initial_states, b.initial_states)
    np.testing.assert_array_equal(a.goals, b.goals)
    assert not np.array_equal(a.goals, c.goals)


@pytest.mark.parametrize("n", (4, 64))
def test_the_start_gap_option_spaces_the_random_starts_and_leaves_the_default_alone(n):
    """``EnvConfig.start_gap``: every pair of starts at least that far apart, the square grown
    by ``start_gap / default gap``; ``None`` or a gap below the default's draws the default
    scenario bit for bit."""
    from marine_env.scenarios import start_gap

    def starts(gap, seed=5):
        env = marine_env.parallel_env(n_agents=n, scenario="random", gamma=0.5, start_gap=gap)
        env.reset(seed=seed)
        return env.scenario

    default = starts(None)
    np.testing.assert_array_equal(starts(1.0).initial_states, default.initial_states)
    wide = starts(5.4)
    d = np.linalg.norm(wide.initial_states[:, None, :2] - wide.initial_states[None, :, :2],
                       axis=2)[np.triu_indices(n, 1)]
    assert d.min() >= 5.4
    default_gap = start_gap(0.5, 1.0)
    d0 = np.linalg.norm(default.initial_states[:, None, :2] - default.initial_states[None, :, :2],
                        axis=2)[np.triu_indices(n, 1)]
    assert d0.min() >= default_gap
    if n == 64:  # denser; the square's half-width 2.5 sqrt(N) grows by the ratio of the gaps
        assert d0.min() < 5.4
        assert wide.arena - 6.0 == pytest.approx((default.arena - 6.0) * 5.4 / default_gap)
    with pytest.raises(ValueError, match="start_gap=-1"):
        marine_env.parallel_env(scenario="random", start_gap=-1.0)
    with pytest.raises(ValueError, match="only the random scenario takes a gap"):
        marine_env.parallel_env(scenario="circle_swap", n_agents=8, start_gap=5.0)


def _segments_intersect(p1, p2, q1, q2) -> bool:
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
    d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
    return d1 * d2 < 0 and d3 * d4 < 0


def test_paper_scenario_paths_cross():
    sc = _build("paper")
    assert sc.n_agents == 4
    starts = sc.initial_states[:, :2]
    crossings = [(i, j) for i, j in itertools.combinations(range(4), 2)
                 if _segments_intersect(starts[i], sc.goals[i], starts[j], sc.goals[j])]
    assert len(crossings) >= 2, crossings
    # every agent's path crosses at least one other path
    assert set(itertools.chain(*crossings)) == {0, 1, 2, 3}


def test_segment_helper_is_honest():
    assert _segments_intersect((0, 0), (2, 2), (0, 2), (2, 0))
    assert not _segments_intersect((0, 0), (1, 0), (0, 1), (1, 1))


@pytest.mark.parametrize("name,n", [("paper", 3), ("paper", 5), ("head_on", 3),
                                    ("crossing", 1)])
def test_wrong_agent_count_raises(name, n):
    with pytest.raises(ValueError, match=f"n_agents={n}"):
        _build(name, n=n)
    with pytest.raises(ValueError, match=f"n_agents={n}"):
        marine_env.parallel_env(scenario=name, n_agents=n)


@pytest.mark.parametrize("field,value", [
    ("fov_radius", -1.0), ("safety_distance", 0.0), ("t_bar", np.nan), ("goal_level", np.inf),
    ("c1", 0.0), ("h_bar_gain", -2.0), ("arena", 0.0), ("fov_half_angle", 4.0),
    ("fov_half_angle", 0.0),
])
def test_bad_scenario_fields_raise(field, value):
    sc = _build("head_on")
    with pytest.raises(ValueError, match=f"Scenario.{field}"):
        dataclasses.replace(sc, **{field: value})


def test_bad_scenario_shapes_raise():
    sc = _build("head_on")
    with pytest.raises(ValueError, match="initial_states"):
        dataclasses.replace(sc, initial_states=np.zeros((2, 5)))
    with pytest.raises(ValueError, match="goals"):
        dataclasses.replace(sc, goals=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="poi"):
        dataclasses.replace(sc, poi=np.zeros((2, 3)))


def test_make_scenario_unknown_name_raises():
    from marine_env.scenarios import make_scenario

    with pytest.raises(ValueError, match="nope"):
        make_scenario("nope", 4, np.random.default_rng(0), DEFAULT_VESSEL, 0.0)


# BUG (marine_env/scenarios.py, Scenario.__post_init__, lines ~50-66): the array fields are only
# shape-checked; NaN/inf in initial_states, goals or poi are accepted silently (the scalar fields
# are checked for finiteness). Expected: ValueError naming the field.
@pytest.mark.parametrize("field", ["initial_states", "goals", "poi"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_scenario_rejects_non_finite_arrays(field, bad):
    sc = _build("head_on")
    value = np.array(getattr(sc, field))
    value[1, 0] = bad
    try:
        dataclasses.replace(sc, **{field: value})
    except ValueError as err:
        assert field in str(err)
    else:
        pytest.fail(f"BUG: Scenario accepted {field} containing {bad} (expected ValueError "
                    f"naming Scenario.{field})")


# BUG (marine_env/scenarios.py, Scenario.__post_init__): a 0-d initial_states raises IndexError
# (``self.initial_states.shape[0]``) and a non-numeric scalar field raises numpy's TypeError
# from ``np.isfinite``, neither naming the field. Expected: ValueError naming the field.
@pytest.mark.parametrize("field,value", [("initial_states", 5.0), ("fov_radius", "22"),
                                         ("t_bar", None)])
def test_scenario_bad_kind_raises_value_error(field, value):
    sc = _build("head_on")
    try:
        dataclasses.replace(sc, **{field: value})
    except ValueError as err:
        assert field in str(err)
    except Exception as err:  # noqa: BLE001 - the bug: any other exception type
        pytest.fail(f"BUG: Scenario({field}={value!r}) raised {type(err).__name__}: {err} "
                    f"(expected ValueError naming Scenario.{field})")
    else:
        pytest.fail(f"BUG: Scenario accepted {field}={value!r}")
