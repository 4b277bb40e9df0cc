"""The decentralized strategy's neighbourhood re-solve (``shields.strategies.cluster``): clusters
over the
step's pairs, a relaxed agent rescued by its partners' joint QP, agents outside kept bit for
bit, a cluster of every agent equal to the joint elastic QP, a worse answer refused."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from shields import FilterModel, SafetyFilter, ShieldConfig
from shields.fallback import RELAXED_TOL
from shields.report import SAFETY_COLUMN, SAFETY_STATUSES
from shields.solve.qp import QPStructure, Rows, assemble, unpack
from shields.solve.solver import solve
from shields.strategies import cluster
from shields.strategies.cluster import cluster_rows, clusters_of
from shields.strategies.decentralized import HalfRowLayout, NeighbourLayout


def _model(n: int, seed: int = 0) -> FilterModel:
    env = marine_env.parallel_env(n_agents=n, scenario="random", gamma=0.5,
                                  current="adversarial", eps=0.1, noise="uniform")
    env.reset(seed=seed)
    return FilterModel.from_env(env)


def test_options_are_validated():
    with pytest.raises(ValueError, match=r"ShieldConfig\.cluster\.resolve=1"):
        ShieldConfig(cluster={"resolve": 1})
    with pytest.raises(ValueError, match=r"ShieldConfig\.cluster\.hops=-1"):
        ShieldConfig(cluster={"hops": -1})
    with pytest.raises(ValueError,
                       match=r"ShieldConfig\.cluster\.solver='cplex'.*installed solvers"):
        ShieldConfig(cluster={"solver": "cplex"})


def _components(members, pairs):
    """Connected components of ``members`` over ``pairs`` (plain search)."""
    left, out = set(members), []
    while left:
        stack, seen = [min(left)], set()
        while stack:
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            stack += [b for a, b in pairs if a == i and b in left]
            stack += [a for a, b in pairs if b == i and a in left]
        out.append(sorted(seen))
        left -= seen
    return sorted(out)


@pytest.mark.parametrize("hops", [0, 1, 2])
def test_clusters_are_the_components_of_the_seeds_and_their_hops(hops):
    rng = np.random.default_rng(hops)
    for _ in range(50):
        n = 12
        pairs = np.array(sorted({tuple(sorted(rng.choice(n, 2, replace=False)))
                                 for _ in range(rng.integers(0, 14))}), dtype=np.int64)
        pairs = pairs.reshape(-1, 2)
        seeds = rng.uniform(size=n) < 0.2
        c = clusters_of(seeds, pairs, n, hops)
        chosen = set(np.flatnonzero(seeds))
        for _ in range(hops):  # agents within `hops` hops of a seed
            near = {b for a, b in pairs.tolist() if a in chosen}
            chosen |= near | {a for a, b in pairs.tolist() if b in chosen}
        found = [c.members[c.start[i]:c.start[i + 1]].tolist() for i in range(c.n_clusters)]
        assert sorted(found) == _components(chosen, pairs.tolist())
        # rows: every pair touching a cluster, then 3 own barriers per cluster agent
        touching = [m for m, (a, b) in enumerate(pairs.tolist()) if a in chosen or b in chosen]
        assert c.barriers[:len(touching)].tolist() == touching
        assert len(c.barriers) == len(touching) + 3 * len(chosen)


def _chain(b01: float = -0.8):
    """Six agents, the chain of pairs 0-1-2-3-4 on the surge inputs and agent 5 alone (rows in
    normalized units, ``l a <= b``, no gain term: ``h_bar_hat = 0`` on the pairs). Agent 1
    sits between two pairs that ask it to brake (0-1) and to speed up (1-2): its two halves
    are infeasible together, while 0 and 2 can take the load; 2-3 pushes agent 3 down, which
    the boundary pair 3-4 (agent 4 outside the cluster, its action fixed) limits."""
    model = _model(6)
    tau_max = model.action_scale
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    layout = NeighbourLayout(6, pair_array=pairs)
    k = layout.n_barriers
    lg = np.zeros((k, 4))
    surge = [(-1.0, 1.0, b01), (-1.0, 1.0, -0.8), (-1.0, 1.0, 0.6), (-1.0, 1.0, 0.5)]
    rhs = np.ones(k)
    for m, (first, second, b) in enumerate(surge):
        lg[m, 0], lg[m, 2], rhs[m] = first / tau_max[0], second / tau_max[0], b
    lg[4 + 5] = [1.0 / tau_max[0], 0.0, 0.0, 0.0]  # agent 5's range row binds alone
    rhs[4 + 5] = -0.3
    h_bar_hat = np.concatenate([np.zeros(4), -np.ones(k - 4)])
    rows = Rows(clf_lg=np.zeros((6, 2)), clf_rhs=np.zeros(6), v_hat=np.zeros(6), cbf_lg=lg,
                cbf_rhs=rhs, h_bar_hat=h_bar_hat)
    proposal = np.zeros((6, 2))
    proposal[4, 0], proposal[5, 0] = 0.3, 0.2
    return model, layout, rows, proposal


def _block_diagonal_answer(core, layout, rows, proposal):
    """The agents' QPs as the filter solves them: plain, elastic, shares moved; unpacked."""
    plan, c = core.strategy, core.config
    halves = HalfRowLayout.of(layout)
    plain_s, elastic_s = (QPStructure(halves, c.clf, c.slack_gain, elastic=e)
                          for e in (False, True))
    tau_max = core.model.action_scale
    half = plan.qp_rows(rows, layout, proposal)
    plain = solve(assemble(half, proposal, tau_max, plain_s, core.weights), "batch")
    assert not plain.ok  # agent 1's halves are infeasible together
    result = solve(assemble(half, proposal, tau_max, elastic_s, core.weights), "batch",
                   plain=plain)
    again = plan.retry_rows(half, result.z, elastic_s, layout)
    if again is not None:
        third = solve(assemble(again, proposal, tau_max, elastic_s, core.weights), "batch",
                      plain=result)
        plan.accept_retry(third.ok)
        result = third if third.ok else result
    return plan.unpack(result.z, elastic_s, layout)


