"""The training and evaluation figures (agents.plots)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from agents import plots  # noqa: E402


def test_eval_reach_labels_counts_as_integers_without_an_offset(tmp_path, monkeypatch):
    labels = []
    monkeypatch.setattr(plt, "close", lambda fig: labels.extend(
        t.get_text() for t in fig.axes[0].get_xticklabels()))
    summary = {"reach": 0.9, "all_in": 0.8, "episodes": 2}
    for unsafe in (0, 1234):
        rows = [{"label": "ppo [shield]", "summary": {**summary, "unsafe_agent_steps": 0}},
                {"label": "ppo [none]", "summary": {**summary, "unsafe_agent_steps": unsafe}}]
        assert plots.eval_reach_vs_violations(rows, tmp_path / "reach.png").stat().st_size > 0
    shown = [text for text in labels if text]
    assert "0" in shown and "1,000" in shown
    assert all(text.replace(",", "").isdigit() for text in shown), shown
