"""Per-row elastic fallback, gain bounds, replay, pickling and the seed test of a Shield."""

from __future__ import annotations

import copy
import pickle
import re
from dataclasses import replace

import numpy as np
import pytest
from pettingzoo.test import parallel_seed_test

import marine_env
import shields.filter
from agents import RandomPolicy
from marine_env.safety import BarrierLayout
from shields import Shield, ShieldConfig
from shields.fallback import elastic_rows
from shields.solve.qp import QPStructure, Rows, Weights, assemble, unpack
from shields.solve.solver import solve


def far_pair(**options) -> tuple[Shield, np.ndarray]:
    """Two vessels, the estimate of vessel 1 (and its goal and point of interest) moved 60 m
    away: their pair row is far from active, so the agents share no active row."""
    env = Shield(marine_env.parallel_env(scenario="random", n_agents=2), **options)
    env.reset(seed=0)
    x_hat = env.unwrapped.x_hat
    x_hat[1, 0] += 60.0
    scenario = env.unwrapped.scenario
    shift = np.array([[0.0, 0.0], [60.0, 0.0]])
    moved = replace(scenario, goals=scenario.goals + shift, poi=scenario.poi + shift,
                    initial_states=scenario.initial_states)
    env.core.set_model(replace(env.core.model, scenario=moved))
    return env, x_hat


def infeasible_for_agent_0(x_hat: np.ndarray) -> np.ndarray:
    """Vessel 0 looks far away from its point of interest and turns further away: no action
    meets its view row (fixed by the shield's row set, not by this helper's numbers)."""
    x = x_hat.copy()
    x[0, 2] += 2.5
    x[0, 5] = 1.0
    return x


@pytest.mark.parametrize("row, accuracy", [("paper", 5e-4), ("sampled", 1e-2)])
def test_elastic_fallback_relaxes_only_the_rows_that_must_give(row, accuracy):
    env, x_hat = far_pair(slack_gain=False, clf_row=row)
    proposal = np.array([[0.2, -0.1], [0.4, 0.3]])
    _, feasible = env.filter(proposal, x_hat=x_hat)
    assert feasible.fallback == "none"
    applied, report = env.filter(proposal, x_hat=infeasible_for_agent_0(x_hat))
    assert report.fallback == "elastic" and report.status == "solved"
    names = env.unwrapped.layout.names
    relaxed = {names[k] for k in np.flatnonzero(report.relaxed_cbf > 0)}
    assert relaxed and all(name.endswith("[0]") for name in relaxed), relaxed
    assert report.fallback_agents(env.unwrapped.layout).tolist() == [True, False]
    # the feasible agent keeps the QP's answer (its rows and cost do not involve agent 0)
    # equal within the solver's accuracy: the sampled CLF row's epigraph variables (weight 1e-4,
    # the elastic re-solve on piqp, the plain QP on daqp) part them by 4.1e-3 (measured); agent 0
    # changes by far more
    np.testing.assert_allclose(applied[1], feasible.applied[1], atol=accuracy)
    assert not np.allclose(applied[0], feasible.applied[0], atol=5 * accuracy)


