"""The QP: a hand-solvable instance, the box, Theorem 1(i) feasibility, failures and fallback."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env
from marine_env.safety import BarrierLayout
from shields import Shield
from shields.solve.qp import QPStructure, Rows, Weights, assemble, unpack
from shields.solve.solver import PiqpSession, solve


def one_agent_rows(**overrides) -> Rows:
    """One agent, no pairs: rows for h_R, h_phi, h_c and one CLF row, all inactive by default."""
    base = dict(clf_lg=np.zeros((1, 2)), clf_rhs=np.array([1.0]), v_hat=np.array([1.0]),
                cbf_lg=np.zeros((3, 4)), cbf_rhs=np.array([1.0, 1.0, 1.0]),
                h_bar_hat=np.array([-1.0, -1.0, -1.0]))
    base.update(overrides)
    return Rows(**base)


def test_hand_solvable_instance():
    """min 1/2 |a - a_p|^2 s.t. a_u <= 0.25 (one CBF row, fixed gain): a = (0.25, a_p_r)."""
    structure = QPStructure(BarrierLayout(1), clf=False, slack_gain=False)
    tau_max = np.array([20.0, 3.0])
    rows = one_agent_rows(cbf_lg=np.array([[1.0 / 20.0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]),
                          cbf_rhs=np.array([0.25 - 2.0, 1.0, 1.0]))  # - gain h_bar_hat adds +2
    problem = assemble(rows, np.array([[0.9, -0.3]]), tau_max, structure,
                       Weights(1.0, 1.0, 0.0, 1.0, cbf_gain=2.0))
    result = solve(problem)
    assert result.ok
    actions, *_ = unpack(result.z, structure)
    np.testing.assert_allclose(actions, [[0.25, -0.3]], atol=1e-7)


def test_clf_slack_optimum():
    """With no control authority the CLF slack solves w delta + q = 0 unless the row binds:
    row -V_hat delta <= rhs with V_hat = 2, rhs = -4 forces delta >= 2."""
    structure = QPStructure(BarrierLayout(1), clf=True, slack_gain=True)
    rows = one_agent_rows(clf_rhs=np.array([-4.0]), v_hat=np.array([2.0]))
    problem = assemble(rows, np.zeros((1, 2)), np.array([20.0, 3.0]), structure,
                       Weights(1.0, 10.0, 1.0, 1.0, 1.0))
    result = solve(problem)
    assert result.ok
    _, d1, dk, _ = unpack(result.z, structure)
    assert d1[0] == pytest.approx(2.0, abs=1e-7)
    # weakly active bound (zero multiplier): interior-point answers sit ~sqrt(tol) inside it
    np.testing.assert_allclose(dk, 0.0, atol=1e-3)
    assert np.all(dk >= 0)
    rows = one_agent_rows(clf_rhs=np.array([10.0]), v_hat=np.array([2.0]))  # row slack
    problem = assemble(rows, np.zeros((1, 2)), np.array([20.0, 3.0]), structure,
                       Weights(1.0, 10.0, 1.0, 1.0, 1.0))
    _, d1, *_ = unpack(solve(problem).z, structure)
    assert d1[0] == pytest.approx(-0.1, abs=1e-7)  # argmin 5 d^2 + d


def test_solution_inside_box_for_outside_proposals():
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        applied, report = env.filter(rng.uniform(-5, 5, (4, 2)))
        assert report.status == "solved"
        assert np.all(np.abs(applied) <= 1.0)


@pytest.mark.parametrize("seed", range(30))
def test_theorem_1_feasible_inside_the_sets(seed):
    """QP feasible at random estimates strictly inside every estimated safe set
    (h_bar_hat < 0) and outside the goal set (V_hat > 0)."""
    rng = np.random.default_rng(seed)
    env = Shield(marine_env.parallel_env(scenario="random", n_agents=4, gamma=0.3, eps=0.1),
                 sampled_data=bool(seed % 2))
    env.reset(seed=seed)
    tried = 0
    while tried < 5:
        x_hat = env.unwrapped.scenario.initial_states.copy()
        x_hat[:, 0:2] += rng.normal(0, 1.0, (4, 2))
        x_hat[:, 2] += rng.normal(0, 0.2, 4)
        x_hat[:, 3:6] = rng.normal(0, 0.2, (4, 3))
        rows = env.rows(x_hat).qp
        if np.all(rows.h_bar_hat < 0) and np.all(rows.v_hat > 0):
            tried += 1
            _, report = env.filter(rng.uniform(-1, 1, (4, 2)), x_hat=x_hat)
            assert report.status == "solved", report.message


def test_forced_infeasible_takes_the_fallback_and_flags_it():
    """Fixed class-K gain and an estimate outside a view set: no action can satisfy it."""
    env = Shield(marine_env.parallel_env(), slack_gain=False, fallback="brake")
    env.reset(seed=0)
    x_hat = env.unwrapped.x_hat
    x_hat[0, 2] += 2.5  # vessel 0 looks far away from its point of interest
    x_hat[0, 5] = 1.0  # and turns further away
    applied, report = env.filter(np.zeros((4, 2)), x_hat=x_hat)
    assert report.status == "infeasible"
    assert report.fallback == "brake"
    assert not report.certified_agents(env.unwrapped.layout).any()
    np.testing.assert_allclose(applied[0], [0.0, -1.0])  # brake: oppose the yaw rate


def test_nan_estimate_never_crashes_and_brakes():
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    x_hat = env.unwrapped.x_hat
    x_hat[1, 3] = np.nan
    applied, report = env.filter(np.zeros((4, 2)), x_hat=x_hat)
    assert report.status == "nan_input" and report.fallback == "brake"
    assert np.all(np.isfinite(applied)) and np.all(np.abs(applied) <= 1)


def test_residual_check_rejects_a_loose_solver_answer(monkeypatch):
    """A solver whose answer violates a row is caught and reported, never applied."""
    from shields.solve.solver import PiqpSession

    real = PiqpSession.__call__

    def sloppy(self, problem):
        x, run_time = real(self, problem)
        return x + 0.5, run_time  # off by 0.5, like OSQP at default tolerance here

    monkeypatch.setattr(PiqpSession, "__call__", sloppy)
    env = Shield(marine_env.parallel_env(), fallback="brake", solver="piqp")
    env.reset(seed=0)
    _, report = env.filter(np.ones((4, 2)))
    assert report.status == "residual" and report.fallback == "brake"


def test_solver_exception_is_reported(monkeypatch):
    from shields.solve.solver import PiqpSession

    def broken(self, problem):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(PiqpSession, "__call__", broken)
    env = Shield(marine_env.parallel_env(), fallback="brake", solver="piqp")
    env.reset(seed=0)
    _, report = env.filter(np.zeros((4, 2)))
    assert report.status == "solver_error" and report.fallback == "brake"
    assert "solver crashed" in report.message


def test_auto_solver_takes_daqp_on_small_qps_and_piqp_on_large_ones():
    from shields.solve.solver import resolve_solver

    small = Shield(marine_env.parallel_env(n_agents=4))
    large = Shield(marine_env.parallel_env(scenario="random", n_agents=16))
    assert resolve_solver(small.config.solver, small.structure.n_vars) == "daqp"
    assert resolve_solver(large.config.solver, large.structure.n_vars) == "piqp"
    assert resolve_solver("osqp", 10) == "osqp"
    assert resolve_solver("auto", 30, elastic_cuts=True) == "piqp"  # elastic, with the epigraph
    assert resolve_solver("auto", 30) == "daqp"  # the plain QP with the epigraph, by size


def test_sampled_clf_row_paper_case_needs_no_fallback():
    """The paper case, nominal, with the sampled CLF row under solver="auto": every step is
    solved without fallback (daqp failed here on ill-conditioned epigraph QPs)."""
    env = Shield(marine_env.parallel_env(max_time=28.0), clf_row="sampled")
    observations, _ = env.reset(seed=0)
    stages = set()
    while env.agents:
        observations, *_ = env.step({a: np.zeros(2) for a in env.agents})
        stages.add(env.last_report.fallback)
    assert stages <= {"none", "elastic"} and "brake" not in stages


def test_direct_daqp_matches_piqp():
    proposal = np.random.default_rng(4).uniform(-1, 1, (4, 2))
    applied = {}
    for name in ("daqp", "piqp"):
        env = Shield(marine_env.parallel_env(eps=0.2, noise="uniform", gamma=0.2,
                                             current="constant"), solver=name)
        env.reset(seed=0)
        applied[name], report = env.filter(proposal)
        assert report.status == "solved", report.message
    np.testing.assert_allclose(applied["daqp"], applied["piqp"], atol=1e-4)


def test_unknown_solver_is_rejected_at_construction_with_the_installed_ones():
    with pytest.raises(ValueError, match=r"no_such_solver.*piqp"):
        Shield(marine_env.parallel_env(), solver="no_such_solver")


def test_direct_piqp_matches_piqp_through_qpsolvers():
    env = Shield(marine_env.parallel_env(eps=0.2, noise="uniform", gamma=0.2,
                                         current="constant"))
    env.reset(seed=0)
    rows = env.rows(env.unwrapped.x_hat).qp
    problem = assemble(rows, np.full((4, 2), 0.5), env.unwrapped.action_scale, env.structure,
                       env.core.weights)
    direct = solve(problem, "piqp", session=PiqpSession())
    through = solve(problem, "piqp")
    assert direct.ok and through.ok
    np.testing.assert_allclose(direct.z, through.z, atol=1e-6)


def test_other_solvers_agree_with_piqp():
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    proposal = np.random.default_rng(1).uniform(-1, 1, (4, 2))
    reference, _ = env.filter(proposal)
    for name in ("clarabel", "osqp"):
        other = Shield(marine_env.parallel_env(), solver=name)
        other.reset(seed=0)
        applied, report = other.filter(proposal)
        assert report.status == "solved", (name, report.message)
        np.testing.assert_allclose(applied, reference, atol=1e-4)


# -- the compiled block solver (shields.solve.batch_qp) -------------------------------------------
def _random_block_qp(rng, sizes, infeasible=()):
    """A block-diagonal QP on ``QPProblem``'s fields: per block ``n`` variables, a few rows
    with 2-3 non-zeros each, feasible at a random point inside the box (rows in ``infeasible``
    get a contradicting twin)."""
    from shields.solve.qp import QPProblem

    rows, cols, values, h = [], [], [], []
    z0, start = [], 0
    for b, n in enumerate(sizes):
        point = rng.uniform(-0.5, 0.5, n)
        z0.append(point)
        for _ in range(rng.integers(1, 2 * n)):
            picked = rng.choice(n, size=min(n, rng.integers(2, 4)), replace=False)
            coef = rng.normal(size=len(picked)) * rng.choice([0.1, 1.0, 30.0])
            rows += [len(h)] * len(picked)
            cols += (start + picked).tolist()
            values += coef.tolist()
            h.append(float(coef @ point[picked] + rng.exponential(0.3)))
            if b in infeasible:  # -row <= -(value + 1): no point meets both
                rows += [len(h)] * len(picked)
                cols += (start + picked).tolist()
                values += (-coef).tolist()
                h.append(-(h[-1] + 1.0))
                infeasible = tuple(x for x in infeasible if x != b)
        start += n
    total = start
    structure = type("S", (), {})()  # what blocks_of and residual read of a QPStructure
    structure.pattern = (np.array(rows), np.array(cols))
    structure.n_vars, structure.n_rows = total, len(h)
    lb = np.where(rng.random(total) < 0.7, -1.0, -np.inf)
    ub = np.where(rng.random(total) < 0.7, 1.0, np.inf)
    return QPProblem(p_diag=rng.choice([1e-3, 0.1, 1.0, 100.0], total),
                     q=rng.normal(size=total) * rng.choice([1.0, 100.0], total),
                     g_values=np.array(values), h=np.array(h), lb=lb, ub=ub,
                     structure=structure)


def _objective(problem, z):
    return 0.5 * problem.p_diag @ (z * z) + problem.q @ z


@pytest.mark.parametrize("seed", range(6))
def test_batch_solver_matches_piqp_on_random_block_qps(seed):
    import scipy.sparse as sp

    from shields.solve.batch_qp import blocks_of, solve_blocks

    rng = np.random.default_rng(seed)
    problem = _random_block_qp(rng, rng.integers(1, 9, size=40))
    result = solve_blocks(problem)
    assert result.ok, result.summary()
    assert blocks_of(problem.structure).n_blocks >= 40  # a block per group (or finer)
    rows, cols = problem.structure.pattern
    g = sp.csc_matrix((problem.g_values, (rows, cols)),
                      shape=(problem.structure.n_rows, problem.structure.n_vars))
    import qpsolvers

    reference = qpsolvers.solve_qp(sp.diags(problem.p_diag, format="csc"), problem.q, g,
                                   problem.h, lb=problem.lb, ub=problem.ub, solver="piqp",
                                   eps_abs=1e-9, eps_rel=1e-9)
    assert reference is not None
    assert problem.residual(result.z) <= 1e-7 * problem.h_scale
    f, f_ref = _objective(problem, result.z), _objective(problem, reference)
    assert f <= f_ref + 1e-8 * (1.0 + abs(f_ref))  # as good as piqp's answer
    np.testing.assert_allclose(result.z, reference, rtol=1e-4, atol=1e-4)


def test_batch_solver_proves_infeasible_blocks_and_solves_the_rest():
    from shields.solve.batch_qp import STATUSES, solve_blocks

    rng = np.random.default_rng(7)
    problem = _random_block_qp(rng, [3, 4, 5, 3], infeasible=(1, 3))
    result = solve_blocks(problem)
    assert not result.ok
    status = [STATUSES[code] for code in result.status]
    assert status[1] == status[3] == "infeasible" and status[0] == status[2] == "solved"
    assert "2 infeasible (blocks [1, 3])" in result.summary()
    answer = solve(problem, "batch")
    assert answer.status == "infeasible" and "infeasible (blocks [1, 3])" in answer.message


def test_batch_solver_runs_out_of_iterations_loudly(monkeypatch):
    """A block that neither solves nor proves infeasible within its iterations sends the QP
    to piqp, and the message says so."""
    import shields.solve.batch_qp as batch_qp

    rng = np.random.default_rng(3)
    problem = _random_block_qp(rng, [5, 6])
    assert not batch_qp.solve_blocks(problem, max_iter=2).ok
    monkeypatch.setattr(batch_qp, "MAX_ITER", 2)
    answer = solve(problem, "batch")
    assert answer.ok and "max_iter" in answer.message and "piqp: solved" in answer.message


def _decentralized_shield(seed):
    """A decentralized shield on a dense random N = 24 scenario with current and noise, reset
    at ``seed``, with its core and a generator of proposals."""
    env = Shield(marine_env.parallel_env(n_agents=24, scenario="random", gamma=0.5,
                                         current="adversarial", eps=0.2, noise="uniform"),
                 mode="decentralized")
    env.reset(seed=seed)
    return env, env.core, np.random.default_rng(seed)


def _decentralized_step_rows(env, core, rng):
    """The strategy's layout and QP rows at the current estimate, and a random proposal."""
    x_hat = env.unwrapped.x_hat
    layout = core.strategy.layout(x_hat)
    rows = core.strategy.qp_rows(core.rows(x_hat, layout).qp, layout)
    return layout, rows, rng.uniform(-1, 1, (24, 2))


