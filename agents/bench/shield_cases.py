"""The shielded step's timing cases (:mod:`agents.bench.rounds`): :class:`StepCase` times
``env.step`` of ``Shield(env)`` (with the filter's split from ``report.timings``) or of the bare
env; :class:`CvxpyCase` re-solves QPs the shield met as one cvxpy ``Problem`` with
``Parameter``s and compares its solutions with the shield's."""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import scipy.sparse as sp

import agents
import shields
from agents.bench import rounds
from shields.solve.qp import assemble
from shields.solve.solver import SOLVER_SETTINGS

#: The filter's split of a shielded step (``report.timings``).
SPLIT_KEYS = ("rows", "assembly", "solve", "certify", "solver", "info")
#: What a cvxpy solution is compared on against the shield's.
CHECKS = ("action_diff", "slack_diff", "objective_rel_diff", "residual")


class StepCase(rounds.Case):
    """``env.step`` of the shielded (``kind="shield"``) or the unshielded (``"plain"``) env."""

    def __init__(self, kind: str, n: int, steps: int, warmup: int, args, keep: int = 0,
                 mode: str = "centralized") -> None:
        super().__init__(f"{kind} N={n}" + (f" {mode}" if kind == "shield" else ""), steps,
                         warmup)
        self.mode, self.clf_row = mode, getattr(args, "clf_row", "paper")
        self.kind, self.n, self.seed, self.policy_name = kind, n, args.seed, args.policy
        self.keep = keep  # how many solved QPs (x_hat, proposal, solution) to keep for cvxpy
        self.qps: list[tuple] = []
        self.status: Counter = Counter()

    def build(self) -> None:
        env = rounds.make_env(self.n, self.warmup + self.steps)
        # the cvxpy mirror (CvxpyCase) writes the paper's linear CLF row
        row = {"default": None}.get(self.clf_row, self.clf_row)  # None: ShieldConfig's own
        self.env = (shields.Shield(env, mode=self.mode, goal={"row": row})
                    if self.kind == "shield" else env)
        self.obs, _ = self.env.reset(seed=self.seed)
        self.policy = (agents.RandomPolicy(self.seed) if self.policy_name == "random"
                       else agents.NominalPolicy())

    def run(self, count: int, timed: bool) -> None:
        env, clock, shielded = self.env, time.perf_counter_ns, self.kind == "shield"
        rec = {k: [] for k in ("step", "filter", *SPLIT_KEYS, "solve_overhead", "env_wrapper")}
        for _ in range(count):
            actions = self.policy.predict(self.obs, env)
            x_hat = env.unwrapped.x_hat if shielded else None  # a copy, taken untimed
            t0 = clock()
            self.obs, *_ = env.step(actions)
            step = (clock() - t0) / 1e9
            rec["step"].append(step)
            if not shielded:
                continue
            rep, t = env.last_report, env.last_report.timings
            if rep.status == "solved" and rep.fallback == "none" and len(self.qps) < self.keep:
                self.qps.append((x_hat, rep.proposed, np.concatenate(
                    [rep.applied.ravel(), rep.delta_clf, rep.delta_cbf])))
            for key in SPLIT_KEYS:
                rec[key].append(t[key])
            rec["filter"].append(rep.solve_time)
            rec["solve_overhead"].append(t["solve"] - t["solver"])
            rec["env_wrapper"].append(step - rep.solve_time - t["info"])
            if timed:
                stage = "" if rep.fallback == "none" else f" ({rep.fallback} fallback)"
                self.status[f"{rep.status}{stage}"] += 1
        rounds.check_alive(env, self.n, self.label)
        if timed:
            for name, values in rec.items():
                self.add(name, values)

    def stats(self) -> dict:
        out = {"n_agents": self.n, "scenario": rounds.scenario_for(self.n),
               **{f"{k}_us": self.summary(k) for k in self.records}, **self.meta()}
        if self.kind == "shield":
            s = self.env.structure
            out.update(status_counts=dict(self.status), qp={
                "n_vars": s.n_vars, "n_rows": s.n_rows, "nnz_g": len(s.pattern[0])})
        return out


