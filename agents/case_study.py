"""The paper's case study: its three cases (``nominal``, ``see``: estimation error, ``see_ad``:
estimation error and a time-varying current), one recorded episode of the shield on scenario
"paper" (:func:`run_case`: per-step arrays and the shield's reports), and its summary
(:func:`summarize`; safety read from the env's true-state info, every sub-step)."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

import marine_env
from agents import ZeroPolicy, metrics
from shields import Shield

CASES = {
    "nominal": {},
    "see": {"eps": 0.5, "noise": "uniform"},
    "see_ad": {"eps": 0.5, "noise": "uniform", "gamma": 0.5, "current": "time_varying"},
}
LABELS = {"nominal": "nominal", "see": "SEE", "see_ad": "SEE + AD"}


def run_case(env_kwargs: dict, seed: int = 0, max_time: float | None = None,
             shield_options: dict | None = None, progress: bool = True, policy=None) -> dict:
    """One episode of the pure-QP controller (``policy=None``: the zero proposal; else
    ``policy(env) -> Policy``, e.g. ``ApproachPlanner.for_env``); returns per-step arrays and the
    shield reports."""
    env = Shield(marine_env.parallel_env(scenario="paper", max_time=max_time, **env_kwargs),
                 **(shield_options or {}))
    observations, _ = env.reset(seed=seed)
    base = env.unwrapped
    policy = ZeroPolicy() if policy is None else policy(env)
    record = {key: [] for key in ("t", "V", "h_max", "h_ij", "h_R", "h_phi", "nearest", "tau",
                                  "delta_clf", "status", "fallback", "fallback_agents",
                                  "certified", "solve_time", "solver_time")}
    states = [base.state().reshape(-1, 6)]
    reach: dict[str, float | None] = {a: None for a in base.possible_agents}
    steps = int(round(base.max_time / base.dt))
    for _ in tqdm(range(steps), desc="  steps", leave=False, disable=not progress):
        observations, _, _, _, infos = env.step(policy.predict(observations, env))
        states.append(base.state().reshape(-1, 6))
        rows = [infos[a] for a in base.possible_agents]
        record["t"].append(rows[0]["t"])
        record["V"].append([i["V"] for i in rows])
        record["h_max"].append([i["h_max"] for i in rows])
        record["h_ij"].append([i["h_ij_max"] for i in rows])
        record["h_R"].append([i["h_R"] for i in rows])
        record["h_phi"].append([i["h_phi"] for i in rows])
        record["nearest"].append([i["nearest_distance"] for i in rows])
        record["tau"].append([i["shield"]["applied"] * base.action_scale for i in rows])
        record["delta_clf"].append([i["shield"]["delta"]["clf"] for i in rows])
        record["certified"].append([i["shield"]["certified"] for i in rows])
        shield = rows[0]["shield"]
        record["status"].append(shield["status"])
        record["fallback"].append(any(i["shield"]["fallback"] for i in rows))
        record["fallback_agents"].append([i["shield"]["fallback"] for i in rows])
        record["solve_time"].append(env.last_report.solve_time)
        record["solver_time"].append(env.last_report.solver_time)
        for a, info in zip(base.possible_agents, rows):
            if info["goal_reached"] and reach[a] is None:
                reach[a] = info["goal_time"]
        if not env.agents:
            break
    out = {k: np.asarray(v) for k, v in record.items() if k != "status"}
    out["status"] = record["status"]
    out["states"] = np.asarray(states)
    out["reach"] = reach
    out["env"] = base
    out["shield"] = env.core.resolved.as_dict()  # the options in force
    return out


def summarize(run: dict) -> dict:
    """The summary.json entry of one case."""
    env = run["env"]
    tau_max = env.action_scale
    tau = np.abs(run["tau"])
    d1 = run["delta_clf"]
    failures = int(sum(s != "solved" for s in run["status"]))
    solve = np.asarray(run["solve_time"]) * 1e6
    final_v = run["V"][-1]
    return {
        "t_bar": env.t_bar,
        "goal_reach_time": run["reach"],
        "all_reached_by_t_bar": all(t is not None and t <= env.t_bar
                                    for t in run["reach"].values()),
        "final_V": final_v.tolist(),
        "goal_level": env.scenario.goal_level,
        "max_true_barrier": float(run["h_max"].max()),
        "max_true_barrier_by_kind": {"h_ij": float(run["h_ij"].max()),
                                     "h_R": float(run["h_R"].max()),
                                     "h_phi": float(run["h_phi"].max())},
        "min_distance": float(run["nearest"].min()),
        "max_abs_tau": {"tau_u": float(tau[..., 0].max()), "tau_r": float(tau[..., 1].max())},
        "tau_bounds": {"tau_u": float(tau_max[0]), "tau_r": float(tau_max[1])},
        "inputs_within_bounds": bool(np.all(tau <= tau_max * (1 + 1e-9))),
        "gamma": env.gamma, "eps": env.eps,
        "max_delta_1": float(np.nanmax(d1)) if np.isfinite(d1).any() else None,  # no CLF rows
        "fraction_delta_1_positive": float(np.mean(d1 > 0)),
        "qp_failures": failures,
        "fallbacks": int(np.sum(run["fallback"])),
        "fraction_certified": float(np.mean(run["certified"])),
        "solve_time_us": {"p50": float(np.percentile(solve, 50)),
                          "p99": float(np.percentile(solve, 99))},
        "steps": int(len(run["t"])),
        "shield": run["shield"],
        # goal semantics and chatter (agents.metrics): first entry by T_bar, time in set after
        **{key: value for key, value in metrics.episode_summary(
            run["V"], run["t"], run["tau"] / tau_max, run["h_max"], env.scenario.goal_level,
            env.t_bar).items() if key in ("entry_time", "reached", "time_in_set", "chatter")},
    }
