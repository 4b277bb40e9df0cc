"""Per-step shield timings of whole episodes, split by what the step did (solved, fallback,
neighbourhood re-solve): ``report.timings`` of a ``shields.Shield`` (``shields.filter``)."""

from __future__ import annotations

import numpy as np

#: Timings kept per step (s), from ``StepReport.timings``.
TIMING_KEYS = ("filter", "solve", "solver", "cluster")


def episode_step_timings(env, policy, seed: int) -> dict[str, np.ndarray]:
    """One episode of ``policy`` on the shielded ``env`` from ``reset(seed)``: per step the
    timings of :data:`TIMING_KEYS`, ``fallback`` (the step fell back) and ``clustered`` (the
    neighbourhood re-solve ran, ``shields.strategies.cluster``)."""
    observations, _ = env.reset(seed=seed)
    out = {key: [] for key in (*TIMING_KEYS, "fallback", "clustered")}
    while env.agents:
        observations, *_ = env.step(policy.predict(observations, env))
        report = env.last_report
        for key in TIMING_KEYS:
            out[key].append(report.timings.get(key, 0.0))
        out["fallback"].append(report.fallback != "none")
        out["clustered"].append("clusters re-solved" in report.message)
    return {key: np.asarray(values) for key, values in out.items()}


def split_summary(records: list[dict[str, np.ndarray]], summary) -> dict:
    """``summary`` (e.g. ``agents.bench.stats.summary``) of the filter time on every step, on the
    fallback steps and on the re-solved steps, and of the re-solve's own time there; with the
    counts."""
    joined = {key: np.concatenate([r[key] for r in records]) for key in records[0]}
    fallback, clustered = joined["fallback"].astype(bool), joined["clustered"].astype(bool)
    return {"steps": int(len(fallback)), "fallback_steps": int(fallback.sum()),
            "clustered_steps": int(clustered.sum()),
            "filter_all": summary(joined["filter"]),
            "filter_fallback": summary(joined["filter"][fallback]),
            "filter_clustered": summary(joined["filter"][clustered]),
            "cluster_clustered": summary(joined["cluster"][clustered])}
