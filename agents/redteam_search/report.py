"""The red-team search's results as a printed table and as JSON."""

from __future__ import annotations

import math

import numpy as np

from agents.text_table import table

COLUMNS = [("eps", "eps", ".2f"), ("gamma", "gamma", ".2f"), ("margin", "margin", ""),
           ("kind", "kind", ""), ("states", "states", "d"), ("steps", "placed_steps", "d"),
           ("certified", "certified", "d"), ("near", "near_boundary", "d"),
           ("placed cert.", "placed_certified", "d"), ("cases", "cases", ".3g"),
           ("closest h", "closest", ".3g"), ("at t", "closest_at", ".3f"),
           ("closest env h", "closest_env", ".3g"), ("h_bar excess", "first_level_max", ".3g"),
           ("counterex.", "counterexamples", "d"), ("uncert.", "uncertified_searched", "d"),
           ("departures", "uncertified_departures", "d")]

LEGEND = """states: near-boundary estimates placed by the kind; steps: their filter calls (one per
proposal); certified: certified barriers of the kind searched (near: of them within the band,
ascended; placed cert.: the placed barrier); cases: (true state, current) pairs integrated;
closest h: the largest true h found over a certified step (the certificate's h), at t s into
the step (0: the eps-ball's worst start; env h: the paper's h); h_bar excess: the largest true
h_bar - s (1 - delta t) found where s is within the band (> 0 breaks the certificate's chain);
counterex.: certified barriers whose true h left {h <= 0}; uncert./departures: the placed
barrier where not certified, searched the same way, and how often it left its set."""


def rows(cells: list[dict]) -> list[dict]:
    """One row per cell, margin and barrier kind."""
    out = []
    for c in cells:
        for margin, result in c["margins"].items():
            for kind, tally in result["kinds"].items():
                out.append({"eps": c["eps"], "gamma": c["gamma"], "margin": margin,
                            "kind": kind, "states": c["placed"][kind], **tally})
    return out


def text(cells: list[dict]) -> str:
    """The table of :func:`rows`, its legend and the totals per margin."""
    lines = [table(COLUMNS, rows(cells)), "", LEGEND, ""]
    for c in cells:
        for margin, result in c["margins"].items():
            kinds = result["kinds"].values()
            lines.append(
                f"eps={c['eps']:g} gamma={c['gamma']:g} margin={margin}: "
                f"{sum(k['cases'] for k in kinds):.3g} cases over "
                f"{sum(k['certified'] for k in kinds)} certified barriers of "
                f"{result['steps']} steps, {sum(k['counterexamples'] for k in kinds)} "
                f"counterexamples, {sum(k['first_level_breaks'] for k in kinds)} first-level "
                f"breaks (band {c['band']:g}, current {c['current']}"
                f"{', per vessel' if c['per_vessel_current'] else ''})")
    return "\n".join(lines)


def counterexamples(cells: list[dict]) -> int:
    """Every counterexample counted (kept or not)."""
    return sum(k["counterexamples"] for c in cells for r in c["margins"].values()
               for k in r["kinds"].values())


def json_ready(value):
    """``value`` with numpy scalars and arrays as Python numbers and lists, and non-finite
    floats as None (a kind with nothing certified has no closest value)."""
    if isinstance(value, dict):
        return {key: json_ready(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
