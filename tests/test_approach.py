"""agents.approach: the observer reads the current, the guidance goes astern when the wanted
water velocity is behind the bow, and the planner brings the paper's vessels into their goal
sets under a current behind the shield's barriers. Seeds 7xx: not in any figure."""

import numpy as np
import pytest

import marine_env
from agents import metrics
from agents.approach import ApproachPlanner, Observer, PlannerConfig
from agents.approach_plan import DRIFT, HOLD, STEER, VIA, _hold_point, candidates, guide, plan
from marine_env.physics import pack_vessel
from marine_env.vessel import DEFAULT_VESSEL
from shields import Shield

VP = np.concatenate([pack_vessel(DEFAULT_VESSEL), DEFAULT_VESSEL.tau_max])
GAINS = np.array([1.5, 2.5, 1.5, 0.6, 0.5, 1.0])  # PlannerConfig's defaults


def _current_error(eps: float, seconds: float, seed: int) -> float:
    """|current estimate - true current| of every vessel after ``seconds`` of the planner
    driving the paper's scenario under a constant current of 0.3 m/s (no shield)."""
    env = marine_env.parallel_env(scenario="paper", current="constant", gamma=0.3, eps=eps,
                                  noise="uniform" if eps > 0 else "none")
    observations, _ = env.reset(seed=seed)
    planner = ApproachPlanner.for_env(env)
    for _ in range(int(round(seconds / env.dt))):
        observations, *_ = env.step(planner.predict(observations, env))
    states = env.state().reshape(-1, 6)
    true = env._current(env._step_count * env.dt, states)
    return float(np.abs(planner.observer.current - true).max())


def test_the_observer_reads_a_constant_current_exactly_and_within_a_fifth_of_it_at_eps_half():
    assert _current_error(0.0, 6.0, seed=701) < 0.02
    assert _current_error(0.5, 12.0, seed=702) < 0.1


def test_the_observer_recovers_the_goal_relative_state_from_the_observation():
    env = marine_env.parallel_env(scenario="paper")
    observations, _ = env.reset(seed=703)
    obs = np.stack([observations[a] for a in env.possible_agents]).astype(float)
    state, poi = Observer.measure(obs)
    true = env.state().reshape(-1, 6)
    np.testing.assert_allclose(state[:, :2], true[:, :2] - env.scenario.goals, atol=1e-5)
    np.testing.assert_allclose(state[:, 2:], true[:, 2:], atol=1e-5)
    np.testing.assert_allclose(poi, env.scenario.poi - env.scenario.goals, atol=1e-4)


def test_guidance_goes_astern_for_a_wanted_velocity_behind_the_bow_and_holds_the_cone():
    rest = np.zeros(6)  # at the goal, bow east, point of interest 4 m east
    poi, still = np.array([4.0, 0.0]), np.zeros(2)
    tau_u, tau_r = guide(rest, -2.0, 0.0, False, 1.0, still, poi, 0.3, 0.2, VP, GAINS)
    assert tau_u < 0 and abs(tau_r) < 1e-9  # astern, bow kept on the point of interest
    tau_u, tau_r = guide(rest, 2.0, 0.0, False, 1.0, still, poi, 0.3, 0.2, VP, GAINS)
    assert tau_u > 0
    # an aim point due north: the heading is clipped to the cone's edge (a left turn), not 90 deg
    tau_u, tau_r = guide(rest, 0.0, 2.0, False, 1.0, still, poi, 0.3, 0.2, VP, GAINS)
    assert tau_r > 0
    assert tau_r == pytest.approx(DEFAULT_VESSEL.m33 * 1.5 * 0.3)
    # drifting: zero water speed held, the bow on the point of interest
    assert guide(rest, 0.0, 2.0, True, 1.0, still, poi, 0.3, 0.2, VP, GAINS) == (0.0, 0.0)