def test_elastic_amount_is_the_least_relaxation():
    """One row a_u <= -2 (impossible in the box): the elastic solve applies a_u = -1 and relaxes
    the row by exactly 1; the other rows stay unrelaxed."""
    structure = QPStructure(BarrierLayout(1), clf=False, slack_gain=False, elastic=True)
    tau_max = np.array([20.0, 3.0])
    rows = Rows(clf_lg=np.zeros((1, 2)), clf_rhs=np.zeros(1), v_hat=np.ones(1),
                cbf_lg=np.array([[1.0 / 20.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]),
                cbf_rhs=np.array([-2.0, 1.0, 1.0]), h_bar_hat=np.zeros(3))
    result = solve(assemble(rows, np.array([[0.5, 0.2]]), tau_max, structure,
                            Weights(1.0, 1.0, 0.0, 1.0, cbf_gain=1.0)))
    assert result.ok
    actions, _, _, elastic = unpack(result.z, structure)
    np.testing.assert_allclose(actions, [[-1.0, 0.2]], atol=1e-6)
    np.testing.assert_allclose(elastic, [1.0, 0.0, 0.0], atol=1e-6)


def test_elastic_priority_decides_which_row_gives():
    """Two rows that cannot both hold (a_u <= -0.5 and a_u >= 0.5): the row of the kind with the
    higher priority holds, the other gives by the whole gap."""
    structure = QPStructure(BarrierLayout(1), clf=False, slack_gain=False, elastic=True)
    rows = Rows(clf_lg=np.zeros((1, 2)), clf_rhs=np.zeros(1), v_hat=np.ones(1),
                cbf_lg=np.array([[1 / 20, 0, 0, 0], [-1 / 20, 0, 0, 0], [0, 0, 0, 0]]),
                cbf_rhs=np.array([-0.5, -0.5, 1.0]), h_bar_hat=np.zeros(3))  # h_R, h_phi, h_c
    for priority, holds in (((1, 10, 1, 1), 0), ((1, 1, 10, 1), 1)):
        weights = Weights(1.0, 1.0, 0.0, 1.0, 1.0, elastic_priority=priority)
        _, _, _, elastic = unpack(solve(assemble(rows, np.zeros((1, 2)), np.array([20.0, 3.0]),
                                                 structure, weights)).z, structure)
        assert elastic[holds] == pytest.approx(0.0, abs=1e-6)
        assert elastic[1 - holds] == pytest.approx(1.0, abs=1e-5)


def test_gain_bounds_in_the_qp():
    """delta_k <= gain_max everywhere and delta_k >= recovery_gain where h_bar_hat > 0."""
    structure = QPStructure(BarrierLayout(1), clf=False, slack_gain=True)
    rows = Rows(clf_lg=np.zeros((1, 2)), clf_rhs=np.zeros(1), v_hat=np.ones(1),
                cbf_lg=np.zeros((3, 4)), cbf_rhs=np.array([50.0, 1.0, 1.0]),
                h_bar_hat=np.array([-1.0, 0.5, -1.0]))
    problem = assemble(rows, np.zeros((1, 2)), np.array([20.0, 3.0]), structure,
                       Weights(1.0, 1.0, 0.0, 1.0, 1.0, gain_max=20.0, recovery_gain=2.0))
    np.testing.assert_array_equal(problem.lb[structure.cbf_slice], [0.0, 2.0, 0.0])
    np.testing.assert_array_equal(problem.ub[structure.cbf_slice], [20.0] * 3)
    _, _, dk, _ = unpack(solve(problem).z, structure)
    assert dk[1] >= 2.0 - 1e-7 and np.all(dk <= 20.0 + 1e-7)


def test_shield_bounds_the_gain_by_one_over_dt():
    env = Shield(marine_env.parallel_env(scenario="random", current="adversarial", gamma=0.5,
                                         max_time=6.0))
    observations, _ = env.reset(seed=7)
    policy = RandomPolicy(7)
    worst = 0.0
    while env.agents:
        observations, *_ = env.step(policy.predict(observations))
        worst = max(worst, np.nanmax(env.last_report.delta_cbf))
    assert worst <= 1.0 / env.unwrapped.dt + 1e-6


def _trajectory(env, seed: int, steps: int = 120) -> np.ndarray:
    observations, _ = env.reset(seed=seed)
    policy = RandomPolicy(seed)
    states = []
    for _ in range(steps):
        observations, *_ = env.step(policy.predict(observations))
        states.append(env.state())
    return np.array(states)


def make_stressed() -> Shield:
    return Shield(marine_env.parallel_env(scenario="random", current="adversarial", gamma=0.5,
                                          noise="uniform", eps=0.2))


def test_a_reused_shield_replays_a_seed_bit_for_bit():
    env = make_stressed()
    first = _trajectory(env, 11)
    _trajectory(env, 12)
    np.testing.assert_array_equal(_trajectory(env, 11), first)


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy])
def test_a_stepped_shield_pickles_and_replays(clone):
    env = make_stressed()
    reference = _trajectory(env, 11)
    twin = clone(env)  # stepped: its solver sessions are rebuilt on the next solve
    np.testing.assert_array_equal(_trajectory(twin, 11), reference)


def test_pettingzoo_seed_test_passes_on_a_shield():
    parallel_seed_test(lambda: Shield(marine_env.parallel_env(max_time=5.0)), num_cycles=50)


def test_timings_only_when_asked():
    env = Shield(marine_env.parallel_env(), timings_in_info=True)
    observations, _ = env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert infos["vessel_0"]["shield"]["solve_time"] > 0
    assert env.last_report.timings["filter"] > 0


