"""Wall time of the shielded step (``shields.Shield``) against the unshielded env and a cvxpy
``Parameter`` formulation of the same QP.

At N = 2, 4, 8, 16, 32, 64 (scenario ``paper`` at N = 4, ``random`` otherwise, seed 0) three cases
per N are built and warmed up first (numba compilation, calibration, cvxpy compilation excluded),
then timed in interleaved rounds: each round runs one block of every case, in a seeded random
order, so that machine noise lands on all of them alike.

- ``shield``: ``Shield(parallel_env(...))`` stepped with the policy's proposals (``--policy``:
  ``agents.RandomPolicy(seed)`` or ``agents.NominalPolicy()``); per step the wall time of
  ``env.step`` (``time.perf_counter_ns``), the filter total ``env.last_report.solve_time`` and the
  shield's split ``env.last_report.timings`` (rows, assembly, solve = the qpsolvers call incl. the
  residual check, certify, solver = piqp's own run time, info = the info dicts).
- ``plain``: ``parallel_env(...)`` with the same config, stepped with the same kind of proposals.
- ``cvxpy``: the same QP written the usual research-code way: one ``cvxpy.Problem`` per N with
  ``Parameter``s for the proposal, the CLF/CBF row coefficients (``L_g V tau_max``,
  ``L_g h_bar tau_max``), right-hand sides and slack coefficients (``V_hat``, ``h_bar_hat``),
  solved with ``problem.solve(solver=cp.PIQP)`` at the shield's tolerances. It re-solves QPs the
  shielded run met: the shield's ``x_hat`` and proposal are recorded (outside the timed region),
  its rows re-computed untimed with ``shield.rows(x_hat)``; only the parameter update and
  ``problem.solve`` are timed, and the solution is compared with the shield's.

piqp reports no run time unless its ``compute_timings`` setting is on: where
``shields.solver.SOLVER_SETTINGS["piqp"]`` lacks it, this script turns it on in its own process
(no file is changed; ``--no-solver-timings`` keeps the shield's settings as they are). cvxpy's PIQP
gets the shield's piqp settings, so both solve to the same tolerances.

Targets (medians): at N = 4, filter (``report.solve_time``) <= 200 us, shielded step <= 3x the
unshielded step, cvxpy / filter >= 20, filter / piqp's own time <= 3; at N = 64, shielded step
<= 25 ms.

Usage::

    python -m scripts.bench_shield --out results/bench_shield        # full run, ~1-2 min
    python -m scripts.bench_shield --out /tmp/bench --quick          # smoke run (N = 2, 4)

Writes ``<out>/bench_shield.json`` (figures, targets, pass/fail, versions, machine) and
``<out>/bench_shield.png`` (time split vs N). ``--strict`` exits with status 1 when a target fails.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import gc
import json
import math
import os
import platform
import sys
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

NS = (2, 4, 8, 16, 32, 64)
QUICK_NS = (2, 4)
SPLIT_KEYS = ("rows", "assembly", "solve", "certify", "solver", "info")
CVXPY_STEP_CAP = ((8, 200), (16, 50), (10**9, 10))  # (largest N, most timed cvxpy solves)
QUICK_CVXPY_STEPS = 10

T_FILTER_N, T_FILTER_US = 4, 200.0  # median filter time at N = 4
T_STEP_RATIO = 3.0  # shielded / unshielded step at N = 4, at most
T_CVXPY_RATIO = 20.0  # cvxpy / shield filter at N = 4, at least
T_SOLVER_RATIO = 3.0  # shield filter / solver's own time at N = 4, at most
T_BIG_N, T_BIG_STEP_MS = 64, 25.0  # median shielded step at N = 64


# -- cases -----------------------------------------------------------------------------------
@dataclass
class Case:
    """One thing under test at one N: ``shield``, ``plain`` or ``cvxpy``."""

    kind: str
    n: int
    scenario: str
    steps: int
    warmup: int
    env: object = None
    policy: object = None
    obs: dict | None = None
    records: dict = field(default_factory=dict)  # name -> list of per-step values (s or ns)
    block_medians: dict = field(default_factory=dict)  # name -> per-round medians
    extra: dict = field(default_factory=dict)
    setup_s: float = float("nan")
    first_step_ms: float = float("nan")

    @property
    def label(self) -> str:
        return f"{self.kind} N={self.n}"

    def add(self, name: str, values: list) -> None:
        self.records.setdefault(name, []).extend(values)
        if values:
            self.block_medians.setdefault(name, []).append(float(np.median(values)))


def _policy(name: str, seed: int):
    import agents

    return agents.RandomPolicy(seed) if name == "random" else agents.NominalPolicy()


def _max_time(total_steps: int, dt: float) -> float:
    return float(math.ceil(2.0 * (total_steps + 100) * dt))


def _make_env(n: int, scenario: str, total_steps: int):
    import marine_env

    env = marine_env.parallel_env(n_agents=n, scenario=scenario,
                                  max_time=_max_time(total_steps, 0.05))
    if (total_steps + 100) * env.dt > env.max_time:
        raise RuntimeError(f"N={n}: max_time={env.max_time} too short for {total_steps} steps")
    return env


def _check_alive(case: Case) -> None:
    if len(case.env.agents) != case.n:
        raise RuntimeError(f"{case.label}: the episode ended during timing "
                           f"({len(case.env.agents)} agents left); raise max_time")


def _build_stepper(case: Case, args) -> None:
    """``shield`` or ``plain`` case: env, policy, reset (and the shield's calibration)."""
    start = time.perf_counter()
    env = _make_env(case.n, case.scenario, case.warmup + case.steps)
    if case.kind == "shield":
        import shields

        env = shields.Shield(env)
    case.obs, _ = env.reset(seed=args.seed)
    case.env = env
    case.policy = _policy(args.policy, args.seed)
    case.setup_s = time.perf_counter() - start


def _shield_sample(case: Case, x_hat: np.ndarray) -> None:
    """Keep the state and answer of one shield step for the cvxpy case (untimed)."""
    rep = case.env.last_report
    pool = case.extra.setdefault("pool", [])
    if rep.fallback or rep.status != "solved":
        case.extra["fallback_skipped"] = case.extra.get("fallback_skipped", 0) + 1
        return
    if len(pool) < case.extra["pool_cap"]:
        pool.append((x_hat, np.array(rep.proposed, dtype=float), rep))


def _run_stepper(case: Case, count: int, timed: bool) -> None:
    """``count`` steps of a ``shield`` or ``plain`` case; records per-step figures if timed."""
    env, policy, clock = case.env, case.policy, time.perf_counter_ns
    shield = case.kind == "shield"
    base = env.unwrapped
    step = env.step
    obs = case.obs
    steps, filt, solver_t, fallback = [], [], [], []
    split = {k: [] for k in SPLIT_KEYS}
    statuses = case.extra.setdefault("status", Counter())
    for k in range(count):
        actions = policy.predict(obs, env)
        x_hat = base.x_hat if shield else None  # a copy, outside the timed region
        t0 = clock()
        obs, *_ = step(actions)
        dt_ns = clock() - t0
        if not timed and k == 0 and math.isnan(case.first_step_ms):
            case.first_step_ms = dt_ns / 1e6
        if shield:
            _shield_sample(case, x_hat)
        if not timed:
            continue
        steps.append(dt_ns / 1e9)
        if shield:
            rep = env.last_report
            timings = getattr(rep, "timings", None) or {}
            for key in SPLIT_KEYS:
                split[key].append(float(timings.get(key, np.nan)))
            filt.append(float(rep.solve_time))
            solver_t.append(float(rep.solver_time))
            fallback.append(bool(rep.fallback))
            statuses[rep.status] += 1
    case.obs = obs
    _check_alive(case)
    if timed:
        case.add("step", steps)
        if shield:
            case.add("filter", filt)
            case.add("solver_time", solver_t)
            for key in SPLIT_KEYS:
                case.add(key, split[key])
            case.records.setdefault("fallback", []).extend(fallback)


# -- the cvxpy formulation -------------------------------------------------------------------
CVXPY_SOLVER_OPTS = {  # used where shields.solver.SOLVER_SETTINGS has none for the solver
    "PIQP": {"eps_abs": 1e-9, "eps_rel": 1e-9, "compute_timings": True},
    "CLARABEL": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9},
    "OSQP": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True},
}


