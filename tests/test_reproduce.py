"""scripts.reproduce: the smoke version of the study writes its tables and heat maps."""

import csv
import json

import pytest

from scripts import reproduce
from shields.config import ShieldConfig


def test_quick_study_writes_cases_grid_and_heatmaps(tmp_path, capsys):
    study = reproduce.main(["--quick", "--out", str(tmp_path), "--no-progress",
                            "--case", "nominal"])
    names = {p.name for p in tmp_path.iterdir()}
    assert {"study.json", "cases.csv", "grid.csv"} <= names
    assert {f"grid_time_varying_{m}.png" for m in reproduce.HEATMAPS} <= names
    saved = json.loads((tmp_path / "study.json").read_text())
    assert saved["seeds"] == study["seeds"] == [10000, 10001]
    assert {c["clf_row"] for c in saved["cases"]} == {"paper", "sampled"}
    cell = saved["grid"][0]
    assert len(cell["episodes"]) == 2 and 0.0 <= cell["aggregate"]["chatter"]["mean"] <= 1.0
    assert {f["clf_row"] for f in saved["frontier"]} == {"paper", "sampled"}
    with (tmp_path / "grid.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 2 * 2  # CLF rows x gammas (0, 0.5) x eps (0, 0.5)
    for row in rows:  # the misses of 4 s episodes: every agent, counted where it stands
        assert int(row["misses"]) == 8 and 0 <= int(row["near_off_bow"]) <= int(row["near"]) <= 8
    assert "wrote:" in capsys.readouterr().out


def test_grid_setting_has_no_current_without_a_bound():
    assert reproduce.grid_setting("constant", 0.0, 0.2) == {
        "current": "none", "gamma": 0.0, "eps": 0.2, "noise": "uniform"}
    assert reproduce.grid_setting("constant", 0.3, 0.0)["noise"] == "none"


@pytest.fixture
def run_case_calls(monkeypatch) -> list[dict]:
    """The keyword arguments of every ``run_case`` call the study makes (the call goes on)."""
    calls = []
    real = reproduce.run_case

    def spy(env_kwargs, **kwargs):
        calls.append(kwargs)
        return real(env_kwargs, **kwargs)

    monkeypatch.setattr(reproduce, "run_case", spy)
    return calls


def test_shield_options_reach_every_episode(tmp_path, run_case_calls):
    study = reproduce.main(["--quick", "--out", str(tmp_path), "--no-progress", "--no-grid",
                            "--case", "nominal", "--clf-row", "sampled",
                            "--shield-option", "qp.clf_slack_linear=100", "sampled_data=false"])
    seen = [c["shield_options"] for c in run_case_calls]
    assert len(seen) == 2 and all(o == {"qp.clf_slack_linear": 100.0, "sampled_data": False,
                                        "goal.row": "sampled"} for o in seen)
    # the study records every option of the config the options build
    assert study["shield_options"] == ShieldConfig.from_options(
        {"qp.clf_slack_linear": 100.0, "sampled_data": False}).as_options()


def test_parse_options_reads_field_types_and_names_bad_input():
    from shields.config import parse_options

    assert parse_options(["goal.mu=3", "goal.grid=7", "clf=false", "goal.row=sampled"]) == {
        "goal.mu": 3.0, "goal.grid": 7, "clf": False, "goal.row": "sampled"}
    # fields that take None: their annotated type, or none
    assert parse_options(["goal.row=none", "barrier.reverse_speed=1", "barrier.reverse_speed=none",
                          "view.munk=true", "goal.horizon=none", "barrier.pair_lead=0.5"]) == {
        "goal.row": None, "barrier.reverse_speed": None, "view.munk": True,
        "goal.horizon": None, "barrier.pair_lead": 0.5}
    for bad, match in (("nosuch=1", "option name"), ("goal.mu", "name=value"),
                       ("goal.mu=fast", "number"), ("clf=yes", "true or false"),
                       ("goal.mu=0.5", "mu > 1"), ("view.munk=maybe", "true or false or none"),
                       ("barrier.reverse_speed=fast", "number"),
                       ("goal.row=linear", r"ShieldConfig\.goal\.row="),
                       ("goal.nosuch=1", "GoalRow has no field"),
                       ("clf_row=paper", "moved to goal.row"),
                       ("gain_centre=1", "removed")):
        with pytest.raises(ValueError, match=match):
            parse_options([bad])


def test_the_approach_policy_proposes_in_every_episode(tmp_path, run_case_calls):
    study = reproduce.main(["--quick", "--out", str(tmp_path), "--no-progress", "--no-grid",
                            "--case", "see", "--clf-row", "paper", "--policy", "approach",
                            "--shield-option", "qp.cbf_slack_weight=0.05"])
    seen = [c["policy"] for c in run_case_calls]
    assert seen == [reproduce.PROPOSALS["approach"]] * 2 and study["policy"] == "approach"
    assert study["shield_options"] == ShieldConfig.from_options(
        {"clf": False, "qp.cbf_slack_weight": 0.05}).as_options()
    assert [c["clf_row"] for c in study["cases"]] == ["approach"]  # no CLF rows: one variant
    episode = study["cases"][0]["episodes"][0]
    assert 0.0 <= episode["chatter"] <= 1.0 and not episode["violation"]
    with pytest.raises(SystemExit):
        reproduce.main(["--quick", "--out", str(tmp_path), "--policy", "nosuch"])
