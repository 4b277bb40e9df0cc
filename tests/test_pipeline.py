"""The pipeline's stages against their references: the assembly against the QP of
``shields.solve.qp``'s docstring written out densely, the warm-started daqp session (the dense
data written by the assembly) against daqp from scratch (statuses included), the filter against
the same filter solving every QP from scratch (on random states, infeasible ones and the elastic
fallback included), the report's info against a per-agent reference, ``Shield.step_joint`` and
the vec env against the dict path."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

import marine_env
from agents.metrics import reversal_flags
from marine_env.safety import PAIR, BarrierLayout
from shields import Shield
from shields.report import StepReport
from shields.solve.qp import QPStructure, Rows, Weights, assemble, cost_and_bounds
from shields.solve.sessions import DaqpSession, daqp_direct
from shields.solve.solver import solve


# -- assembly ---------------------------------------------------------------------------------
def dense_reference(rows: Rows, proposal, tau_max, s: QPStructure, w: Weights):
    """``G, h, q, lb`` of the QP written row by row from the module docstring of
    shields.solve.qp."""
    lay, n = s.layout, s.n_agents
    g, h = np.zeros((s.n_rows, s.n_vars)), np.zeros(s.n_rows)
    q, lb = np.zeros(s.n_vars), np.full(s.n_vars, -np.inf)
    q[:2 * n] = -w.action * proposal.reshape(-1)
    lb[:2 * n] = -1.0
    q[s.clf_slice] = w.clf_slack_linear
    row = 0
    if s.clf:  # L_g V tau - delta_1 V_hat <= rhs
        for i in range(n):
            g[row, 2 * i:2 * i + 2] = rows.clf_lg[i] * tau_max
            g[row, s.clf_slice.start + i] = -rows.v_hat[i]
            h[row] = rows.clf_rhs[i]
            row += 1
    for k in range(lay.n_barriers):  # L_g h_bar tau + delta_k h_bar_hat <= rhs
        a, b = lay.agent_a[k], lay.agent_b[k]
        g[row, 2 * a:2 * a + 2] = rows.cbf_lg[k, :2] * tau_max
        if lay.kind[k] == PAIR:
            g[row, 2 * b:2 * b + 2] = rows.cbf_lg[k, 2:] * tau_max
        if s.slack_gain:
            g[row, s.cbf_slice.start + k] = rows.h_bar_hat[k]
            h[row] = rows.cbf_rhs[k]
            lb[s.cbf_slice.start + k] = (w.recovery_gain if rows.h_bar_hat[k] > 0.0
                                         and w.recovery_gain > 0.0 else 0.0)
        else:
            h[row] = rows.cbf_rhs[k] - w.cbf_gain * rows.h_bar_hat[k]
        row += 1
    if s.elastic:  # G z - e <= h
        for r in range(row):
            g[r, s.elastic_slice.start + r] = -1.0
        lb[s.elastic_slice] = 0.0
        priority = np.concatenate([np.full(s.n_clf_rows, w.elastic_clf_priority),
                                   np.asarray(w.elastic_priority)[lay.kind]])
        q[s.elastic_slice] = w.elastic_linear * priority
    return g, h, q, lb


def random_rows(rng, lay: BarrierLayout) -> Rows:
    n, k = lay.n_agents, lay.n_barriers
    return Rows(clf_lg=rng.normal(size=(n, 2)), clf_rhs=rng.normal(size=n),
                v_hat=rng.normal(size=n), cbf_lg=rng.normal(size=(k, 4)),
                cbf_rhs=rng.normal(size=k), h_bar_hat=rng.normal(size=k))


@pytest.mark.parametrize("clf, slack_gain, elastic", [
    (True, True, False), (True, True, True), (False, True, False), (False, False, True)])
def test_assembly_equals_the_dense_qp_of_the_docstring(clf, slack_gain, elastic):
    rng = np.random.default_rng(7)
    tau_max = np.array([20.0, 3.0])
    weights = Weights(1.5, 100.0, 2.0, 0.1, 3.0, recovery_gain=0.7)
    for _ in range(30):
        n = int(rng.integers(1, 6))
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.7]
        structure = QPStructure(BarrierLayout(n, pair_list=tuple(pairs)), clf, slack_gain,
                                elastic=elastic)
        rows, proposal = random_rows(rng, structure.layout), rng.uniform(-1, 1, (n, 2))
        problem = assemble(rows, proposal, tau_max, structure, weights)
        g, h, q, lb = dense_reference(rows, proposal, tau_max, structure, weights)
        np.testing.assert_array_equal(problem.g_dense(), g)
        np.testing.assert_array_equal(problem.h, h)
        np.testing.assert_array_equal(problem.q, q)
        np.testing.assert_array_equal(problem.lb, lb)
        again = assemble(rows, proposal, tau_max, structure, weights)  # pure: new arrays
        assert again.q is not problem.q and again.g_values is not problem.g_values


# -- the daqp session -------------------------------------------------------------------------
def shield_qps(count: int, seed: int) -> list:
    """QPs of a stressed N = 4 shield along random states near its scenario (some infeasible)."""
    env = Shield(marine_env.parallel_env(eps=0.1, noise="uniform", gamma=0.3,
                                         current="constant"))
    env.reset(seed=0)
    rng, base = np.random.default_rng(seed), env.unwrapped.x_hat
    out = []
    for _ in range(count):
        x = perturbed(rng, base)
        rows = env.rows(x).qp
        for structure in (env.core.structure, env.core.elastic_structure):
            out.append(assemble(rows, rng.uniform(-1, 1, (4, 2)), env.unwrapped.action_scale,
                                structure, env.core.weights))
    return out


def perturbed(rng, base: np.ndarray) -> np.ndarray:
    x = base.copy()
    x[:, :2] += rng.normal(0.0, 1.5, (len(x), 2))
    x[:, 2] += rng.normal(0.0, 0.3, len(x))
    x[:, 3] = rng.uniform(0.0, 1.0, len(x))
    x[:, 4] = rng.uniform(-0.3, 0.3, len(x))
    x[:, 5] = rng.uniform(-0.2, 0.2, len(x))
    return x


def test_warm_daqp_session_equals_daqp_from_scratch_statuses_included():
    problems = shield_qps(120, seed=3)
    sessions = {False: DaqpSession(), True: DaqpSession()}
    statuses = Counter()
    for problem in problems:
        warm = solve(problem, "daqp", 1e-6, sessions[problem.structure.elastic])
        cold = solve(problem, "daqp", 1e-6)  # daqp.solve from scratch: the reference
        assert warm.status == cold.status
        statuses[cold.status] += 1
        if cold.ok:
            np.testing.assert_allclose(warm.z, cold.z, atol=1e-8)
    assert statuses["solved"] > 0 and statuses["infeasible"] > 0, statuses


def test_a_warm_solve_that_fails_is_solved_from_scratch(monkeypatch):
    problems = shield_qps(3, seed=5)[::2]  # plain QPs
    session = DaqpSession()
    session(problems[0])  # set up

    class Failing:
        def update(self, **data):
            pass

        def solve(self):
            return np.zeros(problems[1].structure.n_vars), 0.0, -4, {"solve_time": 1e-6}

    session._model = Failing()  # as a warm start running out of iterations
    x, _ = session(problems[1])
    reference, _ = daqp_direct(problems[1])
    assert session.warm_failures == 1 and session._model is None  # set up afresh next
    if reference is None:
        assert x is None
    else:
        np.testing.assert_array_equal(x, reference)


# -- the filter -------------------------------------------------------------------------------
def cold_twin(**options) -> Shield:
    """A shield that solves every QP from scratch (``daqp.solve``: the reference path)."""
    env = Shield(marine_env.parallel_env(eps=0.1, noise="uniform", gamma=0.3,
                                         current="constant"), **options)
    env.reset(seed=0)
    for sessions in env.core._sessions.values():
        sessions.daqp = None  # SolverSessions.get("daqp") -> None: shields.solve.solver.daqp_direct
    return env


@pytest.mark.parametrize("options", [{}, {"clf": False, "view_barrier": "braking"},
                                     {"clf_row": "sampled"}])
def test_filter_equals_the_reference_path_on_random_states(options):
    fast, reference = cold_twin(**options), cold_twin(**options)
    fast.reset(seed=0)  # fresh, warm-started sessions
    fast.filter(np.zeros((4, 2)))
    s = fast.core.structure  # the warm session is set up: the assembly writes its dense data
    assert fast.core.sessions_of(s).daqp.buffers_for(s, cost_and_bounds(s, fast.core.weights)[0])
    rng, base = np.random.default_rng(11), fast.unwrapped.x_hat
    stages, layout = Counter(), fast.unwrapped.layout
    agents = list(fast.unwrapped.agents)
    for step in range(150):
        x = perturbed(rng, base) if step % 3 else base + rng.normal(0, 0.02, base.shape)
        proposal = rng.uniform(-1, 1, (4, 2))
        applied, report = fast.filter(proposal, x_hat=x)
        want, expected = reference.filter(proposal, x_hat=x)
        assert (report.status, report.fallback) == (expected.status, expected.fallback)
        stages[report.fallback] += 1
        np.testing.assert_allclose(applied, want, atol=1e-6)
        for name in ("delta_clf", "delta_cbf", "elastic"):
            np.testing.assert_allclose(getattr(report, name), getattr(expected, name),
                                       atol=1e-5)
        same_info(report.agent_infos(agents, layout), expected.agent_infos(agents, layout),
                  atol=1e-5)
    assert stages["none"] > 0 and stages["elastic"] > 0, stages


def same_info(a, b, atol: float = 0.0, path: str = "") -> None:
    """Equal info trees: the same keys in the same order, types and values (floats within
    ``atol``; NaN equal to NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (path, list(a), list(b))
        for key in a:
            same_info(a[key], b[key], atol, f"{path}/{key}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, path
        np.testing.assert_allclose(a, b, atol=atol, err_msg=path)
    elif isinstance(a, float):
        assert type(b) is float, (path, type(b))
        assert (np.isnan(a) and np.isnan(b)) or abs(a - b) <= atol, (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


# -- the info ---------------------------------------------------------------------------------
def reference_infos(report: StepReport, agents, layout: BarrierLayout) -> dict:
    """``info[agent]`` shield entries from the definitions, agent by agent."""
    relaxed_cbf = report.elastic[report.n_clf_rows:]

    def top(values):
        return float(np.max(values)) if len(values) else float("nan")

    out = {}
    for i, agent in enumerate(agents):
        own = layout.of_agent[i]
        names = [layout.names[k] for k in own]
        relaxed = {n: float(relaxed_cbf[k]) for n, k in zip(names, own) if relaxed_cbf[k] > 0}
        if report.n_clf_rows and report.elastic[i] > 0:
            relaxed["clf"] = float(report.elastic[i])
        fallback = report.fallback in ("brake", "relaxed") or bool(np.any(relaxed_cbf[own] > 0))
        certified = bool(np.all(report.certified_barrier[own]))
        reversal = False if report.reversal is None else bool(report.reversal[i])
        d = report.applied[i] - report.proposed[i]
        intervention = float(np.sqrt(np.sum(d * d)))
        outside = bool(np.any(report.h_hat[own] > 0) or np.any(report.h_bar_hat[own] > 0))
        safety = ("braking" if report.fallback == "brake" else
                  "relaxed" if report.fallback == "relaxed" or np.any(relaxed_cbf[own] > 0) else
                  "recovering" if outside else "certified" if certified else "robust")
        shield = {
            "proposed": report.proposed[i].astype(np.float32),
            "applied": report.applied[i].astype(np.float32), "intervention": intervention,
            "delta": {"clf": float(report.delta_clf[i]),
                      **{n: float(report.delta_cbf[k]) for n, k in zip(names, own)}},
            "h_hat": {n: float(report.h_hat[k]) for n, k in zip(names, own)},
            "h_bar_hat": {n: float(report.h_bar_hat[k]) for n, k in zip(names, own)},
            "V": float(report.v[i]), "V_hat": float(report.v_hat[i]), "status": report.status,
            "message": report.message, "fallback": fallback, "fallback_stage": report.fallback,
            "relaxed": relaxed, "certified": certified, "safety": safety,
            "goal_relaxed": "clf" in relaxed, "reversal": reversal,
            "uncertified": [n for n, k in zip(names, own) if not report.certified_barrier[k]],
        }
        out[agent] = {
            "shield": shield, "shield_intervention": intervention,
            "shield_delta_clf": float(report.delta_clf[i]),
            "shield_delta_cbf_max": top(report.delta_cbf[own]),
            "shield_h_hat_max": top(report.h_hat[own]),
            "shield_h_bar_hat_max": top(report.h_bar_hat[own]),
            "shield_V_hat": float(report.v_hat[i]), "shield_fallback": float(fallback),
            "shield_relaxed_max": max(relaxed.values(), default=0.0),
            "shield_certified": float(certified), "shield_reversal": float(reversal),
        }
    return out


def test_info_equals_the_per_agent_reference_on_random_reports():
    rng = np.random.default_rng(2)
    for _ in range(300):
        n = int(rng.integers(1, 7))
        pairs = tuple((i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.6)
        layout = BarrierLayout(n, pair_list=pairs if rng.random() < 0.5 else None)
        k, clf_rows = layout.n_barriers, n if rng.random() < 0.5 else 0

        def values(size):
            x = rng.normal(size=size)
            x[rng.random(size) < 0.1] = np.nan if rng.random() < 0.3 else 0.0
            return x

        elastic = np.where(rng.random(clf_rows + k) < 0.2, rng.random(clf_rows + k), 0.0)
        report = StepReport(
            proposed=rng.uniform(-1, 1, (n, 2)), applied=rng.uniform(-1, 1, (n, 2)),
            delta_clf=values(n), delta_cbf=values(k), h_hat=values(k), h_bar_hat=values(k),
            v=values(n), v_hat=values(n), status="solved", message="msg",
            fallback=str(rng.choice(["none", "elastic", "relaxed", "brake"])), elastic=elastic,
            n_clf_rows=clf_rows, certified_barrier=rng.random(k) < 0.8,
            reversal=rng.random(n) < 0.3 if rng.random() < 0.5 else None)
        agents = [f"vessel_{i}" for i in range(n)]
        same_info(report.agent_infos(agents, layout), reference_infos(report, agents, layout))


def test_step_report_of_equals_the_initializer():
    values = dict(proposed=np.zeros((2, 2)), applied=np.ones((2, 2)), delta_clf=np.zeros(2),
                  delta_cbf=np.zeros(3), h_hat=np.zeros(3), h_bar_hat=np.zeros(3), v=np.zeros(2),
                  v_hat=np.zeros(2), status="solved", message="", fallback="none",
                  elastic=np.zeros(5), n_clf_rows=2, certified_barrier=np.ones(3, dtype=bool),
                  reversal=None, timings={"filter": 1e-4}, resolved=None)
    fast, reference = StepReport.of(**values), StepReport(**values)
    assert fast.__dict__.keys() == reference.__dict__.keys()
    assert all(fast.__dict__[k] is reference.__dict__[k] for k in reference.__dict__)
    with pytest.raises(TypeError, match="expected proposed"):
        StepReport.of(**{k: v for k, v in values.items() if k != "timings"})
    with pytest.raises(TypeError, match="expected proposed"):
        StepReport.of(**{**values, "timing": {}})


def test_compiled_reversal_equals_the_metric():
    rng = np.random.default_rng(4)
    report = StepReport(np.zeros((5, 2)), np.zeros((5, 2)), *([np.zeros(5)] * 6), "solved", "",
                        "none", np.zeros(5), 0, np.ones(5, dtype=bool))
    for _ in range(200):
        previous, applied = rng.uniform(-1, 1, (2, 5, 2)).round(1)  # ties at the jump
        flags = StepReport.with_reversal(
            StepReport(**{**report.__dict__, "applied": applied}), previous).reversal
        np.testing.assert_array_equal(flags, reversal_flags(previous, applied))


# -- Shield.step_joint and the vec env --------------------------------------------------------
def test_step_joint_equals_step_and_gives_its_errors():
    twins = [Shield(marine_env.parallel_env(max_cycles=30)) for _ in range(2)]
    for env in twins:
        env.reset(seed=4)
    rng = np.random.default_rng(0)
    while twins[0].agents:
        joint = rng.uniform(-1.3, 1.3, (4, 2))
        by_dict = twins[0].step(dict(zip(twins[0].agents, joint)))
        by_array = twins[1].step_joint(joint)
        for a, b in zip(by_dict, by_array):
            same_info(a, b)
    with pytest.raises(RuntimeError, match="reset"):
        twins[1].step_joint(np.zeros((4, 2)))  # the episode ended
    for env in twins:
        env.reset(seed=5)
    for _ in range(3):  # flat keys only, then made whole: as step() gives them
        joint = rng.uniform(-1, 1, (4, 2))
        infos = twins[1].step_joint(joint, flat_info=True)[-1]
        assert "shield" not in infos["vessel_0"] and "shield_fallback" in infos["vessel_0"]
        twins[1].complete_infos(infos)
        same_info(twins[0].step(dict(zip(twins[0].agents, joint)))[-1], infos)
    env = Shield(marine_env.parallel_env())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"vessel_2.*NaN"):
        env.step_joint(np.array([[0.0, 0.0]] * 2 + [[np.nan, 0.0]] + [[0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.step_joint(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        env.step_joint([[0.0, 0.0]] * 4)


def test_step_joint_clip_equals_numpy_and_stops_at_nan_or_inf():
    from shields.wrapper import _clip_finite

    rng = np.random.default_rng(6)
    for dtype in (np.float32, np.float64):
        joint = np.concatenate([rng.uniform(-3, 3, (6, 2)),
                                [[-0.0, 0.0], [1.0, -1.0], [1e300 if dtype is np.float64
                                                           else 3e38, -1e-300]]]).astype(dtype)
        finite, clipped = _clip_finite(joint)
        want = np.minimum(np.maximum(joint.astype(np.float64), -1.0), 1.0)
        assert finite and clipped.dtype == np.float64
        np.testing.assert_array_equal(clipped, want)
        assert np.array_equal(np.signbit(clipped), np.signbit(want))  # -0.0 stays -0.0
        for bad in (np.nan, np.inf, -np.inf):
            broken = joint.copy()
            broken[3, 1] = bad
            assert not _clip_finite(broken)[0]


def test_vec_env_over_a_shield_steps_as_the_dict_path():
    pytest.importorskip("stable_baselines3")
    from pettingzoo.utils import BaseParallelWrapper

    from agents.rl.vec_env import vec_env_class

    class Plain(BaseParallelWrapper):
        """A wrapper outside the shield: the vec env cannot take step_joint."""

    venvs = []
    for outer in (lambda e: e, Plain):
        env = outer(Shield(marine_env.parallel_env(scenario="random", max_cycles=12), clf=False))
        venv = vec_env_class()(env, decision_interval=5, features=("clf",))
        venv.seed(3)
        venvs.append(venv)
    assert venvs[0]._joint_step and not venvs[1]._joint_step
    starts = [venv.reset() for venv in venvs]
    np.testing.assert_array_equal(*starts)
    rng = np.random.default_rng(1)
    for _ in range(4):  # past the episode's end: the reset inside step_wait too
        actions = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        results = []
        for venv in venvs:
            venv.step_async(actions)
            results.append(venv.step_wait())
        for a, b in zip(*results):
            if isinstance(a, list):
                for info_a, info_b in zip(a, b):
                    same_info(info_a, info_b)
            else:
                np.testing.assert_array_equal(a, b)


def test_env_step_array_equals_step_and_rejects_bad_arrays():
    """``MarineVehiclesEnv.step_array`` (the shield's applied action, one array) steps exactly
    as ``step`` with the dict, clips into the box, and names what it expected otherwise."""
    import marine_env

    envs = [marine_env.parallel_env(n_agents=3, scenario="random") for _ in range(2)]
    for env in envs:
        env.reset(seed=4)
    rng = np.random.default_rng(2)
    for _ in range(20):
        joint = rng.uniform(-1.3, 1.3, size=(3, 2))
        a = envs[0].step({agent: joint[i] for i, agent in enumerate(envs[0].agents)})
        b = envs[1].step_array(joint.copy())
        for x, y in zip(a, b):
            assert x.keys() == y.keys()
            for agent in x:
                np.testing.assert_equal(x[agent], y[agent])
    for bad in (np.zeros((2, 2)), np.full((3, 2), np.nan), np.zeros((3, 2), dtype=np.float32),
                [[0.0, 0.0]] * 3):
        with pytest.raises(ValueError, match="step_array"):
            envs[1].step_array(bad)
    envs[1].step_array(np.zeros((3, 2)))  # still usable