class CvxpyCase(rounds.Case):
    """cvxpy solves of QPs the shield case met, compared with the shield's solutions. The QP is
    one ``Problem`` per N, its data in ``Parameter``s::

        min 1/2 w_a |a - a_prop|^2 + sum (1/2 w_1 d1^2 + q d1) + sum 1/2 w_k dk^2
        s.t. sum_c clf_lg[i, c] a[i, c] - V_hat[i] d1[i] <= clf_rhs[i]          (per agent)
             cbf_lg[k] . (a[agent_a[k]], a[agent_b[k]]) + h_bar_hat[k] dk[k] <= cbf_rhs[k]
             -1 <= a <= 1, dk_lb <= dk <= 1/dt (dk_lb: shields.solve.qp's bounds)
    """

    def __init__(self, shield_case: StepCase, steps: int, warmup: int) -> None:
        super().__init__(f"cvxpy N={shield_case.n}", steps, warmup)
        self.shield_case, self.n, self.cursor = shield_case, shield_case.n, 0
        self.checks: dict[str, list[float]] = {k: [] for k in CHECKS}
        self.status: Counter = Counter()

    def build(self) -> None:
        cp = rounds.require_bench("cvxpy")
        shield = self.shield_case.env
        c, s, lay = shield.config.qp, shield.structure, shield.structure.layout
        if not (s.clf and s.slack_gain) or s.clf_cuts:
            raise ValueError("CvxpyCase writes the QP with ShieldConfig clf, slack_gain and "
                             "goal.row='paper'")
        n, k = lay.n_agents, lay.n_barriers
        self.pairs = pairs = np.flatnonzero(lay.has_b)
        to_rows = sp.csr_matrix((np.ones(len(pairs)), (pairs, np.arange(len(pairs)))),
                                shape=(k, len(pairs)))
        self.vars = a, d1, dk = cp.Variable((n, 2)), cp.Variable(n), cp.Variable(k)
        self.par = p = {name: cp.Parameter(shape, name=name) for name, shape in (
            ("a_prop", (n, 2)), ("clf_lg", (n, 2)), ("v_hat", n), ("clf_rhs", n),
            ("cbf_lg_a", (k, 2)), ("cbf_lg_b", (len(pairs), 2)), ("h_bar_hat", k),
            ("cbf_rhs", k), ("dk_lb", k))}
        cost = (0.5 * c.action_weight * cp.sum_squares(a - p["a_prop"])
                + 0.5 * c.clf_slack_weight * cp.sum_squares(d1) + c.clf_slack_linear * cp.sum(d1)
                + 0.5 * c.cbf_slack_weight * cp.sum_squares(dk))
        clf = cp.sum(cp.multiply(p["clf_lg"], a), axis=1) - cp.multiply(p["v_hat"], d1)
        cbf = (cp.sum(cp.multiply(p["cbf_lg_a"], a[lay.agent_a]), axis=1)
               + to_rows @ cp.sum(cp.multiply(p["cbf_lg_b"], a[lay.agent_b[pairs]]), axis=1)
               + cp.multiply(p["h_bar_hat"], dk))
        gain_max = shield.core.weights.gain_max  # 0 <= dk <= 1/dt; dk >= recovery outside
        bounds = [a <= 1.0, a >= -1.0, dk <= gain_max, dk >= p["dk_lb"]]
        self.problem = cp.Problem(cp.Minimize(cost),
                                  [clf <= p["clf_rhs"], cbf <= p["cbf_rhs"], *bounds])
        if not self.problem.is_dpp():
            raise RuntimeError("the cvxpy formulation is not DPP (it would recompile per solve)")
        self.solve_kwargs = {"solver": cp.PIQP, **SOLVER_SETTINGS["piqp"]}

    def run(self, count: int, timed: bool) -> None:
        shield, clock, pool = self.shield_case.env, time.perf_counter_ns, self.shield_case.qps
        tau_max = shield.unwrapped.action_scale
        if not pool:
            raise RuntimeError(f"N={self.n}: no solved shield step to re-solve with cvxpy")
        rec = {"update": [], "solve": [], "total": [], "piqp_own": []}
        for _ in range(count):
            x_hat, proposal, z_shield = pool[self.cursor % len(pool)]  # wraps when used up
            self.cursor += 1
            rows = shield.rows(x_hat).qp
            cbf_lg = rows.cbf_lg * np.tile(tau_max, 2)
            values = {"a_prop": proposal, "clf_lg": rows.clf_lg * tau_max, "v_hat": rows.v_hat,
                      "clf_rhs": rows.clf_rhs, "cbf_lg_a": cbf_lg[:, :2],
                      "cbf_lg_b": cbf_lg[self.pairs, 2:], "h_bar_hat": rows.h_bar_hat,
                      "dk_lb": self.gain_lower_bound(rows.h_bar_hat),
                      "cbf_rhs": rows.cbf_rhs}
            t0 = clock()
            for name, value in values.items():
                self.par[name].value = value
            t1 = clock()
            self.problem.solve(**self.solve_kwargs)
            t2 = clock()
            for name, dt_ns in (("update", t1 - t0), ("solve", t2 - t1), ("total", t2 - t0)):
                rec[name].append(dt_ns / 1e9)
            rec["piqp_own"].append(self.problem.solver_stats.solve_time or np.nan)
            self.status[self.problem.status] += 1
            if all(v.value is not None for v in self.vars):
                problem = assemble(rows, proposal, tau_max, shield.structure,
                                   shield.core.weights)
                self.compare(problem, np.concatenate([np.ravel(v.value) for v in self.vars]),
                             z_shield)
        if timed:
            for name, values in rec.items():
                self.add(name, values)

    def gain_lower_bound(self, h_bar_hat: np.ndarray) -> np.ndarray:
        """``delta_k``'s lower bound as ``shields.solve.qp.assemble`` sets it."""
        w = self.shield_case.env.core.weights  # delta_k >= 0, >= recovery_gain outside
        return np.where(h_bar_hat > 0.0, max(w.recovery_gain, 0.0), 0.0)

    def compare(self, problem, z: np.ndarray, z_shield: np.ndarray) -> None:
        na = 2 * self.n  # the shield clips its actions into the box, so compare clipped
        diff = np.abs(np.concatenate([np.clip(z[:na], -1.0, 1.0), z[na:]]) - z_shield)
        f, f_shield = (0.5 * np.dot(problem.p_diag * x, x) + np.dot(problem.q, x)
                       for x in (z, z_shield))
        for name, value in zip(CHECKS, (diff[:na].max(), diff[na:].max(),
                                        abs(f - f_shield) / (1.0 + abs(f_shield)),
                                        problem.residual(z))):
            self.checks[name].append(float(value))

    def stats(self) -> dict:
        compared = len(self.checks["action_diff"])
        return {"n_agents": self.n, **{f"{k}_us": self.summary(k) for k in self.records},
                "solves_compared": compared, "failed": sum(self.status.values()) - compared,
                "distinct_qps": min(self.cursor, len(self.shield_case.qps)),
                **{f"max_{k}": max(v, default=None) for k, v in self.checks.items()},
                "status_counts": dict(self.status), "n_params": len(self.par),
                "solve_kwargs": {k: str(v) for k, v in self.solve_kwargs.items()}, **self.meta()}
