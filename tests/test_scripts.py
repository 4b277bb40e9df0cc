"""Smoke runs of the command-line scripts (the long runs are the scripts themselves)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import marine_env
from scripts import adversarial, baseline, bench_env, bench_shield, dt_sweep


def test_baseline_writes_the_papers_figures_and_summary(tmp_path):
    summary = baseline.main(["--out", str(tmp_path), "--max-time", "3", "--case", "nominal",
                             "see_ad"])
    for name in ("paths", "V_M", "h_M", "tau_u", "tau_r"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written.keys() == {"nominal", "see_ad"} == summary.keys()
    entry = written["nominal"]
    for key in ("goal_reach_time", "max_true_barrier", "max_true_barrier_by_kind", "max_abs_tau",
                "tau_bounds", "max_delta_1", "fraction_delta_1_positive", "qp_failures",
                "fallbacks", "solve_time_us"):
        assert key in entry, key
    assert entry["max_true_barrier"] < 0 and entry["inputs_within_bounds"]
    assert entry["steps"] == 60
    # the options the shield resolved for each case: the reverse-speed limit (automatic) on at
    # eps 0 and off at eps 0.5, the CLF row and pair barrier the script asks for
    shields = [written[case]["shield"] for case in ("nominal", "see_ad")]
    assert [(s["eps"], s["reverse_speed"]) for s in shields] == [(0.0, 1.0), (0.5, 0.0)]
    assert all(s["clf_row"] == "sampled" and s["pair_lead"] == 0.0 for s in shields)


def test_baseline_runs_the_approach_planner_at_a_chosen_current(tmp_path):
    summary = baseline.main(["--out", str(tmp_path), "--max-time", "3", "--case", "see_ad",
                             "--policy", "approach", "--gamma", "0.3", "--no-progress"])
    entry = json.loads((tmp_path / "summary.json").read_text())["see_ad"]
    assert entry["gamma"] == 0.3 and entry["eps"] == 0.5 and summary.keys() == {"see_ad"}
    assert entry["max_delta_1"] is None  # the planner's shield has no CLF rows
    assert entry["max_true_barrier"] < 0 and entry["inputs_within_bounds"]
    with pytest.raises(SystemExit):
        baseline.main(["--out", str(tmp_path), "--gamma", "-1"])


def test_dt_sweep_and_adversarial_smoke(tmp_path):
    sweep = dt_sweep.main(["--out", str(tmp_path / "dt"), "--dt", "0.1", "--max-time", "2"])
    assert len(sweep["results"]) == 4  # margin on/off x two settings
    assert (tmp_path / "dt" / "dt_sweep.md").read_text().startswith("| dt (s)")
    assert all(sum(r["safety_shares"].values()) == pytest.approx(1.0) for r in sweep["results"])
    cells = adversarial.main(["--out", str(tmp_path / "adv"), "--episodes", "2", "--eps", "0",
                              "0.1", "--max-time", "3", "--no-progress"])
    assert [c["eps"] for c in cells] == [0.0, 0.1]
    assert all(c["unflagged_violations"] == 0 and c["episodes"] == 2 for c in cells)
    assert [c["shield"]["eps"] for c in cells] == [0.0, 0.1]  # the resolved options per cell
    assert (tmp_path / "adv" / "adversarial.json").exists()
    header = (tmp_path / "adv" / "adversarial.csv").read_text().splitlines()[0]
    assert header.startswith("scenario,policy,clf,clf_row,")


def test_benchmarks_quick(tmp_path):
    assert bench_env.main(["--out", str(tmp_path / "env"), "--quick", "--no-progress"]) == 0
    assert (tmp_path / "env" / "bench_env.json").exists()
    assert bench_shield.main(["--out", str(tmp_path / "shield"), "--quick", "--no-progress"]) == 0
    report = json.loads((tmp_path / "shield" / "bench_shield.json").read_text())
    assert report and (tmp_path / "shield" / "bench_shield.png").exists()


def test_bench_modes_times_the_row_it_is_told_and_refuses_it_beside_cvxpy(tmp_path):
    out = tmp_path / "modes"
    assert bench_shield.main(["--out", str(out), "--quick", "--no-progress", "--mode",
                              "decentralized", "--n-agents", "4", "--clf-row", "sampled"]) == 0
    report = json.loads((out / "bench_shield_modes.json").read_text())
    assert report["method"]["clf_row"] == "sampled"
    with pytest.raises(SystemExit):
        bench_shield.main(["--out", str(out), "--quick", "--no-progress", "--clf-row", "sampled"])


def test_adversarial_runs_the_shipped_policy_behind_the_pure_filter(tmp_path):
    pytest.importorskip("stable_baselines3")
    cells = adversarial.main(["--out", str(tmp_path), "--episodes", "1", "--eps", "0",
                              "--gamma", "0", "--no-clf", "--policy", "ppo", "--max-time", "3",
                              "--no-progress"])
    assert cells[0]["policy"] == "ppo" and cells[0]["episodes"] == 1
    assert cells[0]["mean_intervention"] >= 0.0


def test_adversarial_start_gap_robust_is_the_shields_and_reaches_the_env(tmp_path, capsys):
    """``--start-gap robust``: ``shields.start_gap.robust_start_gap`` of the cell, recorded in
    the cell; the scenario's starts at least that far apart; a bad value is refused."""
    from shields.start_gap import robust_start_gap

    cells = adversarial.main(["--out", str(tmp_path), "--episodes", "1", "--eps", "0.1",
                              "--gamma", "0.5", "--noise", "uniform", "--n-agents", "8",
                              "--max-time", "0.5", "--no-progress", "--start-gap", "robust"])
    gap = robust_start_gap(0.5, 0.1, "adversarial")
    assert cells[0]["start_gap"] == pytest.approx(gap)
    env = marine_env.parallel_env(n_agents=8, scenario="random", gamma=0.5, start_gap=gap)
    env.reset(seed=20000)
    x = env.scenario.initial_states[:, :2]
    assert np.linalg.norm(x[:, None] - x[None], axis=2)[np.triu_indices(8, 1)].min() >= gap
    with pytest.raises(SystemExit):
        adversarial.main(["--out", str(tmp_path), "--start-gap", "wide"])
    assert "expected a distance (m) or robust" in capsys.readouterr().err


