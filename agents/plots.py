"""Figures of training runs (``train.json`` of :func:`agents.rl.training.train`): learning curves
and goal reach against cumulative true-state violations."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _eval_curve(run_dir: Path, decision_interval: int):
    """Held-out reach (EvalCallback's ``evaluations.npz``) against simulated agent-steps."""
    path = Path(run_dir) / "eval" / "evaluations.npz"
    if not path.exists():
        return None
    data = np.load(path)
    if "successes" not in data or data["successes"].size == 0:
        return None
    return data["timesteps"] * decision_interval, data["successes"].mean(axis=1)


def _finish(plt, fig, axes, path) -> Path:
    """Grid and legend on every axis, then write ``path`` and close the figure."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def learning_curves(runs: dict[str, dict], path, run_dirs: dict[str, Path] | None = None,
                    ) -> Path:
    """Per run: training reach per rollout, held-out reach (if evaluated), env return,
    intervention, all against the CPU-seconds of training (process time; simulated
    agent-steps for runs recorded without it)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    per_cpu = all("cpu_s" in h for run in runs.values() for h in run["history"])
    key = "cpu_s" if per_cpu else "sim_agent_steps"
    for name, run in runs.items():
        hist = [h for h in run["history"] if h["reach"] is not None]
        if not hist:
            continue
        x = np.array([h[key] for h in hist])
        (line,) = axes[0].plot(x, [h["reach"] for h in hist], alpha=0.5, label=f"{name} (train)")
        interval = run["config"]["decision_interval"]
        curve = _eval_curve(run_dirs[name], interval) if run_dirs and name in run_dirs else None
        if curve is not None:
            steps, reach = curve
            if per_cpu:  # the evaluation's place on the CPU clock, between rollouts
                steps = np.interp(steps, [h["sim_agent_steps"] for h in run["history"]],
                                  [h["cpu_s"] for h in run["history"]])
            axes[0].plot(steps, reach, "o-", color=line.get_color(), label=f"{name} (held-out)")
        axes[1].plot(x, [h["env_return"] for h in hist], color=line.get_color(), label=name)
        axes[2].plot(x, [h["intervention_mean"] for h in hist], color=line.get_color(),
                     label=name)
    xlabel = "training CPU-seconds (process time)" if per_cpu else "simulated agent-steps"
    axes[0].set(title="goal reach within T_bar", xlabel=xlabel, ylim=(-0.02, 1.02))
    axes[1].set(title="env return per agent (unshaped)", xlabel=xlabel)
    axes[2].set(title="shield intervention |a_applied - a_proposed|", xlabel=xlabel)
    return _finish(plt, fig, axes, path)


def reach_vs_violations(runs: dict[str, dict], path) -> Path:
    """Training reach (per rollout) against the cumulative agent-steps with a true violation."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for name, run in runs.items():
        hist = [h for h in run["history"] if h["reach"] is not None]
        if hist:
            ax.plot([h["cum_unsafe_agent_steps"] for h in hist], [h["reach"] for h in hist],
                    ".-", label=f"{name} (total {run['cum_unsafe_agent_steps']})")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set(xlabel="cumulative training agent-steps with true h_max > 0",
           ylabel="training goal reach", title="reach against violations during training",
           ylim=(-0.02, 1.02))
    return _finish(plt, fig, [ax], path)


def eval_reach_vs_violations(rows: list[dict], path) -> Path:
    """Held-out reach against violating agent-steps, one point per (policy, mode) row of
    ``scripts.evaluate`` (``label``, ``summary``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for row in rows:
        s = row["summary"]
        ax.scatter(s["unsafe_agent_steps"], s["reach"], s=60, label=f"{row['label']} "
                   f"(all in {s['all_in']:.0%})")
    # counts: 0, 1, 10, ... as integers (no offset or powers), 0 just inside the left edge
    from matplotlib.ticker import FuncFormatter

    most = max(row["summary"]["unsafe_agent_steps"] for row in rows)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(-0.5, max(10.0, 3.0 * most))
    ax.xaxis.set_major_formatter(FuncFormatter(
        lambda value, _: f"{value:,.0f}" if value >= 0 and float(value).is_integer() else ""))
    ax.set(xlabel="held-out agent-steps with true h_max > 0", ylabel="goal reach within T_bar",
           title=f"held-out ({rows[0]['summary']['episodes']} scenarios)", ylim=(-0.02, 1.02))
    return _finish(plt, fig, [ax], path)
