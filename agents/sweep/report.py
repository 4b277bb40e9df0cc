"""A sweep's results (:mod:`agents.sweep.cells`) as one table (CSV, a row per episode), a summary in
Markdown (a row per configuration, pooled over seeds) and plots against N."""

from __future__ import annotations

import csv
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from agents.plots import _finish, _pyplot
from agents.text_table import shares_text
from shields.report import SAFETY_STATUSES

#: The configuration columns (everything a cell fixes but its seeds).
CONFIG = ("policy", "shield", "mode", "scenario", "current", "gamma", "noise", "eps", "n_agents",
          "max_time")
#: Summary columns: name, format.
SUMMARY = (("episodes", "d"), ("violating_episodes", "d"), ("unflagged_violations", "d"),
           ("worst_h", ".3f"), ("reach", ".1%"), ("fallback_rate", ".2%"),
           ("safety", "s"), ("intervention", ".3f"), ("step_ms", ".3f"),
           ("first_violations", "s"))


def table_rows(results: list[dict]) -> list[dict]:
    """Every episode row of the cells' results."""
    return [row for result in results for row in result["rows"]]


def write_table(rows: list[dict], path) -> Path:
    """The rows as one CSV (a shield figure of an unshielded episode is empty)."""
    path = Path(path)
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def _weighted(rows: list[dict], key: str) -> float | None:
    """Mean of a per-agent-step rate over agent-steps (None when no row has it)."""
    pairs = [(r[key], r["agent_steps"]) for r in rows if r[key] is not None]
    if not pairs:
        return None
    return sum(v * w for v, w in pairs) / max(sum(w for _, w in pairs), 1)


def _safety(rows: list[dict]) -> str:
    """The shares of agent-steps per safety status over ``rows`` (``agents.text_table.
    shares_text``), ``-`` when unshielded."""
    return shares_text({k: _weighted(rows, f"safety_{k}") for k in SAFETY_STATUSES}) or "-"


def _counts(values) -> str:
    """``family: count`` of the non-empty values, e.g. first violations by barrier."""
    counts = Counter(v for v in values if v)
    return ", ".join(f"{k}: {n}" for k, n in sorted(counts.items())) or "-"


def aggregate(rows: list[dict], by: tuple = CONFIG) -> list[dict]:
    """One row per value of ``by``: counts over episodes, rates over agent-steps, ``step_ms``
    the process time per env step over all of them."""
    groups = defaultdict(list)
    for row in rows:
        groups[tuple(row[k] for k in by)].append(row)
    return [{**dict(zip(by, key)), "episodes": len(group),
             "violating_episodes": sum(bool(r["violated"]) for r in group),
             "unflagged_violations": sum(r["unflagged_violations"] for r in group),
             "worst_h": max(r["worst_h"] for r in group),
             "first_violations": _counts(r["first_violation"] for r in group),
             "reach": float(np.mean([r["reach"] for r in group])),
             "fallback_rate": _weighted(group, "fallback_rate"),
             "safety": _safety(group),
             "intervention": _weighted(group, "intervention"),
             "step_ms": 1e3 * sum(r["cpu_s"] for r in group)
             / max(sum(r["steps"] for r in group), 1)}
            for key, group in groups.items()]