def _cvxpy_opts(solver: str) -> dict:
    """The shield's settings of the same solver (same tolerances), else ours."""
    try:
        from shields.solver import SOLVER_SETTINGS

        opts = dict(SOLVER_SETTINGS.get(solver.lower()) or CVXPY_SOLVER_OPTS.get(solver, {}))
    except ImportError:
        opts = dict(CVXPY_SOLVER_OPTS.get(solver, {}))
    if solver == "PIQP":
        opts["compute_timings"] = True  # solver_stats.solve_time
    return opts


def _installed() -> list[str]:
    import cvxpy as cp

    return list(cp.installed_solvers())


def _cvxpy_solver() -> tuple[str, str | None]:
    import cvxpy as cp

    installed = cp.installed_solvers()
    if "PIQP" in installed:
        return "PIQP", None
    for name in ("CLARABEL", "OSQP"):
        if name in installed:
            return name, f"cvxpy has no PIQP (installed: {installed}); used {name}"
    raise RuntimeError(f"cvxpy has neither PIQP, CLARABEL nor OSQP (installed: {installed})")


class CvxpyQP:
    """The shield's QP as a cvxpy ``Problem`` built once, data in ``Parameter``s::

        min 1/2 w_a |a - a_prop|^2 + sum (1/2 w_1 d1^2 + q d1) + sum 1/2 w_k dk^2
        s.t. sum_c clf_lg[i, c] a[i, c] - V_hat[i] d1[i] <= clf_rhs[i]          (per agent)
             cbf_lg[k] . (a[agent_a[k]], a[agent_b[k]]) + h_bar_hat[k] dk[k] <= cbf_rhs[k]
             -1 <= a <= 1, dk >= 0
    """

    def __init__(self, shield, solver: str) -> None:
        import cvxpy as cp

        c, s = shield.config, shield.structure
        lay = s.layout
        n, k = lay.n_agents, lay.n_barriers
        self.structure, self.solver = s, solver
        self.opts = _cvxpy_opts(solver)
        pair = np.flatnonzero(lay.has_b)
        single = np.flatnonzero(~lay.has_b)
        self.pair, self.single = pair, single
        self.a = cp.Variable((n, 2), name="a")
        self.prop = cp.Parameter((n, 2), name="a_prop")
        self.cbf_pair = cp.Parameter((len(pair), 4), name="cbf_lg_pair")
        self.cbf_single = cp.Parameter((len(single), 2), name="cbf_lg_single")
        self.cbf_rhs = cp.Parameter(k, name="cbf_rhs")
        cost = 0.5 * c.action_weight * cp.sum_squares(self.a - self.prop)
        cbf_lhs = []
        if len(pair):
            a_a, a_b = self.a[lay.agent_a[pair]], self.a[lay.agent_b[pair]]
            cbf_lhs.append((pair, cp.sum(cp.multiply(self.cbf_pair[:, 0:2], a_a)
                                         + cp.multiply(self.cbf_pair[:, 2:4], a_b), axis=1)))
        if len(single):
            cbf_lhs.append((single, cp.sum(cp.multiply(self.cbf_single,
                                                       self.a[lay.agent_a[single]]), axis=1)))
        constraints = [self.a <= 1.0, self.a >= -1.0]
        if s.slack_gain:
            self.dk = cp.Variable(k, name="delta_k")
            self.h_bar_hat = cp.Parameter(k, name="h_bar_hat")
            cost += 0.5 * c.cbf_slack_weight * cp.sum_squares(self.dk)
            constraints.append(self.dk >= 0.0)
        for idx, lhs in cbf_lhs:
            if s.slack_gain:
                lhs = lhs + cp.multiply(self.h_bar_hat[idx], self.dk[idx])
            constraints.append(lhs <= self.cbf_rhs[idx])
        if s.clf:
            self.d1 = cp.Variable(n, name="delta_1")
            self.clf_lg = cp.Parameter((n, 2), name="clf_lg")
            self.v_hat = cp.Parameter(n, name="V_hat")
            self.clf_rhs = cp.Parameter(n, name="clf_rhs")
            cost += (0.5 * c.clf_slack_weight * cp.sum_squares(self.d1)
                     + c.clf_slack_linear * cp.sum(self.d1))
            constraints.append(cp.sum(cp.multiply(self.clf_lg, self.a), axis=1)
                               - cp.multiply(self.v_hat, self.d1) <= self.clf_rhs)
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        if not self.problem.is_dpp():
            raise RuntimeError("the cvxpy formulation is not DPP")

    def values(self, rows, problem, proposal: np.ndarray, tau_max: np.ndarray) -> dict:
        """Parameter values from the shield's rows and assembled QP (untimed)."""
        s = self.structure
        n = s.n_agents
        cbf_lg = rows.cbf_lg * np.concatenate([tau_max, tau_max])
        h = np.asarray(problem.h, dtype=float)
        vals = {"prop": np.asarray(proposal, dtype=float),
                "cbf_pair": cbf_lg[self.pair], "cbf_single": cbf_lg[self.single, 0:2],
                "cbf_rhs": h[n:] if s.clf else h}
        if s.slack_gain:
            vals["h_bar_hat"] = np.asarray(rows.h_bar_hat, dtype=float)
        if s.clf:
            vals.update(clf_lg=rows.clf_lg * tau_max, v_hat=np.asarray(rows.v_hat, dtype=float),
                        clf_rhs=h[:n])
        return vals

    def set_values(self, vals: dict) -> None:
        for name, value in vals.items():
            getattr(self, name).value = value

    def solve(self) -> None:
        import cvxpy as cp

        self.problem.solve(solver=getattr(cp, self.solver), **self.opts)

    def z(self) -> np.ndarray | None:
        parts = [self.a.value]
        if self.structure.clf:
            parts.append(self.d1.value)
        if self.structure.slack_gain:
            parts.append(self.dk.value)
        if any(p is None for p in parts):
            return None
        return np.concatenate([np.ravel(p) for p in parts])