def _joint_rows_hold(rows, layout, actions, gains, tau_max, tol=1e-6):
    """Every row of the step in its joint form at ``actions`` with the reported ``gains``."""
    tau = actions * tau_max
    lhs = np.einsum("kc,kc->k", rows.cbf_lg[:, :2], tau[layout.agent_a])
    pair = layout.has_b
    lhs[pair] += np.einsum("kc,kc->k", rows.cbf_lg[pair, 2:], tau[layout.agent_b[pair]])
    return lhs + gains * rows.h_bar_hat <= rows.cbf_rhs + tol


def test_joint_re_solve_meets_what_the_halves_could_not():
    model, layout, rows, proposal = _chain()
    core = SafetyFilter(model, ShieldConfig(mode="decentralized", clf=False, cluster={"hops": 1}))
    answer = _block_diagonal_answer(core, layout, rows, proposal)
    actions, _, gains, elastic = answer
    assert elastic.max() > RELAXED_TOL  # the block-diagonal answer relaxes some rows
    assert not _joint_rows_hold(rows, layout, actions, gains, model.action_scale).all()
    outcome = core.strategy.resolve(rows, layout, proposal, answer, core.weights)
    new_actions, new_d1, new_gains, new_elastic = outcome.answer
    assert "1 taken" in outcome.message
    assert new_elastic.max() <= RELAXED_TOL  # no row relaxed after the re-solve
    assert np.all(np.abs(new_actions) <= 1.0 + 1e-9)
    assert _joint_rows_hold(rows, layout, new_actions, new_gains, model.action_scale).all()
    # agent 3 used more of pair 3-4 than its half: the remaining budget with a_4 fixed
    half = core.strategy.qp_rows(rows, layout, proposal)
    assert -new_actions[3, 0] > half.cbf_rhs[3] + 1e-3
    # agents outside the cluster {0, 1, 2, 3} (seeds 0-2, one hop) keep the block-diagonal
    # answer bit for bit
    np.testing.assert_array_equal(new_actions[4:], actions[4:])
    own_45 = [4 + 4, 4 + 5, 4 + 6 + 4, 4 + 6 + 5, 4 + 12 + 4, 4 + 12 + 5]
    np.testing.assert_array_equal(new_gains[own_45], gains[own_45])
    np.testing.assert_array_equal(new_elastic[own_45], elastic[own_45])
    assert np.isnan(new_d1).all()  # no CLF rows here


