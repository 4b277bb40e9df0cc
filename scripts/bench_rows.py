"""Where the time of the filter's rows stage (``SafetyFilter.rows``) goes at small N: per
compiled kernel, its call from Python (argument unpacking, dispatch, boxing of the returned
arrays, the wrapper around it) against its compiled work alone (the same kernel called in a
loop inside one ``njit`` function), and a prototype that calls the same kernels, unchanged, from
one compiled function (one dispatch for the whole stage): what fusing the stage would save.

Measurement only: the kernels are those of ``shields.rows.rd2``, ``marine_env.safety``,
``shields.rows.lipschitz``, ``shields.rows.margins`` and ``shields.rows.clf``, called as ``rows``
calls them
(the paper's CLF row). Usage::

    python -m scripts.bench_rows --out results/bench_rows

Writes ``<out>/bench_rows.json``; prints the table (us per call, best of ``--repeat`` timeit
runs) for each setting (``clf``: the bench's shield at N = 4, ``rl``: the training filter).
"""

from __future__ import annotations

import argparse
import json
import time
import timeit
from pathlib import Path

import numpy as np
from numba import njit

from agents.bench.timing import json_safe, machine, versions


def shield_at(setting: str, n: int):
    """A stepped ``Shield`` of ``setting`` and its estimate ``x_hat``."""
    import agents
    import marine_env
    import shields
    from agents.bench import timing
    from agents.rl.training import RL_SHIELD

    if setting == "clf":
        env = shields.Shield(timing.make_env(n, 1000), clf_row="paper")
    else:
        env = shields.Shield(marine_env.parallel_env(n_agents=n, scenario="random",
                                                     max_time=100.0), **RL_SHIELD)
    obs, _ = env.reset(seed=0)
    policy = agents.RandomPolicy(0)
    for _ in range(20):
        obs, *_ = env.step(policy.predict(obs, env))
    return env, np.ascontiguousarray(env.unwrapped.x_hat)


def kernel_args(env, x: np.ndarray) -> dict:
    """Each stage's kernel and its arguments, as ``SafetyFilter.rows`` passes them."""
    from marine_env import safety
    from marine_env.physics import pack_vessel
    from shields.rows import clf as clf_rows
    from shields.rows import lipschitz, margins, rd2

    core = env.core
    m, c, spec, lay = core.model, core.config, core.spec, core.layout
    vp, poi = pack_vessel(m.vessel), np.ascontiguousarray(spec.poi)
    geometry = (float(spec.safety_distance), float(spec.fov_radius),
                float(spec.fov_half_angle), float(spec.keep_off))
    terms = rd2.barrier_terms(x, spec, lay, m.vessel, m.gamma, core.gain, c.sigma)
    _, radius = safety.upper_bound_and_radius(x, m.eps, spec, lay)
    level = lipschitz.reach_level(x, m.eps, m.dt, m.vessel, core.domain)
    agent_cell = core.bounds.speed_cell(level, clamp=True)
    cell = np.maximum(agent_cell[lay.agent_a], agent_cell[lay.agent_b])
    _, grad = safety.clf_geometry(x, spec)
    clf = rd2.clf_terms(x, spec, m.vessel, m.gamma)
    g1, g2 = c.fxt_exponents
    return {
        "barrier_terms": (rd2._barrier_terms_kernel, (
            x, lay.kind, lay.agent_a, lay.agent_b, poi, *geometry, float(spec.view_decel),
            float(spec.view_munk), float(m.gamma), float(core.gain), float(c.sigma), vp,
            float(spec.pair_lead), bool(spec.uniform_current))),
        "upper_bound_and_radius": (safety._upper_bound_kernel, (
            x, lay.kind, lay.agent_a, lay.agent_b, poi, *geometry, float(m.eps),
            float(spec.pair_lead))),
        "reach_level": (lipschitz._reach_kernel, (
            x, float(m.eps), float(m.dt), vp, m.vessel.tau_max, core.domain.speed_bounds, 1.5)),
        "row_margins": (margins.row_margins, (
            terms.h_bar, terms.lf_h_bar, terms.push_h_bar, terms.grad_norm, lay.kind, radius,
            cell, core.bounds.tables, core.bounds.finite_bins, core.bounds.bin_width, m.eps,
            m.dt, c.margin == "full", c.sampled_data)),
        "local_view_margins": (margins.local_view_margins, (
            x, lay.kind, lay.agent_a, poi, float(spec.fov_half_angle), float(m.gamma),
            float(spec.view_decel), float(spec.view_munk), vp,
            np.asarray(m.vessel.tau_max, dtype=np.float64), float(m.dt),
            float(c.lipschitz_safety), float(m.eps), np.zeros(lay.n_barriers),
            np.full(lay.n_barriers, np.inf), np.full(lay.n_barriers, np.inf))),
        "clf_geometry": (safety._clf_kernel, (
            x, spec.goals, spec.c1, spec.c2, spec.goal_blend_radius ** 2)),
        "clf_lie": (rd2._clf_lie, (x, grad, vp, float(m.gamma))),
        "clf_second_order": (rd2._clf_second_order, (
            x, grad, np.ascontiguousarray(spec.goals), float(spec.c1), float(spec.c2),
            float(spec.goal_blend_radius) ** 2, vp)),
        "clf_rows": (clf_rows._clf_rows, (
            clf.v, clf.lf_v, clf.push_v, clf.grad_norm, spec.goal_level, m.eps,
            c.fxt_gain(m.scenario.t_bar), g1, g2)),
        "_speed_edges": np.asarray(core.bounds.speed_edges, dtype=np.float64),
        "_pair": (lay.agent_a, lay.agent_b),
    }