def _shield_z(rep, structure) -> np.ndarray:
    parts = [np.asarray(rep.applied, dtype=float).ravel()]
    if structure.clf:
        parts.append(np.asarray(rep.delta_clf, dtype=float))
    if structure.slack_gain:
        parts.append(np.asarray(rep.delta_cbf, dtype=float))
    return np.concatenate(parts)


def _objective(problem, z: np.ndarray) -> float:
    return float(0.5 * np.dot(problem.p_diag * z, z) + np.dot(problem.q, z))


def _build_cvxpy(case: Case, shield_case: Case, solver: str) -> None:
    start = time.perf_counter()
    case.env = CvxpyQP(shield_case.env, solver)
    case.extra.update(shield=shield_case, cursor=0, build_s=time.perf_counter() - start,
                      n_params=len(case.env.problem.parameters()),
                      n_constraints=len(case.env.problem.constraints))
    case.setup_s = case.extra["build_s"]


def _run_cvxpy(case: Case, count: int, timed: bool) -> None:
    """``count`` cvxpy solves of QPs the shield met, compared with the shield's answers."""
    from shields.qp import assemble

    qp: CvxpyQP = case.env
    shield_case: Case = case.extra["shield"]
    shield = shield_case.env
    base = shield.unwrapped
    c = shield.config
    weights = (c.action_weight, c.clf_slack_weight, c.clf_slack_linear, c.cbf_slack_weight,
               c.cbf_gain)
    pool = shield_case.extra.get("pool", [])
    if not pool:
        raise RuntimeError(f"N={case.n}: no solved shield step to re-solve with cvxpy")
    clock = time.perf_counter_ns
    upd, slv, tot, own = [], [], [], []
    diffs, d_act, d_slack, resid, objd = [], [], [], [], []
    statuses = case.extra.setdefault("status", Counter())
    for k in range(count):
        # a QP the shield met, in order; wraps around when the pool is used up
        x_hat, proposal, rep = pool[case.extra["cursor"] % len(pool)]
        case.extra["cursor"] += 1
        rows, *_ = shield.rows(x_hat)
        problem = assemble(rows, proposal, base.action_scale, shield.structure, *weights)
        vals = qp.values(rows, problem, proposal, base.action_scale)
        t0 = clock()
        qp.set_values(vals)
        t1 = clock()
        qp.solve()
        t2 = clock()
        if not timed and k == 0 and math.isnan(case.first_step_ms):
            case.first_step_ms = (t2 - t0) / 1e6
        statuses[qp.problem.status] += 1
        z = qp.z()
        if timed:
            upd.append((t1 - t0) / 1e9)
            slv.append((t2 - t1) / 1e9)
            tot.append((t2 - t0) / 1e9)
            own.append(float(qp.problem.solver_stats.solve_time or np.nan))
        if z is None:
            diffs.append(np.inf)
            continue
        z_shield = _shield_z(rep, shield.structure)
        z_clip = z.copy()
        z_clip[:2 * case.n] = np.clip(z_clip[:2 * case.n], -1.0, 1.0)  # the shield clips too
        diff = np.abs(z_clip - z_shield)
        na = 2 * case.n
        diffs.append(float(np.max(diff)))
        d_act.append(float(np.max(diff[:na])))
        d_slack.append(float(np.max(diff[na:], initial=0.0)))
        resid.append(problem.residual(z))
        f_cvx, f_sh = _objective(problem, z), _objective(problem, z_shield)
        objd.append(abs(f_cvx - f_sh) / (1.0 + abs(f_sh)))
    for name, vals in (("max_abs_diff", diffs), ("action_diff", d_act), ("slack_diff", d_slack),
                       ("residual", resid), ("objective_rel_diff", objd)):
        case.records.setdefault(name, []).extend(vals)
    if timed:
        case.add("update", upd)
        case.add("solve", slv)
        case.add("total", tot)
        case.add("solver_time", own)