def test_the_boundary_row_gets_the_remaining_budget():
    model, layout, rows, _ = _chain()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(6, 2))
    seeds = np.array([False, False, True, False, False, False])
    c = clusters_of(seeds, layout.pairs, 6, 0)
    joint, lay = cluster_rows(rows, layout, c, actions, model.action_scale)
    assert c.members.tolist() == [2] and not lay.has_b.any()
    tau = actions * model.action_scale
    # pairs 1-2 (agent 2 second) and 2-3 (agent 2 first), each with its partner fixed
    np.testing.assert_allclose(joint.cbf_rhs[0], rows.cbf_rhs[1] - rows.cbf_lg[1, :2] @ tau[1])
    np.testing.assert_allclose(joint.cbf_rhs[1], rows.cbf_rhs[2] - rows.cbf_lg[2, 2:] @ tau[3])
    np.testing.assert_array_equal(joint.cbf_lg[0, :2], rows.cbf_lg[1, 2:])
    np.testing.assert_array_equal(joint.cbf_lg[1, :2], rows.cbf_lg[2, :2])


def test_a_cluster_that_relaxes_more_is_refused():
    """Pair 0-1 asks a_0 - a_1 >= 2.5 within the box: no joint answer meets it. An answer that
    claims less relaxation than the joint QP can reach is kept as it is."""
    model, layout, rows, proposal = _chain(b01=-2.5)
    core = SafetyFilter(model, ShieldConfig(mode="decentralized", clf=False))
    k = layout.n_barriers
    elastic = np.zeros(k)
    elastic[0] = 1e-3
    answer = (np.zeros((6, 2)), np.full(6, np.nan), np.zeros(k), elastic)
    outcome = core.strategy.resolve(rows, layout, proposal, answer, core.weights)
    assert "0 taken" in outcome.message
    for kept, given in zip(outcome.answer, answer):
        np.testing.assert_array_equal(kept, given)


def _crowd(n: int = 6, seed: int = 3):
    """``n`` agents within a few metres, moving: most pairs within the neighbour bound."""
    model = _model(n, seed)
    rng = np.random.default_rng(seed)
    x_hat = model.scenario.initial_states.copy()
    x_hat[:, :2] = model.scenario.goals.mean(axis=0) + rng.uniform(-3, 3, size=(n, 2))
    x_hat[:, 2] = rng.uniform(-np.pi, np.pi, size=n)
    x_hat[:, 3] = rng.uniform(0.2, 0.8, size=n)
    return model, x_hat


@pytest.mark.parametrize("seed", [3, 4])
def test_a_cluster_of_every_agent_is_the_joint_elastic_qp(seed):
    """Every agent seeded and in one cluster per component: the answer is the centralized
    elastic QP's on the same rows (the step's pairs in joint form), solved apart by piqp."""
    model, x_hat = _crowd(seed=seed)
    # equal elastic priorities: with the view rows' default 1e4 the objective nears 1e8 and the
    # two solvers' stopping tolerances alone part the answers by up to 4e-3 (measured)
    core = SafetyFilter(model, ShieldConfig.from_options({
        "mode": "decentralized", "calibration.seed": seed, "goal.row": "paper",
        "elastic.priority": (1.0, 1.0, 1.0, 1.0)}))
    plan = core.strategy
    layout = plan.layout(x_hat)
    assert layout.n_pairs >= 5
    rows = core.rows(x_hat, layout).qp
    proposal = np.random.default_rng(seed).uniform(-1, 1, size=(6, 2))
    n, k = layout.n_agents, layout.n_barriers
    elastic = np.zeros(n + k)
    elastic[n + layout.n_pairs:] = 1e3  # every agent's own rows "relaxed": all seeded
    answer = (np.zeros((n, 2)), np.zeros(n), np.zeros(k), elastic)
    outcome = plan.resolve(rows, layout, proposal, answer, core.weights)
    assert "1 taken" in outcome.message or "2 taken" in outcome.message
    actions, d1, gains, relaxed = outcome.answer
    joint = QPStructure(layout, True, True, elastic=True)
    central = solve(assemble(rows, proposal, model.action_scale, joint, core.weights), "piqp")
    assert central.ok
    a_c, d1_c, gains_c, relaxed_c = unpack(central.z, joint)
    np.testing.assert_allclose(actions, a_c, atol=1e-5)
    np.testing.assert_allclose(d1, d1_c, atol=1e-4)
    np.testing.assert_allclose(relaxed, relaxed_c, atol=1e-6)
    # gains at their bound 0 with a zero multiplier: both interior points stop inside it
    # (measured: up to 2.2e-2 with piqp, the Munk-aware view rows putting tau_u in every view
    # row): the gain's cost, 0.1 delta^2, is flat against the elastic terms' 1e3
    np.testing.assert_allclose(gains, gains_c, atol=3e-2)