def test_candidates_are_drift_then_goal_and_rings_per_cap():
    cand = candidates((0.5, 1.0), 4, (0.6, 1.2), via=False)
    assert cand.shape == (1 + 2 * (1 + 2 * 4), 4)
    assert tuple(cand[0]) == (0.0, 0.0, 0.0, DRIFT)
    assert np.all(cand[1:, 3] == STEER) and set(cand[1:, 2]) == {0.6, 1.2}
    np.testing.assert_allclose(np.hypot(cand[2:6, 0], cand[2:6, 1]), 0.5)
    with_via = candidates((0.5, 1.0), 4, (0.6, 1.2), via=True)
    assert with_via.shape == (1 + 2 * (1 + 2 * 2 * 4), 4)
    assert np.sum(with_via[:, 3] == VIA) == 2 * 2 * 4


def test_a_waypoint_candidate_backs_off_and_comes_in_again_in_its_rollout():
    """At rest 0.3 m beside the goal, bow on the point of interest, no current: drifting
    stays put (V stays above the set); the plan with waypoints finds a lower V."""
    state = np.array([[0.0, -0.3, 0.0, 0.0, 0.0, 0.0]])
    poi = np.array([[4.0, 0.0]])
    still = np.zeros((1, 2))

    def best_score(via: bool) -> float:
        cand = candidates((0.6, 1.2, 2.0), 8, (0.6, 1.0), via=via)
        _, _, score = plan(state, still, poi, cand, VP, GAINS, 0.2, 0.95, 2.3, 0.2, 0.3, 12.0,
                           0.2, 0.0, 0.3, 0.5, 0.25, np.array([-1]), 0.0, 0.08, np.zeros(1))
        return float(score[0])

    assert best_score(via=True) < best_score(via=False)


def test_hold_candidates_aim_short_of_the_goal_on_the_line_from_the_point_of_interest():
    cand = candidates((0.5,), 4, (0.6, 1.2), hold=(0.15, 0.3))
    holds = cand[cand[:, 3] == HOLD]
    assert holds.shape == (2, 4) and tuple(holds[:, 0]) == (0.15, 0.3)
    assert set(holds[:, 2]) == {0.6}  # the first cap
    assert cand.shape[0] == 2 + candidates((0.5,), 4, (0.6, 1.2)).shape[0]
    np.testing.assert_allclose(_hold_point(0.3, np.array([0.0, 4.0])), (0.0, -0.3), atol=1e-12)


def test_hold_guidance_keeps_its_side_of_the_cone_for_a_wanted_velocity_across_the_bearing():
    """Bow at the cone's left edge, the wanted water velocity just behind abeam (a current
    setting south-east): the entry guidance flips the bow to the right edge to go astern, the
    hold guidance keeps it and goes ahead."""
    cone = 0.8
    state = np.array([0.0, 0.0, cone, 0.0, 0.0, 0.0])  # at its aim point: g = -w
    poi, current = np.array([4.0, 0.0]), np.array([0.02, -0.2])
    _, flip = guide(state, 0.0, 0.0, False, 0.6, current, poi, cone, 0.2, VP, GAINS)
    tau_u, keep = guide(state, 0.0, 0.0, False, 0.6, current, poi, cone, 0.2, VP, GAINS, True)
    assert flip < 0 and flip == pytest.approx(-DEFAULT_VESSEL.tau_r_max)  # a 1.6 rad turn
    assert abs(keep) < 1e-9 and tau_u > 0  # the bow stays, ahead


def test_once_in_the_set_the_stay_term_picks_holding_over_drifting_off_in_a_cross_current():
    """At the hold point, bow on the point of interest, 0.1 m/s setting south: drifting leaves
    the set within the horizon, holding does not; only the stay term tells them apart."""
    poi, current = np.array([[4.0, 0.0]]), np.array([[0.0, -0.1]])
    state = np.array([[-0.15, 0.0, 0.0, 0.0, 0.0, 0.0]])
    cand = candidates((0.6, 1.2), 8, (0.6, 1.0), hold=(0.15,))

    def chosen(weight: float) -> float:
        best, _, _ = plan(state, current, poi, cand, VP, GAINS, 0.8, 0.95, 2.3, 0.2, 0.3, 5.0,
                          0.2, 0.05, 0.3, 0.5, 0.25, np.array([-1]), 0.0, 0.08,
                          np.array([weight]))
        return cand[best[0], 3]

    assert chosen(1.0) == HOLD
    assert chosen(0.0) != HOLD