# -- statistics ------------------------------------------------------------------------------
def _summary(values, scale: float = 1e6) -> dict:
    """median, p99 and more of a list of seconds, in us (``scale``)."""
    t = np.asarray(values, dtype=np.float64) * scale
    t = t[np.isfinite(t)]
    if t.size == 0:
        return {"n": 0, "median": None, "p99": None}
    return {"n": int(t.size), "median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
            "p90": float(np.percentile(t, 90)), "mean": float(t.mean()), "min": float(t.min()),
            "max": float(t.max())}


def _rounds(case: Case, name: str, scale: float = 1e6) -> list[float]:
    return [round(v * scale, 3) for v in case.block_medians.get(name, [])]


def _shield_stats(case: Case) -> dict:
    r = case.records
    steps, filt, info = (np.asarray(r[k], dtype=float) for k in ("step", "filter", "info"))
    solve, solver = np.asarray(r["solve"], dtype=float), np.asarray(r["solver"], dtype=float)
    derived = {"env_and_wrapper": steps - filt - np.nan_to_num(info),
               "solve_overhead": solve - solver}
    s = case.env.structure
    return {
        "n_agents": case.n, "scenario": case.scenario, "steps": len(r["step"]),
        "step_us": _summary(r["step"]), "filter_us": _summary(r["filter"]),
        "split_us": {k: _summary(r[k]) for k in SPLIT_KEYS},
        "derived_us": {k: _summary(v) for k, v in derived.items()},
        "report_solver_time_us": _summary(r["solver_time"]),
        "round_median_step_us": _rounds(case, "step"),
        "round_median_filter_us": _rounds(case, "filter"),
        "fallback_steps": int(np.sum(r["fallback"])),
        "status_counts": dict(case.extra.get("status", {})),
        "qp": {"n_vars": s.n_vars, "n_rows": s.n_rows, "nnz_g": int(len(s.pattern[0])),
               "n_barriers": s.layout.n_barriers},
        "warmup_steps": case.warmup, "first_warmup_step_ms": case.first_step_ms,
        "setup_s": case.setup_s,
    }


def _plain_stats(case: Case) -> dict:
    return {"n_agents": case.n, "scenario": case.scenario, "steps": len(case.records["step"]),
            "step_us": _summary(case.records["step"]),
            "round_median_step_us": _rounds(case, "step"), "warmup_steps": case.warmup,
            "first_warmup_step_ms": case.first_step_ms, "setup_s": case.setup_s}


def _cvxpy_stats(case: Case) -> dict:
    r = case.records
    finite = [d for d in r["max_abs_diff"] if np.isfinite(d)]
    return {
        "n_agents": case.n, "steps": len(r["total"]), "solver": case.env.solver,
        "solver_opts": {k: v for k, v in case.env.opts.items()},
        "total_us": _summary(r["total"]), "update_us": _summary(r["update"]),
        "solve_us": _summary(r["solve"]), "solver_time_us": _summary(r["solver_time"]),
        "round_median_total_us": _rounds(case, "total"),
        "solutions_compared": len(r["max_abs_diff"]),
        "distinct_qps": min(case.extra["cursor"], len(case.extra["shield"].extra["pool"])),
        "failed": int(len(r["max_abs_diff"]) - len(finite)),
        "max_abs_diff_vs_shield": float(max(finite)) if finite else None,
        "median_abs_diff_vs_shield": float(np.median(finite)) if finite else None,
        "max_action_diff_vs_shield": float(max(r["action_diff"])) if r["action_diff"] else None,
        "max_slack_diff_vs_shield": float(max(r["slack_diff"])) if r["slack_diff"] else None,
        "max_residual_in_shield_qp": float(max(r["residual"])) if r["residual"] else None,
        "max_objective_rel_diff": float(max(r["objective_rel_diff"]))
        if r["objective_rel_diff"] else None,
        "status_counts": dict(case.extra.get("status", {})),
        "shield_steps_skipped_fallback": int(case.extra["shield"].extra.get(
            "fallback_skipped", 0)),
        "build_s": case.extra["build_s"], "first_solve_ms": case.first_step_ms,
        "n_params": case.extra["n_params"], "n_constraints": case.extra["n_constraints"],
        "warmup_solves": case.warmup,
    }