@pytest.mark.parametrize("options, match", [
    ({"calibration.seed": "a"}, "calibration.seed"), ({"calibration.seed": -1}, "calibration.seed"),
    ({"calibration.samples": 5.5}, "calibration.samples"), ({"fallback": "pray"}, "fallback"),
    ({"qp.recovery_gain": -1.0}, "qp.recovery_gain"), ({"qp.gain_max_dt": 0.0}, "qp.gain_max_dt"),
    ({"elastic.priority": (1, 1)}, "elastic.priority")])
def test_bad_shield_options_name_the_option(options, match):
    with pytest.raises(ValueError, match=re.escape(f"ShieldConfig.{match}=")):
        ShieldConfig.from_options(options)


def test_numpy_integers_are_accepted_and_a_wrong_config_type_is_rejected():
    config = ShieldConfig(calibration={"seed": np.int64(3), "samples": np.int32(500)})
    assert config.calibration.seed == 3 and isinstance(config.calibration.samples, int)
    with pytest.raises(TypeError, match="ShieldConfig"):
        Shield(marine_env.parallel_env(), config="x")


def test_info_flags_each_reversal_of_the_applied_input():
    """A proposal that flips between full ahead and full astern (far from any barrier, pure
    filter) passes unchanged, so every step after the first is a reversal; a constant one
    never is."""
    env = Shield(marine_env.parallel_env(max_time=3.0), clf=False)
    env.reset(seed=0)
    flags = []
    for k in range(12):
        sign = 1.0 if k % 2 == 0 else -1.0
        _, _, _, _, infos = env.step({a: np.array([0.6 * sign, 0.0]) for a in env.agents})
        flags.append(infos["vessel_0"]["shield"]["reversal"])
        assert infos["vessel_0"]["shield_reversal"] == float(flags[-1])
    assert flags == [False] + [True] * 11
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, infos = env.step({a: np.array([0.6, 0.0]) for a in env.agents})
        assert not infos["vessel_0"]["shield"]["reversal"]


def test_the_elastic_rows_of_a_recovering_barrier_are_the_papers():
    """``shields.fallback.elastic_rows``: a barrier row outside its robust set (``h_bar_hat >
    0``) takes the ``paper`` margin's right-hand side and ``h_bar_hat`` in the elastic QP; the
    others keep theirs; the reverse-speed limit is dropped."""
    env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", noise="uniform", eps=0.2))
    env.reset(seed=9)  # a pair starts inside the bounds' band (h_bar_hat > 0)
    step = env.core.rows(env.unwrapped.x_hat)
    out = step.h_bar_hat > 0.0
    assert out.any() and not out.all() and np.any(step.qp_margin[out] > step.paper_margin[out])
    rows = elastic_rows(step.qp, step)
    assert rows.surge_floor is None
    np.testing.assert_array_equal(rows.h_bar_hat[~out], step.qp.h_bar_hat[~out])
    np.testing.assert_array_equal(rows.cbf_rhs[~out], step.qp.cbf_rhs[~out])
    np.testing.assert_array_equal(rows.h_bar_hat[out], step.paper_h_bar_hat[out])
    np.testing.assert_allclose(rows.cbf_rhs[out], (step.qp.cbf_rhs + step.qp_margin
                                                   - step.paper_margin)[out])


def test_recovering_pairs_give_way_less_with_the_papers_rows_in_the_elastic_qp(monkeypatch):
    """Random starts whose pair rows begin outside their robust sets (the env's start gap is
    below the shield's), random proposals through the pure filter: with the paper's rows for the
    recovering barriers the elastic fallback relaxes safety rows on under half as many
    agent-steps as with every margin kept, and no pair touches."""
    def relaxed_steps() -> int:
        env = Shield(marine_env.parallel_env(n_agents=4, scenario="random", noise="uniform",
                                             eps=0.2, max_cycles=100), clf=False)
        count = 0
        for seed in (9, 17, 27, 46, 56, 75):
            obs, _ = env.reset(seed=seed)
            policy = RandomPolicy(seed=seed)
            while env.agents:
                obs, _, _, _, infos = env.step(policy.predict(obs))
                assert all(i["h_ij_max"] <= 0.0 for i in infos.values())
                count += sum(i["shield"]["safety"] == "relaxed" for i in infos.values())
        return count

    ours = relaxed_steps()
    monkeypatch.setattr(shields.filter, "elastic_rows",
                        lambda rows, step: replace(rows, surge_floor=None))
    kept = relaxed_steps()
    assert ours < 0.5 * kept, (ours, kept)