def test_the_stay_term_switches_on_per_vessel_once_its_estimated_v_is_below_the_hold_level():
    from marine_env.observations import observations

    goals = np.array([[0.0, 0.0], [10.0, 0.0]])
    poi = goals + np.array([4.0, 0.0])
    x = np.zeros((2, 6))
    x[0, 0] = -0.15  # at its hold point, at rest, bow on the point of interest (V = 0.012)
    x[1, 0] = 5.0  # 5 m short of its goal
    obs = observations(x, goals, poi, 0, 20.0)
    planner = ApproachPlanner(eps=0.0)
    planner.predict({"a": obs[0], "b": obs[1]})
    assert planner.entered.tolist() == [True, False]
    planner.predict({"a": obs[0], "b": obs[1]})  # next step: stays switched on
    assert planner.entered.tolist() == [True, False]


@pytest.mark.parametrize("bad, match", [
    ({"horizon": 0.0}, "horizon"), ({"step": 9.0}, "step"), ({"radii": ()}, "radii"),
    ({"caps": (0.5, -1.0)}, "caps"), ({"cone": 4.0}, "cone"), ({"directions": 0}, "directions"),
    ({"velocity_gain": 1.5}, "velocity_gain"), ({"time_weight": -1.0}, "time_weight"),
    ({"hold": (0.1, -0.2)}, "hold"), ({"hold_weight": -1.0}, "hold_weight"),
    ({"hold_gain": 0.0}, "hold_gain"), ({"hold_turn": np.nan}, "hold_turn")])
def test_planner_config_names_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        PlannerConfig(**bad)


def test_planner_refuses_a_bad_eps():
    with pytest.raises(ValueError, match="eps=-0.1"):
        ApproachPlanner(eps=-0.1)


def _shielded_episode(policy: str, gamma: float, eps: float, seed: int) -> dict:
    env = Shield(marine_env.parallel_env(scenario="paper", current="time_varying", gamma=gamma,
                                         eps=eps, noise="uniform" if eps > 0 else "none"),
                 clf=policy == "zero", cbf_slack_weight=0.01)
    observations, _ = env.reset(seed=seed)
    base = env.unwrapped
    planner = ApproachPlanner.for_env(env) if policy == "approach" else None
    v, t, actions, h_max = [], [], [], []
    while env.agents:
        proposal = (planner.predict(observations, env) if planner is not None else
                    {a: np.zeros(2, np.float32) for a in observations})
        observations, _, _, _, infos = env.step(proposal)
        rows = [infos[a] for a in base.possible_agents]
        v.append([i["V"] for i in rows])
        t.append(rows[0]["t"])
        actions.append([i["shield"]["applied"] for i in rows])
        h_max.append([i["h_max"] for i in rows])
    return metrics.episode_summary(v, t, actions, h_max, base.scenario.goal_level, base.t_bar)


def test_the_planner_brings_three_of_four_in_by_t_bar_under_a_current_without_chatter():
    """gamma = 0.3, eps = 0, time-varying current (the pure QP alone: 1/10 seeds all in)."""
    planned = _shielded_episode("approach", 0.3, 0.0, seed=704)
    assert planned["fraction_reached"] >= 0.75
    assert not planned["violation"]
    assert planned["chatter"] <= 0.05  # the input seldom flips between its bounds


def test_the_planner_takes_the_envs_eps_and_geometry_at_each_episode_and_is_registered():
    from agents.registry import policy_factory

    planner = policy_factory("approach")(0)
    assert isinstance(planner, ApproachPlanner) and planner.eps == 0.0
    env = Shield(marine_env.parallel_env(scenario="circle", eps=0.5, noise="uniform"))
    observations, _ = env.reset(seed=705)
    actions = planner.predict(observations, env)
    assert planner.eps == 0.5 and planner.cone == pytest.approx(0.2)
    assert set(actions) == set(env.agents)
    assert all(a.shape == (2,) and np.all(np.abs(a) <= 1) for a in actions.values())