def _med(stats: dict | None, *path) -> float | None:
    node = stats
    for key in path:
        if node is None:
            return None
        node = node.get(key)
    return None if node is None else node.get("median")


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or b == 0:
        return None
    return float(a / b)


def _ratios(sh: dict, pl: dict | None, cv: dict | None) -> dict:
    filt = _med(sh, "filter_us")
    return {
        "shielded_over_unshielded_step": _ratio(_med(sh, "step_us"), _med(pl, "step_us")),
        "cvxpy_over_shield_filter": _ratio(_med(cv, "total_us"), filt),
        "cvxpy_solve_call_over_shield_solve": _ratio(_med(cv, "solve_us"),
                                                     _med(sh, "split_us", "solve")),
        "shield_filter_over_solver": _ratio(filt, _med(sh, "split_us", "solver")),
        "cvxpy_over_its_solver": _ratio(_med(cv, "total_us"), _med(cv, "solver_time_us")),
    }


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _machine() -> dict:
    uname = platform.uname()
    return {"platform": platform.platform(), "machine": uname.machine,
            "processor": uname.processor or platform.processor(), "cpu_count": os.cpu_count(),
            "python_implementation": platform.python_implementation(),
            "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def _source_state() -> dict:
    """Commit and uncommitted files of the code under test (the tree may be in flux)."""
    import hashlib
    import subprocess

    root = Path(__file__).resolve().parent.parent
    out: dict = {}
    try:
        out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, text=True,
                                       capture_output=True, timeout=10).stdout.strip() or None
        status = subprocess.run(["git", "status", "--porcelain", "--", "shields", "marine_env",
                                 "agents"], cwd=root, text=True, capture_output=True,
                                timeout=10).stdout
        out["uncommitted"] = [line.strip() for line in status.splitlines() if line.strip()]
    except (OSError, subprocess.SubprocessError) as err:
        out["git_error"] = str(err)
    out["sha256_12"] = {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()[:12]
                        for d in ("shields", "marine_env") for f in sorted((root / d).glob("*.py"))}
    return out


def _steps_for(n: int, base: int, floor: int) -> int:
    """``base`` steps up to N = 4, then fewer in proportion to N, never under ``floor``."""
    return max(min(floor, base), int(round(base * 4 / max(n, 4))))


def _cvxpy_steps(n: int, args) -> int:
    if args.cvxpy_steps is not None:
        return args.cvxpy_steps
    if args.quick:
        return QUICK_CVXPY_STEPS
    return next(cap for top, cap in CVXPY_STEP_CAP if n <= top)


