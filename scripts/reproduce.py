"""The paper's case study as a study: its three cases over seeds, and a gamma x eps grid.

    python -m scripts.reproduce --out results/reproduce            # cases + grid, both CLF rows
    python -m scripts.reproduce --quick --out results/smoke         # a smoke test (seconds)

The pure-QP controller (``agents.case_study.run_case``: scenario "paper", the shield with a zero
proposal) for each CLF row (``ShieldConfig.goal.row``): the cases ``nominal``, ``see`` (eps = 0.5
uniform) and ``see_ad`` (eps = gamma = 0.5, time-varying current) over ``--episodes`` seeds, and the
grid of gamma x eps (uniform estimation error) for each current model. Per setting
(``agents.metrics``): seeds with all four agents in the goal set by T_bar, agents in (mean +-
std over seeds), entry time, time in the set after entry, worst true h, chatter, fallbacks; per
current, eps and CLF row the frontier (largest gamma up to which >= 80 % of the seeds had all
agents in), and where the agents that missed stand at T_bar (``agents.metrics.miss_geometry``:
how many within 1 m of the goal with the goal off the bow). ``--shield-option NAME=VALUE`` sets any
``ShieldConfig`` option for every episode. Writes ``study.json``, ``cases.csv``, ``grid.csv``
and one heat-map PNG per current model and metric (CLF rows side by side), and prints the
files.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents import cli_args, metrics
from agents.approach import SHIELD_OPTIONS, ApproachPlanner
from agents.case_study import CASES, LABELS, run_case
from marine_env import compile_notice
from shields.config import CLF_ROWS, ShieldConfig, parse_options

GAMMAS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
EPSS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
CURRENTS = ("time_varying", "constant")
HEATMAPS = {"all_reached": "seeds with all agents in by $\\bar T$",
            "fraction_reached": "agents in by $\\bar T$ (mean)",
            "entry_time": "entry time (s, mean)", "time_in_set": "time in set after entry",
            "worst_h": "worst true $h$", "chatter": "chatter (agent-steps)",
            "chatter_without_fallback": "chatter away from fallback steps",
            "fallback_fraction": "agent-steps with a fallback"}


def episode(env_kwargs: dict, seed: int, clf_row: str, shield_options: dict,
            max_time: float | None, policy: str = "zero") -> dict:
    """One episode's summary (``agents.metrics.episode_summary``) with the proposal
    ``policy`` (:data:`PROPOSALS`)."""
    run = run_case(env_kwargs, seed=seed, max_time=max_time, progress=False,
                   shield_options={**shield_options, "goal.row": clf_row},
                   policy=PROPOSALS[policy])
    env = run["env"]
    summary = metrics.episode_summary(run["V"], run["t"], run["tau"] / env.action_scale,
                                      run["h_max"], env.scenario.goal_level, env.t_bar,
                                      run["fallback_agents"])
    at_t_bar = min(int(round(env.t_bar / env.dt)), len(run["states"]) - 1)  # states[0]: reset
    summary["misses"] = metrics.miss_geometry(run["states"][at_t_bar], env.scenario.goals,
                                              env.scenario.poi, summary["reached"])
    return summary


#: The proposal in front of the shield: none (the paper's pure QP) or the approach planner.
PROPOSALS = {"zero": None, "approach": ApproachPlanner.for_env}


def grid_setting(current: str, gamma: float, eps: float) -> dict:
    return {"current": current if gamma > 0 else "none", "gamma": gamma, "eps": eps,
            "noise": "uniform" if eps > 0 else "none"}


def variants(rows: list[str], horizons: list[float] | None) -> dict[str, tuple[str, dict]]:
    """Label -> (CLF row, shield options): each row, the sampled one at each horizon."""
    out = {}
    for row in rows:
        if row == "sampled" and horizons:
            out.update({f"sampled H={h:g}": (row, {"goal.horizon": h}) for h in horizons})
        else:
            out[row] = (row, {})
    return out


def study_shield_options(args) -> dict:
    """The shield options of every episode: the planner's own (``SHIELD_OPTIONS``) under
    ``--policy approach``, then ``--shield-option``."""
    return {**(SHIELD_OPTIONS if args.policy == "approach" else {}), **args.shield_options}


def seeds(args) -> list[int]:
    """The study's seeds: ``--episodes`` of them from ``--seed``."""
    return list(range(args.seed, args.seed + args.episodes))


