"""agents.metrics: chatter and goal semantics on constructed sequences."""

import numpy as np
import pytest

from agents import metrics


def _one_channel(values):
    return np.array(values, dtype=float).reshape(-1, 1, 1)


def test_reversals_flag_sign_changes_larger_than_half_the_range():
    a = _one_channel([0.9, -0.2, 0.5, -0.6, -1.0, 1.0, 0.0])
    flags = metrics.reversals(a)[:, 0]
    #                 first  0.9>-0.2  -0.2>0.5  0.5>-0.6  same sign  -1>1  1>0 (no sign change)
    assert flags.tolist() == [False, True, False, True, False, True, False]
    assert metrics.chatter_fraction(a) == pytest.approx(3 / 6)


def test_a_jump_of_exactly_half_the_range_is_not_a_reversal():
    assert not metrics.reversals(_one_channel([0.5, -0.5]))[1, 0]
    assert metrics.reversals(_one_channel([0.5, -0.5 - 1e-9]))[1, 0]


def test_any_channel_reverses_the_agent_step_and_agents_are_separate():
    a = np.zeros((3, 2, 2))
    a[:, 0, 1] = [1.0, -1.0, -1.0]  # agent 0 flips its yaw channel once
    a[:, 1, 0] = [0.3, -0.3, 0.3]  # agent 1 crosses zero smoothly
    flags = metrics.reversals(a)
    assert flags.tolist() == [[False, False], [True, False], [False, False]]
    assert metrics.chatter_fraction(a) == pytest.approx(1 / 4)
    assert metrics.reversal_flags(a[0], a[1]).tolist() == [True, False]


def test_period_two_bang_bang_is_full_chatter():
    a = _one_channel(np.tile([1.0, -1.0], 50))
    assert metrics.chatter_fraction(a) == 1.0
    assert metrics.chatter_fraction(a[:1]) == 0.0


@pytest.mark.parametrize("bad", [np.zeros((4, 2)), np.full((3, 1, 2), np.nan)])
def test_bad_actions_raise(bad):
    with pytest.raises(ValueError, match="actions"):
        metrics.reversals(bad)
    with pytest.raises(ValueError, match="reversal_flags"):
        metrics.reversal_flags(np.zeros((2, 2)), np.zeros((3, 2)))


def test_goal_entries_first_entry_by_t_bar_and_time_in_set_after():
    t = np.arange(1.0, 7.0)
    v = np.array([[1.0, 0.5, 0.09, 0.2, 0.05, 0.05],   # in at t = 3, then 3 of 4 steps in
                  [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],      # never
                  [1.0, 1.0, 1.0, 1.0, 0.1, 0.3]]).T   # in at t = 5 (on the level), after T_bar
    goal = metrics.goal_entries(v, t, goal_level=0.1, t_bar=3.0)
    assert goal["entry_time"] == [3.0, None, 5.0]
    assert goal["reached"] == [True, False, False]
    assert goal["time_in_set"] == [pytest.approx(0.75), None, pytest.approx(0.5)]
    with pytest.raises(ValueError, match="goal_entries"):
        metrics.goal_entries(v, t[:-1], 0.1, 3.0)


def test_episode_summary_aggregate_and_frontier():
    t = np.array([1.0, 2.0])
    reach = metrics.episode_summary(np.array([[0.05], [0.05]]), t, np.zeros((2, 1, 2)),
                                    np.array([[-1.0], [-0.5]]), 0.1, 30.0,
                                    fallback=np.array([[False], [True]]))
    miss = metrics.episode_summary(np.array([[1.0], [1.0]]), t, _one_channel([1, -1]),
                                   np.array([[-1.0], [0.2]]), 0.1, 30.0)
    assert reach["all_reached"] and reach["mean_entry_time"] == 1.0
    assert miss["min_V"] == [1.0] and reach["final_V"] == [0.05]
    assert reach["worst_h"] == -0.5 and not reach["violation"]
    assert reach["fallback_fraction"] == 0.5 and reach["chatter_without_fallback"] is None
    t3, flips = np.arange(1.0, 4.0), _one_channel([1.0, -1.0, 1.0])
    split = metrics.episode_summary(np.ones((3, 1)), t3, flips, -np.ones((3, 1)), 0.1, 30.0,
                                    fallback=np.array([[True], [False], [False]]))
    assert split["chatter"] == 1.0 and split["chatter_without_fallback"] == 1.0
    with pytest.raises(ValueError, match="fallback"):
        metrics.episode_summary(np.ones((3, 1)), t3, flips, -np.ones((3, 1)), 0.1, 30.0,
                                fallback=np.array([True, False, False]))
    assert not miss["all_reached"] and miss["violation"] and miss["chatter"] == 1.0
    both = metrics.aggregate([reach, miss])
    assert both["all_reached"] == 0.5 and both["violations"] == 1
    assert both["chatter"]["mean"] == 0.5 and both["worst_h"] == 0.2
    assert both["fraction_reached"] == {"mean": 0.5, "std": 0.5}
    cells = {0.0: {"all_reached": 1.0}, 0.1: {"all_reached": 0.8}, 0.2: {"all_reached": 0.5},
             0.3: {"all_reached": 0.9}}
    assert metrics.frontier(cells) == 0.1  # 0.3 meets it again, but 0.2 does not
    assert metrics.frontier({0.0: {"all_reached": 0.7}}) is None
    with pytest.raises(ValueError):
        metrics.aggregate([])


def test_miss_geometry_classifies_a_stall_beside_the_goal_and_skips_agents_that_reached():
    # agent 0: 0.5 m from its goal, the goal 90 deg off the bow, the POI dead ahead (a stall at
    # the view set); agent 1: 3 m short with the goal ahead; agent 2 reached (not counted)
    states = np.zeros((3, 6))
    states[:, :2] = [[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]
    goals = np.array([[0.0, 0.5], [13.0, 0.0], [20.0, 0.1]])
    poi = np.array([[8.0, 0.0], [10.0, 8.0], [28.0, 0.0]])
    out = metrics.miss_geometry(states, goals, poi, [False, False, True])
    assert out["misses"] == 2 and out["near"] == 1 and out["near_off_bow"] == 1
    assert out["distance"] == pytest.approx([0.5, 3.0])
    assert out["goal_off_bow"] == pytest.approx([np.pi / 2, 0.0])
    assert out["poi_off_bow"] == pytest.approx([0.0, np.pi / 2])
    # heading turned to the goal: no longer off the bow (the angle wraps through -pi)
    states[0, 2] = np.pi / 2 - 2 * np.pi
    assert metrics.miss_geometry(states, goals, poi, [False, True, True])["near_off_bow"] == 0
    with pytest.raises(ValueError, match="miss_geometry"):
        metrics.miss_geometry(states[:, :4], goals, poi, [False] * 3)


def test_aggregate_sums_the_misses_over_seeds():
    a = metrics.episode_summary(np.array([[1.0, 0.05]]), np.array([0.05]), np.zeros((1, 2, 2)),
                                np.array([[-1.0, -1.0]]), 0.1, 30.0)
    states = np.zeros((2, 6))
    a["misses"] = metrics.miss_geometry(states, np.array([[0.0, 0.6], [1.0, 0.0]]),
                                        np.array([[5.0, 0.0], [5.0, 0.0]]), a["reached"])
    out = metrics.aggregate([a, a])
    assert (out["misses"], out["near"], out["near_off_bow"]) == (2, 2, 2)
    assert out["miss_distance_median"] == pytest.approx(0.6)
