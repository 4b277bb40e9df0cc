"""Episode metrics of the shield's applied inputs and of the goal task, pure functions of
per-step arrays (the env's true-state ``info`` and the applied normalized actions).

- Chatter: agent-step ``t`` *reverses* input channel ``c`` when ``a[t-1, c] * a[t, c] < 0`` and
  ``|a[t, c] - a[t-1, c]| > 1``, i.e. it changes sign by more than half the range of the
  normalized box ``[-1, 1]`` (``+-20 N`` surge flipping on consecutive steps is a reversal; a
  smooth crossing of zero is not). An agent-step reverses when any channel does; the chatter of
  an episode is the fraction of agent-steps (those with a previous step) that reverse.
- Goal (paper, Problem 1 (iii) and Fig. 4): the goal set is ``{V <= goal_level}``; an agent
  *reaches* it by ``T_bar`` when its first entry (the first step whose end-of-step true ``V`` is
  in the set, the env's ``goal_time``) is at ``t <= T_bar``; *time in set* is the fraction of the
  steps from that first entry to the end of the episode whose ``V`` is in the set (the paper's
  guarantee is to reach and stay).
- Misses (:func:`miss_geometry`): where an agent that did not reach its goal set by ``T_bar``
  stands at ``T_bar``: its distance to the goal, and the goal's and the point of interest's
  bearings off its heading. An underactuated vessel moves along its heading (sway is not
  actuated), and the view rows hold the point of interest near the bow: a miss close to the goal
  with the goal well off the bow is the CLF-CBF deadlock at the view set that the paper leaves
  out of scope (its remark after Theorem 1), not a lack of thrust.
"""

from __future__ import annotations

import numpy as np

from shields.report import REVERSAL_JUMP


def _actions(actions) -> np.ndarray:
    out = np.asarray(actions, dtype=np.float64)
    if out.ndim != 3:
        raise ValueError(f"actions: expected an array (steps, agents, channels), got shape "
                         f"{out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError("actions: contains NaN or inf")
    return out


def reversal_flags(previous: np.ndarray, applied: np.ndarray) -> np.ndarray:
    """(N,) True for each agent whose ``applied`` input (N, C) reverses a channel of
    ``previous`` (module docstring): for a per-step flag in ``info``."""
    previous, applied = np.asarray(previous, float), np.asarray(applied, float)
    if previous.shape != applied.shape or applied.ndim != 2:
        raise ValueError(f"reversal_flags: expected two (agents, channels) arrays of one shape, "
                         f"got {previous.shape} and {applied.shape}")
    flip = (previous * applied < 0.0) & (np.abs(applied - previous) > REVERSAL_JUMP)
    return flip.any(axis=1)


def reversals(actions) -> np.ndarray:
    """(T, N) bool: agent-step ``t`` reverses an input relative to step ``t - 1`` (row 0 False)
    for normalized actions (T, N, C)."""
    a = _actions(actions)
    out = np.zeros(a.shape[:2], dtype=bool)
    if len(a) > 1:
        flip = (a[1:] * a[:-1] < 0.0) & (np.abs(a[1:] - a[:-1]) > REVERSAL_JUMP)
        out[1:] = flip.any(axis=2)
    return out


def chatter_fraction(actions) -> float:
    """Fraction of agent-steps with a previous step whose input reverses (0 for < 2 steps)."""
    flags = reversals(actions)
    return float(flags[1:].mean()) if len(flags) > 1 else 0.0


def goal_entries(v, t, goal_level: float, t_bar: float) -> dict:
    """First entry into ``{V <= goal_level}`` and time in the set afterwards, per agent.

    ``v`` (T, N) end-of-step true ``V``, ``t`` (T,) the steps' end times. Returns lists over
    agents: ``entry_time`` (s, ``None`` if never), ``reached`` (entry at ``t <= t_bar``),
    ``time_in_set`` (fraction of the steps from the first entry on that are in the set,
    ``None`` if never entered)."""
    v, t = np.asarray(v, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if v.ndim != 2 or t.shape != (v.shape[0],):
        raise ValueError(f"goal_entries: expected V (steps, agents) and t (steps,), got shapes "
                         f"{v.shape} and {t.shape}")
    inside = v <= goal_level
    entry, reached, fraction = [], [], []
    for i in range(v.shape[1]):
        hits = np.flatnonzero(inside[:, i])
        if len(hits) == 0:
            entry.append(None), reached.append(False), fraction.append(None)
            continue
        first = int(hits[0])
        entry.append(float(t[first]))
        reached.append(bool(t[first] <= t_bar + 1e-9))
        fraction.append(float(inside[first:, i].mean()))
    return {"entry_time": entry, "reached": reached, "time_in_set": fraction}


def episode_summary(v, t, actions, h_max, goal_level: float, t_bar: float,
                    fallback=None) -> dict:
    """One episode's figures: goal entries (:func:`goal_entries`), whether all agents reached by
    ``t_bar``, each agent's least and final ``V``, the worst true barrier ``max h`` (``h_max``
    (T, N), the env's sub-step maxima; > 0 is a violation), chatter, and (``fallback`` (T, N)
    bool per agent-step, optional) the fraction of agent-steps with a fallback and the chatter
    of the agent-steps where neither that step nor the previous one had a fallback."""
    goal = goal_entries(v, t, goal_level, t_bar)
    h_max = np.asarray(h_max, dtype=np.float64)
    times = [x for x in goal["entry_time"] if x is not None]
    inside = [x for x in goal["time_in_set"] if x is not None]
    out = {
        **goal,
        "all_reached": bool(all(goal["reached"])),
        "fraction_reached": float(np.mean(goal["reached"])),
        "mean_entry_time": float(np.mean(times)) if times else None,
        "mean_time_in_set": float(np.mean(inside)) if inside else None,
        "worst_h": float(h_max.max()),
        "violation": bool(h_max.max() > 0.0),
        "chatter": chatter_fraction(actions),
        "min_V": np.asarray(v, dtype=np.float64).min(axis=0).tolist(),
        "final_V": np.asarray(v, dtype=np.float64)[-1].tolist(),
    }
    if fallback is not None:
        fallback = np.asarray(fallback, dtype=bool)
        if fallback.shape != h_max.shape:
            raise ValueError(f"episode_summary: fallback shape {fallback.shape}, expected "
                             f"{h_max.shape} (steps, agents)")
        out["fallback_fraction"] = float(fallback.mean())
        clean = ~(fallback[1:] | fallback[:-1])
        flips = reversals(actions)[1:]
        out["chatter_without_fallback"] = float(flips[clean].mean()) if clean.any() else None
    return out


#: A miss within this distance (m) of its goal point is "near"; with the goal bearing at least
#: ``OFF_BOW`` (rad) off the heading it is "near, goal off the bow".
NEAR_GOAL, OFF_BOW = 1.0, 0.5


def _bearing_off(frm: np.ndarray, to: np.ndarray, heading: np.ndarray) -> np.ndarray:
    d = to - frm
    return np.abs(np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - heading))))