def run_study(args) -> dict:
    labels = variants(args.clf_row, args.horizon)
    shield_options = study_shield_options(args)
    if args.policy == "approach" and not shield_options.get("clf", True):
        labels = {"approach": ("paper", {})}  # no CLF rows: one variant
    jobs = []  # (table, key, env_kwargs)
    if not args.no_cases:
        jobs += [("cases", (label, case), CASES[case]) for label in labels
                 for case in args.case]
    if not args.no_grid:
        jobs += [("grid", (label, cur, g, e), grid_setting(cur, g, e)) for label in labels
                 for cur in args.current for g in args.gamma for e in args.eps]
    results = {"cases": {}, "grid": {}}
    bar = tqdm(total=len(jobs) * args.episodes, desc="episodes", disable=args.no_progress)
    for table, key, env_kwargs in jobs:
        row, options = labels[key[0]]
        options = {**shield_options, **options}
        summaries = []
        for seed in seeds(args):
            summaries.append(episode(env_kwargs, seed, row, options, args.max_time,
                                     args.policy))
            bar.update()
        results[table][key] = {"aggregate": metrics.aggregate(summaries),
                               "episodes": summaries, "env": env_kwargs}
    bar.close()
    return results


def frontiers(grid: dict, threshold: float = 0.8) -> list[dict]:
    """Per (CLF row, current, eps): the largest gamma meeting ``threshold`` (``metrics``)."""
    out = []
    for row, cur, eps in sorted({(k[0], k[1], k[3]) for k in grid}):
        cells = {k[2]: v["aggregate"] for k, v in grid.items() if (k[0], k[1], k[3]) ==
                 (row, cur, eps)}
        out.append({"clf_row": row, "current": cur, "eps": eps,
                    "frontier_gamma": metrics.frontier(cells, threshold)})
    return out


def _flat(aggregate: dict) -> dict:
    out = {}
    for name, value in aggregate.items():
        if isinstance(value, dict):
            out.update({f"{name}_{k}": v for k, v in value.items()})
        else:
            out[name] = value
    return out


def _misses(a: dict) -> str:
    return (f"missed {a['misses']} agents ({a['near']} within {metrics.NEAR_GOAL:g} m, "
            f"{a['near_off_bow']} of them with the goal >= {metrics.OFF_BOW:g} rad off the bow)")


def write_csv(path: Path, rows: list[dict]) -> Path:
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def _table(grid: dict, row: str, cur: str, gammas: list, epss: list, metric: str) -> np.ndarray:
    """gamma x eps table of ``metric`` (its mean over seeds) for one CLF row and current."""
    table = np.full((len(gammas), len(epss)), np.nan)
    for i, g in enumerate(gammas):
        for j, e in enumerate(epss):
            value = grid.get((row, cur, g, e), {}).get("aggregate", {}).get(metric)
            value = value["mean"] if isinstance(value, dict) else value
            table[i, j] = np.nan if value is None else value
    return table