def python_calls(env, x: np.ndarray) -> dict:
    """The stages as ``rows`` calls them from Python (wrappers included)."""
    from marine_env import safety
    from shields.rows import clf as clf_rows
    from shields.rows import lipschitz, rd2

    core = env.core
    m, c, spec, lay = core.model, core.config, core.spec, core.layout
    level = lipschitz.reach_level(x, m.eps, m.dt, m.vessel, core.domain)
    clf = rd2.clf_terms(x, spec, m.vessel, m.gamma)
    g1, g2 = c.fxt_exponents
    a = kernel_args(env, x)
    return {
        "barrier_terms": lambda: rd2.barrier_terms(x, spec, lay, m.vessel, m.gamma, core.gain,
                                                   c.sigma),
        "upper_bound_and_radius": lambda: safety.upper_bound_and_radius(x, m.eps, spec, lay),
        "reach_level": lambda: lipschitz.reach_level(x, m.eps, m.dt, m.vessel, core.domain),
        "speed_cell (numpy)": lambda: np.maximum(*(core.bounds.speed_cell(level, clamp=True)[i]
                                                   for i in (lay.agent_a, lay.agent_b))),
        "row_margins": lambda: a["row_margins"][0](*a["row_margins"][1]),
        "local_view_margins": lambda: a["local_view_margins"][0](*a["local_view_margins"][1]),
        "clf_terms (geometry, lie, second order)": lambda: rd2.clf_terms(x, spec, m.vessel,
                                                                         m.gamma),
        "fixed_time_clf_rows": lambda: clf_rows.fixed_time_clf_rows(
            clf, spec.goal_level, m.eps, c.fxt_gain(m.scenario.t_bar), g1, g2, c.clf_row_for(m.eps),
            c.clf_horizon or m.dt, m.action_scale, m.vessel.input_gain, c.clf_grid),
        "rows() as a whole": lambda: core.rows(x, lay),
    }


def compiled_only(kernel, args, count: int, repeat: int) -> float:
    """us per call of ``kernel(*args)`` from inside a compiled loop (no dispatch, no boxing)."""
    @njit
    def loop(times, *a):
        done = 0
        for _ in range(times):
            kernel(*a)
            done += 1
        return done

    loop(1, *args)
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        loop(count, *args)
        best = min(best, (time.perf_counter() - start) / count)
    return best * 1e6


