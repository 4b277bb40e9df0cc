"""Wall time of the shielded step (``shields.Shield``) against the unshielded env and a cvxpy
``Parameter`` formulation of the same QP.

At N = 2, 4, 8, 16, 32, 64 (scenario ``paper`` at N = 4, ``random`` otherwise) three cases per N
run in the same interleaved rounds (``agents.bench.timing``; compilation and calibration happen in
the
warm-up):

- ``shield``: ``Shield(parallel_env(...))`` stepped with the policy's proposals; per step the
  wall time of ``env.step``, the filter's ``report.solve_time`` and its split
  ``report.timings`` (rows, assembly, solve = solver call + residual check, certify, solver =
  the QP solver's own run time (daqp at small N under solver='auto', piqp above), info = the
  info dicts).
- ``plain``: ``parallel_env(...)`` stepped with the same kind of proposals.
- ``cvxpy``: the same QP as one ``cvxpy.Problem`` with ``Parameter``s (:class:`CvxpyCase`),
  solved by ``cp.PIQP`` with the shield's piqp settings, on QPs the shield met (rows recomputed
  untimed); only the parameter update and ``problem.solve`` are timed, and each solution is
  compared with the shield's.

Targets (medians): at N = 4, filter <= 200 us, shielded step <= 3x the unshielded step, cvxpy /
filter >= 20, filter / the solver's own time <= 3; at N = 64, shielded step <= 25 ms.

Usage::

    python -m scripts.bench_shield --out results/bench_shield        # full run, ~1-2 min
    python -m scripts.bench_shield --out /tmp/bench --quick          # smoke run (N = 2, 4)
    python -m scripts.bench_shield --mode centralized decentralized --n-agents 16 64 256 1024
                                                  # time vs N per strategy (scripts.bench_modes)

Writes ``<out>/bench_shield.json`` and ``<out>/bench_shield.png``; ``--strict`` exits with
status 1 when a target fails.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import asdict

import numpy as np

from agents.bench import cli, results, rounds, stats

DEFAULTS = {"n_agents": ((2, 4, 8, 16, 32, 64), (2, 4)), "steps": (2000, 30),
            "min_steps": (100, 30), "warmup": (30, 5), "rounds": (10, 2)}
SPLIT_KEYS = ("rows", "assembly", "solve", "certify", "solver", "info")
CHECKS = ("action_diff", "slack_diff", "objective_rel_diff", "residual")  # cvxpy vs shield
CVXPY_STEPS = ((8, 200), (16, 50), (10**9, 10))  # (largest N, timed cvxpy solves); quick 10
CVXPY_WARMUP = 2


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
        import agents
        import shields

        env = rounds.make_env(self.n, self.warmup + self.steps)
        # the cvxpy mirror (CvxpyCase) writes the paper's linear CLF row
        row = {"default": None}.get(self.clf_row, self.clf_row)  # None: ShieldConfig's own
        self.env = (shields.Shield(env, clf_row=row, mode=self.mode)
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
        import scipy.sparse as sp

        cp = rounds.require_bench("cvxpy")
        from shields.solve.solver import SOLVER_SETTINGS

        shield = self.shield_case.env
        c, s, lay = shield.config, shield.structure, shield.structure.layout
        if not (s.clf and s.slack_gain) or s.clf_cuts:
            raise ValueError("CvxpyCase writes the QP with ShieldConfig clf, slack_gain and "
                             "clf_row='paper'")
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
        from shields.solve.qp import assemble

        shield, clock, pool = self.shield_case.env, time.perf_counter_ns, self.shield_case.qps
        tau_max = shield.unwrapped.action_scale
        if not pool:
            raise RuntimeError(f"N={self.n}: no solved shield step to re-solve with cvxpy")
        rec = {"update": [], "solve": [], "total": [], "piqp_own": []}
        for _ in range(count):
            x_hat, proposal, z_shield = pool[self.cursor % len(pool)]  # wraps when used up
            self.cursor += 1
            rows = shield.rows(x_hat)[0]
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
        c, w = self.shield_case.env.config, self.shield_case.env.core.weights
        base = 0.0 if c.nonnegative_gains else -1e9
        return np.where(h_bar_hat > 0.0, max(w.recovery_gain, base), base)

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


def med(stats: dict | None, key: str) -> float | None:
    return stats[key]["median"] if stats and key in stats else None


def table(results: dict) -> str:
    cols = (("step", "shield", "step_us"), ("p99", "shield", "step_us"),
            ("plain", "plain", "step_us"), ("p99", "plain", "step_us"),
            ("filter", "shield", "filter_us"), ("p99", "shield", "filter_us"),
            *((name, "shield", f"{k}_us") for name, k in zip(
                ("rows", "assem", "solve", "cert", "solver", "info"), SPLIT_KEYS)),
            ("cvxpy", "cvxpy", "total_us"), ("p99", "cvxpy", "total_us"))
    head = (f"{'N':>3} {'steps':>5} " + " ".join(f"{c[0]:>7}" for c in cols)
            + f" {'(n)':>4} {'|da|':>6} {'sh/pl':>5} {'cv/fi':>5} {'fi/sv':>5}")
    lines = ["medians (p99 where named) in us; step/plain: env.step shielded/unshielded; "
             "filter = report.solve_time; cvxpy = parameter update + problem.solve",
             head, "-" * len(head)]
    for n, r in results.items():
        cells = [stats.fmt(r[who][key]["p99" if name == "p99" else "median"])
                 for name, who, key in cols]
        da = r["cvxpy"]["max_action_diff"]
        lines.append(f"{n:>3} {r['shield']['step_us']['n']:>5} "
                     + " ".join(f"{c:>7}" for c in cells)
                     + f" {r['cvxpy']['total_us']['n']:>4} {stats.fmt(da, '.0e'):>6}"
                     + "".join(f" {stats.fmt(v, '.1f'):>5}" for v in r["ratios"].values()))
    return "\n".join(lines)


def plot(results: dict, judged: dict):
    fig, (ax1, ax2) = results.figure(2, (13.0, 5.4))
    ns, x = list(results), np.arange(len(results))
    parts = (("rows", "rows", "tab:blue"), ("assembly", "assembly", "tab:cyan"),
             ("solver", "solver (piqp own)", "tab:red"),
             ("solve_overhead", "solve overhead (session call, residual check)", "tab:orange"),
             ("certify", "certify", "tab:purple"), ("info", "info dicts", "tab:olive"),
             ("env_wrapper", "env physics + wrapper", "tab:gray"))
    share = np.array([[med(results[n]["shield"], f"{k}_us") or 0.0 for n in ns]
                      for k, _, _ in parts])
    share = 100.0 * share / np.maximum(share.sum(axis=0), 1e-12)
    for (_, name, color), values, bottom in zip(parts, share, np.cumsum(share, 0) - share):
        ax1.bar(x, values, bottom=bottom, color=color, label=name, width=0.7)
    ax1.set_xticks(x, [str(n) for n in ns])
    ax1.set(xlabel="number of agents N", ylabel="share of the median shielded step (%)",
            ylim=(0, 100))
    ax1.set_title("split of the shielded env.step (medians)", fontsize=10)
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
               frameon=False)
    lines = (("shielded env.step", "shield", "step", "k", "o-"),
             ("unshielded env.step", "plain", "step", "tab:gray", "s-"),
             ("shield filter (report.solve_time)", "shield", "filter", "tab:blue", "o-"),
             ("  rows", "shield", "rows", "tab:blue", ".:"),
             ("  solve (session call + residual check)", "shield", "solve", "tab:orange", ".:"),
             ("  piqp own time", "shield", "solver", "tab:red", ".:"),
             ("  info dicts", "shield", "info", "tab:olive", ".:"),
             ("cvxpy Parameters: update + solve", "cvxpy", "total", "tab:green", "D-"))
    for name, who, key, color, style in lines:
        pts = [(n, med(results[n][who], f"{key}_us")) for n in ns]
        pts = [(n, v) for n, v in pts if v]
        if pts:
            ax2.plot(*zip(*pts), style, color=color, label=name, lw=1.2, ms=4)
    for n, value, style, what in ((4, 200.0, "b*", "filter"), (64, 25e3, "k*", "step")):
        if n in results:
            ax2.plot([n], [value], style, ms=11, label=f"target: {what} <= {value:g} us at N={n}")
    verdicts = [t["pass"] for t in judged.values() if t["pass"] is not None]
    results.log_axes_vs_n(ax2, ns, "median wall time (us)",
                         f"time vs N   (targets passed: {sum(verdicts)}/{len(verdicts)})")
    return fig


def targets(results: dict) -> dict:
    """The five targets, judged where their N was run."""
    r4, r64, t = results.get(4, {}), results.get(64, {}), stats.target
    ratios = r4.get("ratios", {})
    return {
        "n4_filter_median_us": t("N=4 shield filter median", med(r4.get("shield"), "filter_us"),
                                 200.0, "max", "us"),
        "n4_shielded_over_unshielded_step": t("N=4 shielded / unshielded step",
                                              ratios.get("shield_over_plain_step"), 3.0, "max"),
        "n4_cvxpy_over_shield_filter": t("N=4 cvxpy (update+solve) / shield filter",
                                         ratios.get("cvxpy_over_filter"), 20.0, "min"),
        "n4_shield_filter_over_solver": t("N=4 shield filter / the solver's own time",
                                          ratios.get("filter_over_piqp"), 3.0, "max"),
        "n64_shielded_step_median_ms": t("N=64 shielded step median", stats.ratio(
            med(r64.get("shield"), "step_us"), 1e3), 25.0, "max", "ms")}


def row(shield: StepCase, plain: StepCase, cvxpy: CvxpyCase) -> dict:
    """The figures of one N."""
    s, u, c = shield.stats(), plain.stats(), cvxpy.stats()
    return {"shield": s, "plain": u, "cvxpy": c, "ratios": {
        "shield_over_plain_step": stats.ratio(med(s, "step_us"), med(u, "step_us")),
        "cvxpy_over_filter": stats.ratio(med(c, "total_us"), med(s, "filter_us")),
        "filter_over_piqp": stats.ratio(med(s, "filter_us"), med(s, "solver_us"))}}


def main(argv: list[str] | None = None) -> int:
    p = cli.parser("bench_shield", __doc__, DEFAULTS)
    p.add_argument("--policy", choices=("random", "nominal"), default="random",
                   help="proposals: agents.RandomPolicy(seed) (default) or agents.NominalPolicy()")
    p.add_argument("--mode", nargs="+", choices=("centralized", "decentralized"),
                   help="sweep N for these shield strategies instead (scripts.bench_modes)")
    p.add_argument("--clf-row", choices=("paper", "sampled", "default"), default="paper",
                   help="ShieldConfig.clf_row of the shielded env (default paper: the cvxpy "
                        "mirror writes the paper's row; sampled or default only with --mode)")
    p.add_argument("--max-centralized", type=int, default=64,
                   help="with --mode: largest N run centralized (default 64)")
    args = cli.parse(p, argv, min_n=2)
    if args.clf_row != "paper" and not args.mode:
        p.error(f"--clf-row {args.clf_row}: only with --mode (the cvxpy mirror writes the "
                "paper's row)")
    if args.mode:
        from scripts import bench_modes

        return bench_modes.main(args, argv)
    head = results.header("bench_shield", "wall time of the shielded step (split), the "
                         "unshielded step and a cvxpy Parameter formulation of the same QP",
                         argv, args)

    trios = []
    for n in args.n_agents:
        steps = max(args.rounds, rounds.steps_for(n, args.steps, args.min_steps))
        cv_steps = max(args.rounds, 10 if args.quick else
                       next(cap for top, cap in CVXPY_STEPS if n <= top))
        shield = StepCase("shield", n, steps, args.warmup, args, keep=args.warmup + cv_steps)
        trios.append((shield, StepCase("plain", n, steps, args.warmup, args),
                      CvxpyCase(shield, cv_steps, CVXPY_WARMUP)))
    wall = rounds.run_interleaved([c for trio in trios for c in trio], args.rounds, args.seed,
                                  not args.no_progress)
    results = {trio[0].n: row(*trio) for trio in trios}
    result = {
        **head,
        "method": {
            "timer": "time.perf_counter_ns around each env.step / each cvxpy update and solve",
            "env": rounds.ENV_NOTE,
            "shield": "shields.Shield(env, clf_row='paper'), otherwise default ShieldConfig",
            "shield_config": asdict(trios[0][0].env.config),
            "cvxpy": CvxpyCase.__doc__.strip(),
            "total_wall_s": wall},
        "results": {str(n): r for n, r in results.items()},
        "targets": targets(results),
        "versions": results.versions("numba", "pettingzoo", "qpsolvers", "piqp", "cvxpy", "scipy"),
    }
    print()
    print(table(results))
    print()
    for n, r in results.items():
        cv = r["cvxpy"]
        diffs = ", ".join(f"{k} {stats.fmt(cv[f'max_{k}'], '.1e')}" for k in CHECKS)
        print(f"N={n:>2}: cvxpy vs shield over {cv['solves_compared']} solves "
              f"({cv['distinct_qps']} distinct QPs, {cv['failed']} failed), max {diffs}; "
              f"shield steps {r['shield']['status_counts']}")
    print()
    return results.finish(args, result, lambda: plot(results, result["targets"]))


if __name__ == "__main__":
    sys.exit(main())