# -- output ----------------------------------------------------------------------------------
def _f(x, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _table(results: dict) -> str:
    head = (f"{'N':>3} {'steps':>5} | {'step':>8} {'p99':>8} | {'plain':>6} {'p99':>6} | "
            f"{'filter':>7} {'p99':>7} | {'rows':>6} {'assem':>5} {'solve':>7} {'piqp':>7} "
            f"{'cert':>5} {'info':>6} | {'cvxpy':>7} {'p99':>7} {'(n)':>4} {'|da|':>7} | "
            f"{'sh/pl':>5} {'cv/fi':>5} {'fi/sv':>5}")
    lines = ["medians (p99 where named) in us; step/plain: env.step shielded/unshielded; "
             "filter = report.solve_time; cvxpy = parameter update + problem.solve",
             head, "-" * len(head)]
    for n, row in results.items():
        sh, pl, cv, ra = row["shield"], row["plain"], row["cvxpy"], row["ratios"]
        sp = sh["split_us"]
        diff = cv["max_action_diff_vs_shield"] if cv else None
        dz = "-" if diff is None else f"{diff:.0e}"
        lines.append(
            f"{n:>3} {sh['steps']:>5} | {_f(sh['step_us']['median'], 0):>8} "
            f"{_f(sh['step_us']['p99'], 0):>8} | {_f(_med(pl, 'step_us'), 0):>6} "
            f"{_f(pl['step_us']['p99'] if pl else None, 0):>6} | "
            f"{_f(sh['filter_us']['median'], 0):>7} {_f(sh['filter_us']['p99'], 0):>7} | "
            f"{_f(sp['rows']['median'], 0):>6} {_f(sp['assembly']['median'], 0):>5} "
            f"{_f(sp['solve']['median'], 0):>7} {_f(sp['solver']['median'], 0):>7} "
            f"{_f(sp['certify']['median'], 0):>5} {_f(sp['info']['median'], 0):>6} | "
            f"{_f(_med(cv, 'total_us'), 0):>7} "
            f"{_f(cv['total_us']['p99'] if cv else None, 0):>7} "
            f"{(cv['steps'] if cv else 0):>4} "
            f"{dz:>7} | "
            f"{_f(ra['shielded_over_unshielded_step'], 1):>5} "
            f"{_f(ra['cvxpy_over_shield_filter'], 1):>5} "
            f"{_f(ra['shield_filter_over_solver'], 1):>5}")
    return "\n".join(lines)


def _plot(path: Path, results: dict, targets: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = list(results)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13.0, 5.4), dpi=120)
    # left: share of the shielded step, stacked
    parts = [("rows", lambda s: s["split_us"]["rows"], "tab:blue"),
             ("assembly", lambda s: s["split_us"]["assembly"], "tab:cyan"),
             ("solver (piqp own)", lambda s: s["split_us"]["solver"], "tab:red"),
             ("solve overhead (setup, interface, residual)",
              lambda s: s["derived_us"]["solve_overhead"], "tab:orange"),
             ("certify", lambda s: s["split_us"]["certify"], "tab:purple"),
             ("info dicts", lambda s: s["split_us"]["info"], "tab:olive"),
             ("env physics + wrapper", lambda s: s["derived_us"]["env_and_wrapper"], "tab:gray")]
    x = np.arange(len(ns))
    bottom = np.zeros(len(ns))
    totals = np.array([sum((fn(results[n]["shield"])["median"] or 0.0) for _, fn, _ in parts)
                       for n in ns])
    for name, fn, color in parts:
        vals = np.array([fn(results[n]["shield"])["median"] or 0.0 for n in ns])
        share = 100.0 * vals / np.where(totals > 0, totals, 1.0)
        ax1.bar(x, share, bottom=bottom, color=color, label=name, width=0.7)
        bottom += share
    ax1.set_xticks(x, [str(n) for n in ns])
    ax1.set_xlabel("number of agents N")
    ax1.set_ylabel("share of the median shielded step (%)")
    ax1.set_ylim(0, 100)
    ax1.set_title("split of the shielded env.step (medians)", fontsize=10)
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
               frameon=False)
    # right: absolute medians vs N
    lines = [("shielded env.step", lambda r: _med(r["shield"], "step_us"), "k", "o-"),
             ("unshielded env.step", lambda r: _med(r["plain"], "step_us"), "tab:gray", "s-"),
             ("shield filter (report.solve_time)", lambda r: _med(r["shield"], "filter_us"),
              "tab:blue", "o-"),
             ("  rows", lambda r: _med(r["shield"], "split_us", "rows"), "tab:blue", ".:"),
             ("  solve (solver call + residual check)",
              lambda r: _med(r["shield"], "split_us", "solve"), "tab:orange", ".:"),
             ("  piqp own time", lambda r: _med(r["shield"], "split_us", "solver"), "tab:red",
              ".:"),
             ("  info dicts", lambda r: _med(r["shield"], "split_us", "info"), "tab:olive", ".:"),
             ("cvxpy Parameters: update + solve", lambda r: _med(r["cvxpy"], "total_us"),
              "tab:green", "D-")]
    for name, fn, color, style in lines:
        pts = [(n, fn(results[n])) for n in ns]
        pts = [(n, v) for n, v in pts if v is not None and v > 0]
        if pts:
            ax2.plot(*zip(*pts, strict=True), style, color=color, label=name, lw=1.2, ms=4)
    if T_FILTER_N in results:
        ax2.plot([T_FILTER_N], [T_FILTER_US], "b*", ms=11,
                 label=f"target: filter <= {T_FILTER_US:g} us at N={T_FILTER_N}")
    if T_BIG_N in results:
        ax2.plot([T_BIG_N], [T_BIG_STEP_MS * 1e3], "k*", ms=11,
                 label=f"target: step <= {T_BIG_STEP_MS:g} ms at N={T_BIG_N}")
    ax2.set_xscale("log", base=2)
    ax2.set_yscale("log")
    ax2.set_xticks(ns, [str(n) for n in ns])
    ax2.set_xlabel("number of agents N")
    ax2.set_ylabel("median wall time (us)")
    passed = sum(1 for t in targets.values() if isinstance(t, dict) and t.get("pass"))
    judged = sum(1 for t in targets.values() if isinstance(t, dict) and t.get("pass") is not None)
    ax2.set_title(f"time vs N   (targets passed: {passed}/{judged})", fontsize=10)
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2,
               frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _targets(results: dict) -> dict:
    def target(value, bound, kind, unit=""):
        ok = None if value is None else bool(value <= bound if kind == "max" else value >= bound)
        return {"value": value, f"target_{kind}": bound, "unit": unit, "pass": ok}

    r4, r64 = results.get(T_FILTER_N), results.get(T_BIG_N)
    out = {
        "n4_filter_median_us": target(_med(r4["shield"], "filter_us") if r4 else None,
                                      T_FILTER_US, "max", "us"),
        "n4_shielded_over_unshielded_step": target(
            r4["ratios"]["shielded_over_unshielded_step"] if r4 else None, T_STEP_RATIO, "max"),
        "n4_cvxpy_over_shield_filter": target(
            r4["ratios"]["cvxpy_over_shield_filter"] if r4 else None, T_CVXPY_RATIO, "min"),
        "n4_shield_filter_over_solver": target(
            r4["ratios"]["shield_filter_over_solver"] if r4 else None, T_SOLVER_RATIO, "max"),
        "n64_shielded_step_median_ms": target(
            _med(r64["shield"], "step_us") / 1e3 if r64 else None, T_BIG_STEP_MS, "max", "ms"),
    }
    judged = [t["pass"] for t in out.values() if t["pass"] is not None]
    out["all_pass"] = bool(all(judged)) if len(judged) == 5 else None
    return out


def _print_targets(targets: dict) -> None:
    fmt = {True: "PASS", False: "FAIL", None: "n/a"}
    text = {"n4_filter_median_us": f"N={T_FILTER_N} shield filter median (rows+assembly+solve+"
                                   f"certify) <= {T_FILTER_US:g} us",
            "n4_shielded_over_unshielded_step": f"N={T_FILTER_N} shielded / unshielded step "
                                                f"<= {T_STEP_RATIO:g}x",
            "n4_cvxpy_over_shield_filter": f"N={T_FILTER_N} cvxpy (update+solve) / shield filter "
                                           f">= {T_CVXPY_RATIO:g}x",
            "n4_shield_filter_over_solver": f"N={T_FILTER_N} shield filter / piqp's own time "
                                            f"<= {T_SOLVER_RATIO:g}x",
            "n64_shielded_step_median_ms": f"N={T_BIG_N} shielded step median <= "
                                           f"{T_BIG_STEP_MS:g} ms"}
    for key, label in text.items():
        t = targets[key]
        unit = f" {t['unit']}" if t["unit"] else ""
        value = "n/a" if t["value"] is None else f"{t['value']:.2f}{unit}"
        print(f"  [{fmt[t['pass']]}] {label}: {value}")
    print(f"  all targets: {fmt[targets['all_pass']]}")