def _cell_text(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown_table(rows: list[dict], by: tuple = CONFIG) -> str:
    """``aggregate(rows, by)`` as a Markdown table."""
    varying = [k for k in by if len({r[k] for r in rows}) > 1] or list(by[:1])
    lines = ["| " + " | ".join([*varying, *(name for name, _ in SUMMARY)]) + " |",
             "|" + "---|" * (len(varying) + len(SUMMARY))]
    for agg in aggregate(rows, by):
        cells = [str(agg[k]) for k in varying]
        cells += [_cell_text(agg[name], spec) for name, spec in SUMMARY]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_markdown(rows: list[dict], runs: list[dict]) -> str:
    """The summary: how it ran, the fixed parameters, and a row per configuration."""
    fixed = {k: rows[0][k] for k in CONFIG if len({r[k] for r in rows}) == 1}
    lines = ["# Sweep summary", "",
             f"{len(rows)} episodes; true state at every sub-step (`agents.rollout`). Rates are "
             "per agent-step; `step_ms` is process time per env step; `-`: unshielded.", "",
             "Fixed: " + ", ".join(f"{k} = {v}" for k, v in fixed.items()), "",
             "| executor | workers | cells run | episodes run | wall (s) | start-up (s) | "
             "cells' own (s) | overhead (s) | load before, after |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['executor']} | {r['workers']} | {r['cells_run']}/{r['cells']} | "
              f"{r['episodes_run']} | {r['wall_s']:.1f} | {r['startup_s']:.1f} | "
              f"{r['cells_wall_s']:.1f} | {r['overhead_s']:.1f} | "
              f"{r['load_average'][0]:.1f}, {r['load_average'][1]:.1f} |" for r in runs]
    lines += ["", markdown_table(rows), ""]
    return "\n".join(lines)


def plot_against_n(rows: list[dict], path) -> Path:
    """Violating episodes, reach, intervention and step time against N, a line per shield and
    strategy (pooled over the other axes)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    panels = (("violating_episodes", "violating episodes / episodes"), ("reach", "reach by T_bar"),
              ("intervention", "mean intervention |a - a_prop|"),
              ("step_ms", "process time per env step (ms)"))
    aggregated = aggregate(rows, ("shield", "mode", "n_agents"))
    lines = sorted({(a["shield"], a["mode"]) for a in aggregated})
    for ax, (key, label) in zip(axes.flat, panels):
        for shield, mode in lines:
            points = sorted((a["n_agents"], a[key] / a["episodes"] if key == "violating_episodes"
                             else a[key]) for a in aggregated
                            if (a["shield"], a["mode"]) == (shield, mode) and a[key] is not None)
            if points:
                name = shield if mode == "-" else f"{shield} ({mode})"
                ax.plot(*zip(*points), marker="o", label=name)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("N (agents)")
        ax.set_ylabel(label)
    axes.flat[3].set_yscale("log")
    fig.suptitle(f"sweep: {len(rows)} episodes, pooled over policy, current and noise")
    return _finish(plt, fig, axes.flat, path)


def plot_wall_times(runs: list[dict], path) -> Path:
    """Per executor on the same grid: wall time, the cells' own time over the workers (what the
    machine's load changes) and the rest, the executor's overhead."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    x = np.arange(len(runs))
    parts = (("wall time", [r["wall_s"] for r in runs]),
             ("cells' own / workers", [r["cells_wall_s"] / r["workers"] for r in runs]),
             ("overhead", [r["overhead_s"] for r in runs]))
    for k, (label, values) in enumerate(parts):
        ax.bar(x + (k - 1) * 0.27, values, width=0.27, label=label)
    ax.set_xticks(x, [f"{r['executor']} ({r['workers']} CPUs)" for r in runs])
    ax.set_ylabel("s")
    ax.set_title(f"{runs[0]['episodes_run']} episodes in {runs[0]['cells_run']} cells")
    return _finish(plt, fig, [ax], path)


def write_report(results: list[dict], run: dict, out) -> list[Path]:
    """``sweep.csv``, ``summary.md``, ``sweep.png`` and ``sweep.json`` under ``out``; the runs
    (``SweepRun.as_dict``) add up over resumed calls in ``sweep.json``."""
    out = Path(out)
    rows = table_rows(results)
    meta = out / "sweep.json"
    runs = json.loads(meta.read_text())["runs"] if meta.exists() else []
    runs.append(run)
    summary = out / "summary.md"
    summary.write_text(summary_markdown(rows, runs))
    meta.write_text(json.dumps({"runs": runs, "episodes": len(rows)}, indent=1))
    return [write_table(rows, out / "sweep.csv"), summary, plot_against_n(rows, out / "sweep.png"),
            meta]