@pytest.mark.parametrize("seed", [0, 1])
def test_batch_solver_matches_piqp_on_decentralized_qps(seed):
    """The decentralized mode's own QPs (N = 24, dense random scenario, current and noise),
    plain and elastic, over a few steps: batch (auto) and piqp agree."""
    from shields.solve.batch_qp import blocks_of
    from shields.solve.solver import resolve_solver

    env, core, rng = _decentralized_shield(seed)
    compared = 0
    for _ in range(4):
        layout, rows, proposal = _decentralized_step_rows(env, core, rng)
        for structure in core.strategy.structures(layout):
            assert resolve_solver("auto", structure.n_vars, blocks=True) == "batch"
            assert blocks_of(structure).n_blocks == 24  # one per agent
            problem = assemble(rows, proposal, env.unwrapped.action_scale, structure,
                               core.weights)
            ours, ref = solve(problem, "batch"), solve(problem, "piqp", session=PiqpSession())
            assert ours.ok == ref.ok, (ours.message, ref.message)
            if ours.ok:
                f, f_ref = _objective(problem, ours.z), _objective(problem, ref.z)
                assert f <= f_ref + 1e-8 * (1.0 + abs(f_ref))
                np.testing.assert_allclose(ours.z[:48], ref.z[:48], atol=2e-3)
                compared += 1
        env.step({a: proposal[i] for i, a in enumerate(env.agents)})
    assert compared >= 4