# -- main ------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m scripts.bench_shield",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/bench_shield"),
                   help="output folder (default: results/bench_shield)")
    p.add_argument("--quick", action="store_true",
                   help="tiny smoke run: N = 2, 4, few steps, 2 rounds")
    p.add_argument("--n-agents", type=int, nargs="+", default=None,
                   help=f"N values (default: {' '.join(map(str, NS))})")
    p.add_argument("--policy", choices=("random", "nominal"), default="random",
                   help="proposals: agents.RandomPolicy(seed) (default) or agents.NominalPolicy()")
    p.add_argument("--steps", type=int, default=None,
                   help="timed steps (shielded and unshielded each) for N <= 4, scaled by 4/N "
                        "above (default 2000; quick 30)")
    p.add_argument("--min-steps", type=int, default=None,
                   help="fewest timed steps at large N (default 100; quick 30)")
    p.add_argument("--cvxpy-steps", type=int, default=None,
                   help="timed cvxpy solves per N (default: 200 up to N=8, 50 at N=16, 10 at "
                        f"N>=32; quick {QUICK_CVXPY_STEPS})")
    p.add_argument("--warmup", type=int, default=None,
                   help="untimed steps per env before timing (default 30; quick 5)")
    p.add_argument("--cvxpy-warmup", type=int, default=2,
                   help="untimed cvxpy solves per N before timing (default 2)")
    p.add_argument("--rounds", type=int, default=None,
                   help="interleaved rounds the timed steps are split into (default 10; quick 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of scenarios and proposals")
    p.add_argument("--no-cvxpy", action="store_true", help="skip the cvxpy comparison")
    p.add_argument("--no-solver-timings", action="store_true",
                   help="keep the shield's piqp settings as they are, even without "
                        "compute_timings (report.solver_time is then 0)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--strict", action="store_true", help="exit with status 1 if a target fails")
    args = p.parse_args(argv)
    q = args.quick
    if args.n_agents is None:
        args.n_agents = list(QUICK_NS if q else NS)
    for name, full, quick in (("steps", 2000, 30), ("min_steps", 100, 30), ("warmup", 30, 5),
                              ("rounds", 10, 2)):
        if getattr(args, name) is None:
            setattr(args, name, quick if q else full)
    if min(args.n_agents) < 2:
        p.error("N must be >= 2")
    if min(args.steps, args.min_steps, args.warmup, args.rounds, args.cvxpy_warmup + 1) < 1:
        p.error("--steps, --min-steps, --warmup, --rounds must be >= 1, --cvxpy-warmup >= 0")
    if args.cvxpy_steps is not None and args.cvxpy_steps < 1:
        p.error("--cvxpy-steps must be >= 1")
    return args