def miss_geometry(states, goals, poi, reached) -> dict:
    """Per agent that missed (``reached`` False), from its true state at ``T_bar`` (``states``
    (N, 6)): ``distance`` to the goal point (m), ``goal_off_bow`` and ``poi_off_bow`` (rad, the
    bearings' absolute angles off the heading), and the counts ``misses``, ``near`` (distance
    <= ``NEAR_GOAL``) and ``near_off_bow`` (near, with the goal >= ``OFF_BOW`` off the bow)."""
    states, goals, poi = (np.asarray(a, dtype=np.float64) for a in (states, goals, poi))
    missed = ~np.asarray(reached, dtype=bool)
    if states.ndim != 2 or states.shape[1] != 6 or goals.shape != (len(states), 2) \
            or poi.shape != goals.shape or missed.shape != (len(states),):
        raise ValueError(f"miss_geometry: expected states (N, 6), goals and poi (N, 2), reached "
                         f"(N,); got {states.shape}, {goals.shape}, {poi.shape}, {missed.shape}")
    x = states[missed]
    distance = np.hypot(*(goals[missed] - x[:, :2]).T)
    goal_off = _bearing_off(x[:, :2], goals[missed], x[:, 2])
    poi_off = _bearing_off(x[:, :2], poi[missed], x[:, 2])
    near = distance <= NEAR_GOAL
    return {"distance": distance.tolist(), "goal_off_bow": goal_off.tolist(),
            "poi_off_bow": poi_off.tolist(), "misses": int(missed.sum()),
            "near": int(near.sum()), "near_off_bow": int((near & (goal_off >= OFF_BOW)).sum())}


def aggregate(summaries: list[dict]) -> dict:
    """Figures over seeds from :func:`episode_summary` entries of one setting: fraction of seeds
    with all agents in by ``T_bar``, mean and standard deviation over seeds of the fraction of
    agents in, of the entry time and time in set (over the agents that entered), of chatter;
    the worst true ``h`` and the number of seeds with a violation; where the summaries hold
    ``misses`` (:func:`miss_geometry`), their counts summed and medians over the missed agents."""
    if not summaries:
        raise ValueError("aggregate: expected at least one episode summary")

    def stats(values) -> dict:
        values = [x for x in values if x is not None]
        if not values:
            return {"mean": None, "std": None}
        return {"mean": float(np.mean(values)), "std": float(np.std(values))}

    times = [x for s in summaries for x in s["entry_time"] if x is not None]
    inside = [x for s in summaries for x in s["time_in_set"] if x is not None]
    out = {
        "seeds": len(summaries),
        "all_reached": float(np.mean([s["all_reached"] for s in summaries])),
        "fraction_reached": stats([s["fraction_reached"] for s in summaries]),
        "entry_time": stats(times),
        "time_in_set": stats(inside),
        "chatter": stats([s["chatter"] for s in summaries]),
        "chatter_max": float(max(s["chatter"] for s in summaries)),
        "worst_h": float(max(s["worst_h"] for s in summaries)),
        "violations": int(sum(s["violation"] for s in summaries)),
    }
    for key in ("fallback_fraction", "chatter_without_fallback"):
        if all(key in s for s in summaries):
            out[key] = stats([s[key] for s in summaries])
    if all("misses" in s for s in summaries):  # miss_geometry, summed over seeds
        for key in ("misses", "near", "near_off_bow"):
            out[key] = int(sum(s["misses"][key] for s in summaries))
        for key in ("distance", "goal_off_bow", "poi_off_bow"):
            values = [x for s in summaries for x in s["misses"][key]]
            out[f"miss_{key}_median"] = float(np.median(values)) if values else None
    return out


def frontier(cells: dict, threshold: float = 0.8) -> float | None:
    """Largest ``gamma`` such that at it and at every smaller ``gamma`` of ``cells``
    (``{gamma: aggregate}``) at least ``threshold`` of the seeds had all agents in by ``T_bar``;
    ``None`` if not even the smallest does."""
    best = None
    for gamma in sorted(cells):
        if cells[gamma]["all_reached"] < threshold:
            break
        best = gamma
    return best