def test_elastic_batch_solve_keeps_the_plain_answer_of_solved_blocks():
    """The decentralized elastic QP after an infeasible plain one: the blocks the plain QP
    solved are lent (not re-solved) and the answer equals a full elastic solve there."""
    from shields.solve.solver import elastic_known

    env, core, rng = _decentralized_shield(3)
    lent = 0
    for _ in range(10):
        layout, rows, proposal = _decentralized_step_rows(env, core, rng)
        plain_s, elastic_s = core.strategy.structures(layout)
        plain = solve(assemble(rows, proposal, env.unwrapped.action_scale, plain_s,
                               core.weights), "batch")
        if not plain.ok and plain.blocks is not None:
            problem = assemble(rows, proposal, env.unwrapped.action_scale, elastic_s,
                               core.weights)
            known = elastic_known(plain, elastic_s)
            assert known is not None and known[1].any() and not known[1].all()
            fast, full = solve(problem, "batch", plain=plain), solve(problem, "batch")
            assert fast.ok and full.ok
            assert np.all(fast.blocks.iterations[known[1]] == 0)
            np.testing.assert_allclose(fast.z[:48], full.z[:48], atol=2e-3)
            lent += 1
        env.step({a: proposal[i] for i, a in enumerate(env.agents)})
    assert lent >= 2