def _enable_solver_timings() -> dict:
    """Turn on piqp's own timer for the shield in this process; returns what was done."""
    import shields.solver as solver

    settings = getattr(solver, "SOLVER_SETTINGS", None)
    if not isinstance(settings, dict):
        return {"patched": False, "why": "shields.solver.SOLVER_SETTINGS not found"}
    before = dict(settings.get("piqp", {}))
    if before.get("compute_timings"):
        return {"patched": False, "why": "already on", "piqp_settings": before}
    settings["piqp"] = {**before, "compute_timings": True}
    return {"patched": True, "piqp_settings_before": before, "piqp_settings": settings["piqp"]}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from tqdm import tqdm

    source = _source_state()  # before the imports below load the code under test

    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"shields\..*")
    solver_patch = ({"patched": False, "why": "--no-solver-timings"} if args.no_solver_timings
                    else _enable_solver_timings())
    cvx_solver, cvx_note = (None, "skipped (--no-cvxpy)") if args.no_cvxpy else _cvxpy_solver()

    ns = list(dict.fromkeys(args.n_agents))
    cases: dict[int, dict[str, Case]] = {}
    for n in ns:
        scen = "paper" if n == 4 else "random"
        steps = max(args.rounds, _steps_for(n, args.steps, args.min_steps))
        row = {"shield": Case("shield", n, scen, steps, args.warmup),
               "plain": Case("plain", n, scen, steps, args.warmup)}
        row["shield"].extra["pool_cap"] = 0
        if cvx_solver:
            row["cvxpy"] = Case("cvxpy", n, scen, max(args.rounds, _cvxpy_steps(n, args)),
                                args.cvxpy_warmup)
            row["shield"].extra["pool_cap"] = args.warmup + row["cvxpy"].steps + 5
        cases[n] = row
    flat = [c for row in cases.values() for c in row.values()]
    runner = {"shield": _run_stepper, "plain": _run_stepper, "cvxpy": _run_cvxpy}

    total = sum(c.warmup + c.steps for c in flat)
    wall0 = time.perf_counter()
    with tqdm(total=total, unit="step", disable=args.no_progress, file=sys.stderr,
              dynamic_ncols=True) as bar:
        # build and warm up everything first (numba, calibration, cvxpy compilation)
        for row in cases.values():
            for case in row.values():
                bar.set_postfix_str(f"warm-up {case.label}")
                if case.kind == "cvxpy":
                    _build_cvxpy(case, row["shield"], cvx_solver)
                else:
                    _build_stepper(case, args)
                if case.warmup:
                    runner[case.kind](case, case.warmup, timed=False)
                bar.update(case.warmup)
        # timed, interleaved rounds: a block of every case per round, in a seeded order
        order_rng = np.random.default_rng([args.seed, 54321])
        bounds = {id(c): np.linspace(0, c.steps, args.rounds + 1).round().astype(int)
                  for c in flat}
        for r in range(args.rounds):
            for idx in order_rng.permutation(len(flat)):
                case = flat[idx]
                lo, hi = bounds[id(case)][r], bounds[id(case)][r + 1]
                if hi <= lo:
                    continue
                bar.set_postfix_str(f"round {r + 1}/{args.rounds} {case.label}")
                gc.collect()
                runner[case.kind](case, int(hi - lo), timed=True)
                bar.update(int(hi - lo))
    wall = time.perf_counter() - wall0

    results = {}
    for n, row in cases.items():
        sh = _shield_stats(row["shield"])
        pl = _plain_stats(row["plain"])
        cv = _cvxpy_stats(row["cvxpy"]) if "cvxpy" in row else None
        results[n] = {"shield": sh, "plain": pl, "cvxpy": cv, "ratios": _ratios(sh, pl, cv)}
        for kind in ("shield", "plain"):
            row[kind].env.close()
    targets = _targets(results)

    import shields

    cfg = None
    first_shield = next(iter(cases.values()))["shield"].env
    if hasattr(first_shield, "config"):
        from dataclasses import asdict

        cfg = asdict(first_shield.config)
    solver_zero = [n for n, r in results.items()
                   if (r["shield"]["split_us"]["solver"]["median"] or 0.0) == 0.0]
    result = {
        "benchmark": "bench_shield",
        "description": "wall time of the shielded step (split), the unshielded step and a cvxpy "
                       "Parameter formulation of the same QP",
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": ["python", "-m", "scripts.bench_shield",
                    *(sys.argv[1:] if argv is None else argv)],
        "settings": {
            "quick": args.quick, "seed": args.seed, "policy": args.policy,
            "rounds": args.rounds, "warmup_steps": args.warmup, "steps_base": args.steps,
            "min_steps": args.min_steps, "cvxpy_warmup": args.cvxpy_warmup,
            "timer": "time.perf_counter_ns around each env.step / each cvxpy update and solve",
            "interleaving": "each round times one block of every case (shield, plain, cvxpy at "
                            "every N), in a seeded random order; gc.collect() before each block",
            "env": "marine_env.parallel_env(n_agents=N, scenario='paper' if N == 4 else "
                   "'random', max_time past the steps run), defaults otherwise (no current, no "
                   "noise, dt=0.05, substeps=2), reset(seed=seed)",
            "shield": "shields.Shield(env) with the default ShieldConfig",
            "shield_config": cfg,
            "piqp_timer": solver_patch,
            "cvxpy": {"solver": cvx_solver, "note": cvx_note,
                      "installed_solvers": None if args.no_cvxpy else _installed(),
                      "formulation": CvxpyQP.__doc__.strip() if cvx_solver else None,
                      "timed": "Parameter.value assignments + problem.solve(solver=cp.PIQP, "
                               "**the shield's piqp settings); rows and assembly used to fill "
                               "the parameters are computed untimed",
                      "qps": "the shield's own (x_hat, proposal) of solved, non-fallback steps, "
                             "in order, wrapping around when used up"},
            "total_wall_s": wall,
        },
        "results": {str(n): r for n, r in results.items()},
        "targets": targets,
        "warnings": ([f"report.solver_time median is 0 at N={solver_zero}: piqp's timer is off "
                      "(compute_timings), the filter/solver ratio is undefined"]
                     if solver_zero else []),
        "versions": {"python": platform.python_version(), "numpy": np.__version__,
                     "numba": _version("numba"), "pettingzoo": _version("pettingzoo"),
                     "qpsolvers": _version("qpsolvers"), "piqp": _version("piqp"),
                     "cvxpy": _version("cvxpy"), "scipy": _version("scipy"),
                     "marine-shield": _version("marine-shield"),
                     "shields_module": getattr(shields, "__file__", None)},
        "machine": _machine(),
        "source": source,
    }

    print()
    print(_table(results))
    print()
    if cvx_note:
        print(f"note: cvxpy: {cvx_note}")
    for w in result["warnings"]:
        print(f"warning: {w}")
    for n, r in results.items():
        cv = r["cvxpy"]
        if cv:
            def e(x):
                return "-" if x is None else f"{x:.1e}"

            print(f"N={n:>2}: cvxpy vs shield over {cv['solutions_compared']} solves "
                  f"({cv['distinct_qps']} distinct QPs, {cv['failed']} failed): max |da| actions "
                  f"{e(cv['max_action_diff_vs_shield'])}, max |d delta| slacks "
                  f"{e(cv['max_slack_diff_vs_shield'])}, objective rel. diff "
                  f"{e(cv['max_objective_rel_diff'])}, cvxpy residual in the shield's QP "
                  f"{e(cv['max_residual_in_shield_qp'])}; shield fallback steps "
                  f"{r['shield']['fallback_steps']}/{r['shield']['steps']}")
    print()
    _print_targets(targets)
    print(f"timed in {wall:.1f} s on {platform.platform()} ({os.cpu_count()} CPUs), "
          f"python {platform.python_version()}, numpy {np.__version__}")

    args.out.mkdir(parents=True, exist_ok=True)
    json_path, png_path = args.out / "bench_shield.json", args.out / "bench_shield.png"
    json_path.write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    _plot(png_path, results, targets)
    print(f"wrote {json_path}")
    print(f"wrote {png_path}")
    return 1 if args.strict and targets["all_pass"] is False else 0


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


if __name__ == "__main__":
    sys.exit(main())
