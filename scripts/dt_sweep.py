"""Worst true barrier value against the control period dt, with and without the shield's
sampled-data margin.

    python -m scripts.dt_sweep --out results/dt_sweep

Runs, for each dt, the paper scenario under the pure QP and the head-on scenario under the nominal
go-to-goal proposal (which drives the two vehicles at each other), and records the largest true
value of every barrier over all integration sub-steps (sub-steps of at most 25 ms).
"""

from __future__ import annotations

import json
import math

import numpy as np
from tqdm import tqdm

import marine_env
from agents import NominalPolicy, ZeroPolicy, cli_args
from agents.text_table import shares_text
from shields import Shield
from shields.report import SAFETY_STATUSES

SETTINGS = (("paper", ZeroPolicy), ("head_on", NominalPolicy))


def worst_barriers(scenario: str, policy, dt: float, sampled_data: bool, seed: int = 0,
                   max_time: float | None = None) -> dict:
    """Largest true h (overall and per kind), fallbacks and certified fraction of one episode."""
    n = 4 if scenario == "paper" else 2
    env = Shield(marine_env.parallel_env(scenario=scenario, n_agents=n, dt=dt,
                                         substeps=max(1, math.ceil(dt / 0.025 - 1e-9)),
                                         max_time=max_time), sampled_data=sampled_data)
    observations, _ = env.reset(seed=seed)
    worst = {"h_max": -np.inf, "h_ij": -np.inf, "h_R": -np.inf, "h_phi": -np.inf}
    fallbacks, certified, steps = 0, 0, 0
    safety = dict.fromkeys(SAFETY_STATUSES, 0)
    while env.agents:
        observations, _, _, _, infos = env.step(policy.predict(observations, env))
        steps += 1
        for info in infos.values():
            worst["h_max"] = max(worst["h_max"], info["h_max"])
            worst["h_ij"] = max(worst["h_ij"], info["h_ij_max"])
            worst["h_R"] = max(worst["h_R"], info["h_R"])
            worst["h_phi"] = max(worst["h_phi"], info["h_phi"])
            certified += info["shield"]["certified"]
            fallbacks += info["shield"]["fallback"]
            safety[info["shield"]["safety"]] += 1
    return {**worst, "fallbacks": fallbacks, "certified_fraction": certified / (steps * n),
            "safety_shares": {k: v / (steps * n) for k, v in safety.items()}, "steps": steps}


def main(argv: list[str] | None = None) -> dict:
    parser = cli_args.parser("dt_sweep", __doc__)
    parser.add_argument("--dt", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.4],
                        help="control periods dt, s, sub-steps of at most 25 ms each (one or "
                             "more)")
    cli_args.add(parser, "seed", 0, help="the seed of every episode")
    cli_args.add(parser, "max-time", help="episode length, s (default: T_bar + 10)")
    args = parser.parse_args(argv)
    marine_env.compile_notice()  # the first run compiles the numba kernels: say so
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    results = []
    jobs = [(dt, margin, name, policy) for dt in args.dt for margin in (True, False)
            for name, policy in SETTINGS]
    for dt, margin, name, policy in tqdm(jobs, desc="dt sweep", disable=args.no_progress):
        row = worst_barriers(name, policy(), dt, margin, args.seed, args.max_time)
        results.append({"dt": dt, "sampled_data_margin": margin, "scenario": name, **row})
    lines = ["| dt (s) | margin | scenario | worst h_ij | worst h_R | worst h_phi | fallbacks "
             "| certified | safety % (certified/robust/recovering/relaxed/braking) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['dt']:g} | {'on' if r['sampled_data_margin'] else 'off'} | "
                     f"{r['scenario']} | {r['h_ij']:+.3f} | {r['h_R']:+.1f} | {r['h_phi']:+.3f} | "
                     f"{r['fallbacks']} | {r['certified_fraction']:.2f} | "
                     + shares_text(r["safety_shares"]) + " |")
    table = "\n".join(lines)
    print(table)
    json_path, md_path = out / "dt_sweep.json", out / "dt_sweep.md"
    json_path.write_text(json.dumps(results, indent=2))
    md_path.write_text(table + "\n")
    print(f"wrote:\n  {json_path}\n  {md_path}")
    return {"results": results, "table": table}


if __name__ == "__main__":
    main()