def test_adversarial_passes_shield_options_and_rejects_bad_ones(tmp_path, monkeypatch, capsys):
    seen = []
    real = adversarial.run_cell

    def spy(*args, **kwargs):
        seen.append(args[7])  # the shield options
        return real(*args, **kwargs)

    monkeypatch.setattr(adversarial, "run_cell", spy)
    adversarial.main(["--out", str(tmp_path), "--episodes", "1", "--eps", "0", "--gamma", "0",
                      "--max-time", "1", "--no-progress", "--shield-option", "goal.mu=3",
                      "clf=false"])
    assert seen[0]["goal.mu"] == 3.0 and seen[0]["clf"] is False
    with pytest.raises(SystemExit):
        adversarial.main(["--out", str(tmp_path), "--shield-option", "goal.mu=0.5"])
    assert "mu > 1" in capsys.readouterr().err


def test_bench_cluster_writes_its_figures(tmp_path):
    from scripts import bench_cluster

    out = tmp_path / "cluster"
    assert bench_cluster.main(["--out", str(out), "--n-agents", "8", "--episodes", "1",
                               "--max-time", "2", "--no-progress"]) == 0
    report = json.loads((out / "bench_cluster.json").read_text())
    for setting in ("hops 1", "re-solve off"):
        assert report["results"][setting]["steps"] == 40
    assert report["results"]["re-solve off"]["clustered_steps"] == 0
    assert (out / "bench_cluster.png").exists()