def heatmaps(grid: dict, out: Path) -> list[Path]:
    """One PNG per current model and metric: gamma x eps, one panel per CLF row, one colour
    scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    rows = list(dict.fromkeys(k[0] for k in grid))
    for cur in sorted({k[1] for k in grid}):
        gammas = sorted({k[2] for k in grid if k[1] == cur})
        epss = sorted({k[3] for k in grid if k[1] == cur})
        for metric, title in HEATMAPS.items():
            fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows) + 0.8, 3.6),
                                     squeeze=False)
            tables = [_table(grid, row, cur, gammas, epss, metric) for row in rows]
            finite = np.concatenate([t[np.isfinite(t)] for t in tables] + [np.zeros(0)])
            scale = ({"vmin": finite.min(), "vmax": finite.max()} if finite.size else {})
            for ax, row, table in zip(axes[0], rows, tables):  # one colour scale for all rows
                image = ax.imshow(table, origin="lower", aspect="auto", cmap="viridis", **scale)
                for (i, j), value in np.ndenumerate(table):
                    light = np.isfinite(value) and image.norm(value) > 0.6
                    ax.text(j, i, "-" if np.isnan(value) else f"{value:.2g}", ha="center",
                            va="center", color="k" if light else "w", fontsize=8)
                ax.set_xticks(range(len(epss)), [f"{e:g}" for e in epss])
                ax.set_yticks(range(len(gammas)), [f"{g:g}" for g in gammas])
                ax.set_xlabel("$\\epsilon$ (estimation error)")
                ax.set_ylabel("$\\gamma$ (current bound, m/s)")
                ax.set_title(f"CLF row: {row}", fontsize=10)
                fig.colorbar(image, ax=ax, fraction=0.046)
            fig.suptitle(f"{title} — current {cur}", fontsize=10)
            fig.tight_layout()
            path = out / f"grid_{cur}_{metric}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(path)
    return files


def main(argv: list[str] | None = None) -> dict:
    parser = cli_args.parser("reproduce", __doc__)
    cli_args.add(parser, "episodes", 10)
    cli_args.add(parser, "seed", 10000, note="held out")
    cli_args.add(parser, "clf-row", CLF_ROWS, many=True, note="each compared")
    parser.add_argument("--horizon", nargs="+", type=float, default=None,
                        help="run the sampled row at each ShieldConfig.goal.horizon, s (one or "
                             "more) (default: its default horizon only)")
    cli_args.add(parser, "shield-option", [], many=True)
    cli_args.add(parser, "policy", "zero", choices=list(PROPOSALS),
                 note="zero: the paper's pure QP; approach: the approach planner "
                      "(agents.approach; its shield, SHIELD_OPTIONS, unless --shield-option "
                      "sets them: without CLF rows, one variant labelled 'approach')")
    cli_args.add(parser, "case", CASES, many=True)
    cli_args.add(parser, "gamma", GAMMAS, many=True, note="the grid's rows")
    cli_args.add(parser, "eps", EPSS, many=True, note="the grid's columns (uniform noise)")
    cli_args.add(parser, "current", CURRENTS, many=True, note="a grid each")
    cli_args.add(parser, "max-time", help="episode length, s (default: T_bar + 10)")
    parser.add_argument("--no-cases", action="store_true", help="skip the three cases")
    parser.add_argument("--no-grid", action="store_true", help="skip the gamma x eps grid")
    cli_args.add(parser, "quick",
                 help="smoke test: 2 episodes, 4 s long, a 2 x 2 grid, one current")
    args = parser.parse_args(argv)
    compile_notice()  # the first run compiles the numba kernels: say so
    if args.quick:
        args.episodes, args.max_time = 2, 4.0
        args.gamma, args.eps, args.current = [0.0, 0.5], [0.0, 0.5], ["time_varying"]
    if args.episodes < 1:
        parser.error(f"--episodes={args.episodes}: expected at least 1")
    try:
        args.shield_options = parse_options(args.shield_option)
    except ValueError as error:
        parser.error(str(error))
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    results = run_study(args)
    study = {
        "seeds": seeds(args),
        "max_time": args.max_time, "horizons": args.horizon, "policy": args.policy,
        "shield_options": ShieldConfig.from_options(study_shield_options(args)).as_options(),
        "cases": [{"clf_row": k[0], "case": k[1], "label": LABELS[k[1]], **v}
                  for k, v in results["cases"].items()],
        "grid": [{"clf_row": k[0], "current": k[1], "gamma": k[2], "eps": k[3], **v}
                 for k, v in results["grid"].items()],
        "frontier": frontiers(results["grid"]) if results["grid"] else [],
    }
    files = [out / "study.json"]
    files[0].write_text(json.dumps(study, indent=1))
    if study["cases"]:
        files.append(write_csv(out / "cases.csv", [
            {"clf_row": c["clf_row"], "case": c["case"], **_flat(c["aggregate"])}
            for c in study["cases"]]))
        for c in study["cases"]:
            a = c["aggregate"]
            print(f"{c['clf_row']:14s} {c['case']:8s} all in by T_bar {a['all_reached']:.0%} of "
                  f"{a['seeds']} seeds, agents in {a['fraction_reached']['mean']:.2f} +- "
                  f"{a['fraction_reached']['std']:.2f}, chatter {a['chatter']['mean']:.3f}, "
                  f"worst h {a['worst_h']:+.3f}, {_misses(a)}")
    if study["grid"]:
        files.append(write_csv(out / "grid.csv", [
            {"clf_row": g["clf_row"], "current": g["current"], "gamma": g["gamma"],
             "eps": g["eps"], **_flat(g["aggregate"])} for g in study["grid"]]))
        files += heatmaps(results["grid"], out)
        for g in study["grid"]:
            a = g["aggregate"]
            print(f"{g['clf_row']:14s} {g['current']:12s} gamma={g['gamma']:g} eps={g['eps']:g}: "
                  f"all in {a['all_reached']:.0%}, agents in {a['fraction_reached']['mean']:.2f}, "
                  f"chatter {a['chatter']['mean']:.3f}, {_misses(a)}")
        for f in study["frontier"]:
            print(f"frontier {f['clf_row']:14s} {f['current']:12s} eps={f['eps']:g}: "
                  f"gamma <= {f['frontier_gamma']}")
    print("wrote:")
    for path in files:
        print(f"  {path}")
    return study


if __name__ == "__main__":
    main()