@pytest.mark.parametrize("option, limit, expected", [("auto", 16, "batch"), ("auto", 5, "daqp"),
                                                     ("piqp", 16, "piqp"), ("batch", 5, "batch")])
def test_the_re_solve_takes_the_block_solver_up_to_its_cluster_size_and_piqp_above(
        monkeypatch, option, limit, expected):
    """``cluster_solver="auto"``: the compiled block solver while the largest cluster has at
    most ``CLUSTER_BATCH_MAX_AGENTS`` agents (here one cluster of 6), above it the joint QP's
    size picks (``shields.solve.solver.resolve_solver``: daqp for these 6, piqp for large ones); a
    named solver is used as named; the answers agree."""
    model, x_hat = _crowd(seed=3)
    calls, real = [], cluster.solve
    monkeypatch.setattr(cluster, "solve", lambda problem, solver, tol: calls.append(solver)
                        or real(problem, solver, tol))
    monkeypatch.setattr(cluster, "CLUSTER_BATCH_MAX_AGENTS", limit)
    answers = []
    for solver in (option, "piqp" if expected == "batch" else "batch"):
        core = SafetyFilter(model, ShieldConfig.from_options({  # equal priorities: as above
            "mode": "decentralized", "goal.row": "paper", "cluster.solver": solver,
            "elastic.priority": (1.0, 1.0, 1.0, 1.0)}))
        layout = core.strategy.layout(x_hat)
        rows = core.rows(x_hat, layout).qp
        n, k = layout.n_agents, layout.n_barriers
        elastic = np.zeros(n + k)
        elastic[n + layout.n_pairs:] = 1e3  # every agent seeded: one cluster of all 6
        answer = (np.zeros((n, 2)), np.zeros(n), np.zeros(k), elastic)
        proposal = np.random.default_rng(3).uniform(-1, 1, size=(n, 2))
        outcome = core.strategy.resolve(rows, layout, proposal, answer, core.weights)
        assert "agents 6)" in outcome.message
        answers.append(outcome.answer)
    assert calls[0] == expected and calls[1] != expected
    np.testing.assert_allclose(answers[0][0], answers[1][0], atol=1e-5)
    np.testing.assert_allclose(answers[0][3], answers[1][3], atol=1e-6)


@pytest.mark.parametrize("clf_row", ["paper", "sampled"])
def test_filter_reports_the_re_solve_and_its_time(clf_row):
    """In a crowd under current and noise some steps fall back; where the re-solve ran, the
    report says so and times it, and no barrier row it left relaxed is unflagged; an agent with
    a relaxed row is never reported certified (its barrier's own certificate may still hold
    where the joint action meets the full row, ``shields.certificate``); with the option off it
    never runs."""
    env = marine_env.parallel_env(n_agents=16, scenario="random", gamma=0.5,
                                  current="adversarial", eps=0.2, noise="uniform")
    env.reset(seed=7)
    model = FilterModel.from_env(env)
    centre = model.scenario.goals.mean(axis=0)
    runs = {}
    for on in (True, False):
        rng = np.random.default_rng(7)
        core = SafetyFilter(model, ShieldConfig.from_options({
            "mode": "decentralized", "cluster.resolve": on, "goal.row": clf_row}))
        seen = 0
        for _ in range(40):
            x_hat = model.scenario.initial_states.copy()
            x_hat[:, :2] = centre + rng.uniform(-4, 4, size=(16, 2))
            x_hat[:, 3] = rng.uniform(0.3, 1.0, size=16)
            _, report = core.filter(x_hat, rng.uniform(-1, 1, size=(16, 2)))
            ran = "clusters re-solved" in report.message
            assert ran == (report.timings["cluster"] > 0.0)
            flagged = report.fallback_agents(core.layout)
            relaxed = report.relaxed_cbf > 0.0
            assert flagged[core.layout.agent_a[relaxed]].all()
            table = report.agent_table(core.layout)
            status = table[:, SAFETY_COLUMN].astype(int)
            owners = np.unique(np.concatenate([core.layout.agent_a[relaxed],
                                               core.layout.agent_b[relaxed]]))
            assert not (status[owners] == SAFETY_STATUSES.index("certified")).any()
            seen += ran
        runs[on] = seen
    assert runs[True] > 0 and runs[False] == 0
