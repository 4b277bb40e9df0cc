"""The pure-QP baseline: the paper's case study in its three cases, with the paper's figures.

    python -m scripts.baseline --out results/baseline

Cases (scenario "paper", the shield with a zero proposal, i.e. the paper's min-norm QP, on the
paper's pair barrier ``h_ij`` by default, ``--pair-lead``):
``nominal`` (gamma = eps = 0), ``see`` (estimation error eps = 0.5, uniform), ``see_ad`` (eps =
gamma = 0.5, time-varying current; ``--gamma`` sets its bound). ``--policy approach`` puts
the approach planner (``agents.approach``) in front of the shield's barrier rows instead
(``agents.approach.SHIELD_OPTIONS``: no CLF rows, cheap slack gains). Writes paths.png, V_M.png,
h_M.png, tau_u.png, tau_r.png and summary.json; safety is read from the env's true-state info
(every sub-step).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents import cli_args, metrics
from agents.approach import SHIELD_OPTIONS, ApproachPlanner
from agents.case_study import CASES, LABELS, run_case, summarize
from marine_env import compile_notice

STYLES = {"nominal": "-", "see": "--", "see_ad": ":"}


def plot(runs: dict, out: Path) -> list[Path]:
    """The paper's figures: paths, V_M, h_M, tau_u, tau_r."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    first = next(iter(runs.values()))
    scenario, tau_max = first["env"].scenario, first["env"].action_scale
    colors = plt.cm.tab10(np.arange(scenario.n_agents))

    fig, ax = plt.subplots(figsize=(10, 7.5))
    for name, run in runs.items():
        for i in range(scenario.n_agents):
            ax.plot(run["states"][:, i, 0], run["states"][:, i, 1], STYLES[name],
                    color=colors[i], lw=1.4)
    radius = np.sqrt(2 * scenario.goal_level)
    for i in range(scenario.n_agents):
        ax.add_patch(plt.Circle(scenario.goals[i], radius, color=colors[i], alpha=0.45))
        ax.plot(*scenario.poi[i], "s", color=colors[i], ms=9, mec="k")
        ax.annotate(f"POI {i}", scenario.poi[i], textcoords="offset points", xytext=(6, 6),
                    fontsize=8)
        ax.plot(*scenario.initial_states[i, :2], "o", color=colors[i], ms=6, mec="k")
    handles = [plt.Line2D([], [], color=colors[i], lw=2, label=f"agent {i}")
               for i in range(scenario.n_agents)]
    handles += [plt.Line2D([], [], color="k", ls=STYLES[name], label=LABELS[name])
                for name in runs]
    handles += [plt.Line2D([], [], ls="", marker="o", color="grey", mec="k", label="start"),
                plt.Line2D([], [], ls="", marker="o", color="grey", alpha=0.45, ms=12,
                           label=f"goal set (V <= {scenario.goal_level:g} at rest)"),
                plt.Line2D([], [], ls="", marker="s", color="grey", mec="k",
                           label="point of interest")]
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Paths")
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    files.append(_save(fig, out / "paths.png"))

    for key, title, ylabel, log in (("V", "$V_M(t) = \\max_i V_i$", "V", True),
                                    ("h_max", "$h_M(t) = \\max(h_{ij}, h_R, h_\\phi)$ (true state)",
                                     "h", False)):
        fig, ax = plt.subplots(figsize=(7, 4))
        for name, run in runs.items():
            ax.plot(run["t"], run[key].max(axis=1), STYLES[name], label=LABELS[name])
        if key == "V":
            ax.axhline(scenario.goal_level, color="k", lw=0.8, label="goal level")
            ax.axvline(scenario.t_bar, color="r", lw=0.8, label="$\\bar T$")
        else:
            ax.axhline(0.0, color="r", lw=0.8)
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend()
        files.append(_save(fig, out / ("V_M.png" if key == "V" else "h_M.png")))

    for j, name, label in ((0, "tau_u", "$\\tau_u$ [N]"), (1, "tau_r", "$\\tau_r$ [N m]")):
        fig, axes = plt.subplots(scenario.n_agents, len(runs), sharex=True, sharey=True,
                                 figsize=(3.6 * len(runs) + 0.6, 1.6 * scenario.n_agents + 0.8),
                                 squeeze=False)
        for col, (case, run) in enumerate(runs.items()):
            chatter = metrics.reversals(run["tau"] / tau_max).mean(axis=0)
            for i in range(scenario.n_agents):
                ax = axes[i, col]
                ax.plot(run["t"], run["tau"][:, i, j], color=colors[i], lw=0.8)
                for bound in (tau_max[j], -tau_max[j]):
                    ax.axhline(bound, color="k", ls="--", lw=0.6)
                ax.text(0.99, 0.96, f"chatter {chatter[i]:.0%}", transform=ax.transAxes,
                        ha="right", va="top", fontsize=7,
                        bbox={"fc": "w", "ec": "none", "alpha": 0.8, "pad": 1})
                if col == 0:
                    ax.set_ylabel(f"agent {i}\n{label}", fontsize=8)
            axes[0, col].set_title(LABELS[case], fontsize=9)
            axes[-1, col].set_xlabel("t [s]")
        fig.suptitle(f"{label} per agent (dashed: bounds)", fontsize=10)
        files.append(_save(fig, out / f"{name}.png"))
    return files


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = cli_args.parser("baseline", __doc__)
    cli_args.add(parser, "seed", 0, help="the seed of every case")
    cli_args.add(parser, "case", CASES, many=True)
    cli_args.add(parser, "max-time", help="episode length, s (default: T_bar + 10)")
    cli_args.add(parser, "policy", "zero", choices=("zero", "approach"),
                 note="zero: the paper's pure QP; approach: the approach planner in front of "
                      "the barrier rows (agents.approach.SHIELD_OPTIONS)")
    cli_args.add(parser, "gamma", 0.5, help="current bound of the SEE + AD case, m/s")
    cli_args.add(parser, "clf-row", "sampled", note="paper: the continuous-time FxT-CLF row")
    parser.add_argument("--pair-lead", type=float, default=0.0,
                        help="ShieldConfig.barrier.pair_lead, m (0: the paper's h_ij, as in its "
                             "case study; -1: the shield's default, bow points at eps <= 0.25)")
    args = parser.parse_args(argv)
    compile_notice()  # the first run compiles the numba kernels: say so
    if not (np.isfinite(args.gamma) and args.gamma > 0):
        parser.error(f"--gamma={args.gamma}: expected a current bound > 0 (m/s)")
    options = {"goal.row": args.clf_row,
               "barrier.pair_lead": None if args.pair_lead < 0 else args.pair_lead}
    policy = None
    if args.policy == "approach":
        options, policy = {**options, **SHIELD_OPTIONS}, ApproachPlanner.for_env
    cases = {**CASES, "see_ad": {**CASES["see_ad"], "gamma": args.gamma}}
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name in tqdm(args.case, desc="cases", disable=args.no_progress):
        runs[name] = run_case(cases[name], seed=args.seed, max_time=args.max_time,
                              shield_options=options, progress=not args.no_progress,
                              policy=policy)
    summary = {name: summarize(run) for name, run in runs.items()}
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(summary, indent=2))
    files = plot(runs, out) + [summary_path]
    for name, entry in summary.items():
        print(f"{name:8s} max true h = {entry['max_true_barrier']:+.3f}  QP failures = "
              f"{entry['qp_failures']}  fallbacks = {entry['fallbacks']}  all reached by T_bar = "
              f"{entry['all_reached_by_t_bar']}  chatter = {entry['chatter']:.3f}  "
              f"reach = {entry['goal_reach_time']}")
    print("wrote:")
    for path in files:
        print(f"  {path}")
    return summary


if __name__ == "__main__":
    main()