def fused_prototype(a: dict):
    """One compiled function calling every stage's kernel in turn (the paper's CLF row): the
    stage as one dispatch, its outputs returned as one tuple."""
    bt, ub, rk, rm = (a[k] for k in ("barrier_terms", "upper_bound_and_radius", "reach_level",
                                     "row_margins"))
    cg, cl, cr = (a[k] for k in ("clf_geometry", "clf_lie", "clf_rows"))
    kernels = (bt[0], ub[0], rk[0], rm[0], cg[0], cl[0], cr[0])
    edges, (agent_a, agent_b) = a["_speed_edges"], a["_pair"]
    last = edges.shape[0] - 1
    k_bt, k_ub, k_rk, k_rm, k_cg, k_cl, k_cr = kernels

    @njit
    def fused(bt_args, ub_args, rk_args, rm_args, cg_args, cl_tail, cr_tail):
        h, h_bar, grad_bar, lf, lg, push, norm = k_bt(*bt_args)
        h_hat, radius = k_ub(*ub_args)
        level = k_rk(*rk_args)
        agent_cell = np.minimum(np.searchsorted(edges, level), last)
        cell = np.maximum(agent_cell[agent_a], agent_cell[agent_b])
        margins = k_rm(h_bar, lf, push, norm, rm_args[0], radius, cell, *rm_args[1:])
        v, grad = k_cg(*cg_args)
        lf_v, lg_v, push_v, norm_v = k_cl(cg_args[0], grad, *cl_tail)
        clf_rhs, v_hat = k_cr(v, lf_v, push_v, norm_v, *cr_tail)
        return (h, h_bar, grad_bar, lf, lg, push, norm, h_hat, radius, level, margins[0],
                margins[1], margins[2], margins[3], margins[4], v, grad, lg_v, clf_rhs, v_hat)

    args = (bt[1], ub[1], rk[1], (rm[1][4], *rm[1][7:]), cg[1], cl[1][2:], cr[1][4:])
    fused(*args)
    return lambda: fused(*args)


def measure(setting: str, n: int, repeat: int, number: int) -> list[dict]:
    env, x = shield_at(setting, n)
    a = kernel_args(env, x)
    calls = python_calls(env, x)

    def best(fn) -> float:
        fn()
        return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6

    out = []
    for name, fn in calls.items():
        key = name.split(" ")[0]
        compiled = None
        if key in a and not key.startswith("_"):
            compiled = compiled_only(*a[key], number, repeat)
        elif key == "clf_terms":
            compiled = sum(compiled_only(*a[k], number, repeat)
                           for k in ("clf_geometry", "clf_lie", "clf_second_order"))
        elif key == "fixed_time_clf_rows":
            compiled = compiled_only(*a["clf_rows"], number, repeat)
        out.append({"stage": name, "python_us": best(fn), "compiled_us": compiled})
    work = sum(compiled_only(*a[k], number, repeat) for k in (
        "barrier_terms", "upper_bound_and_radius", "reach_level", "row_margins",
        "clf_geometry", "clf_lie", "clf_rows"))  # (the prototype predates local_view_margins)
    out.append({"stage": "fused prototype (one dispatch)", "python_us": best(fused_prototype(a)),
                "compiled_us": work})
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench_rows"))
    p.add_argument("--n-agents", type=int, default=4)
    p.add_argument("--settings", nargs="+", choices=("clf", "rl"), default=["clf", "rl"])
    p.add_argument("--repeat", type=int, default=7, help="timeit repeats (best taken)")
    p.add_argument("--number", type=int, default=3000, help="calls per timeit repeat")
    args = p.parse_args(argv)
    if min(args.n_agents, args.repeat, args.number) < 1:
        p.error("--n-agents, --repeat and --number must be >= 1")
    results = {s: measure(s, args.n_agents, args.repeat, args.number) for s in args.settings}
    for setting, rows in results.items():
        print(f"\n{setting}, N = {args.n_agents}: us per call (best of {args.repeat})")
        print(f"{'stage':42s} {'python':>8s} {'compiled':>9s} {'overhead':>9s}")
        for r in rows:
            c = r["compiled_us"]
            print(f"{r['stage']:42s} {r['python_us']:8.2f} "
                  + ("        -         -" if c is None else
                     f"{c:9.2f} {r['python_us'] - c:9.2f}"))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "bench_rows.json"
    path.write_text(json.dumps(json_safe({"results": results, "args": {
        k: str(v) for k, v in vars(args).items()}, "machine": machine(),
        "versions": versions("numba")}), indent=2))
    print(f"\nwrote:\n  {path}")
    return results


if __name__ == "__main__":
    main()
