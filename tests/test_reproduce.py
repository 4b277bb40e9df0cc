"""scripts.reproduce: the smoke version of the study writes its tables and heat maps."""

import csv
import json

from scripts import reproduce


def test_quick_study_writes_cases_grid_and_heatmaps(tmp_path, capsys):
    study = reproduce.main(["--quick", "--out", str(tmp_path), "--no-progress",
                            "--cases", "nominal"])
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
    assert "wrote:" in capsys.readouterr().out


def test_grid_setting_has_no_current_without_a_bound():
    assert reproduce.grid_setting("constant", 0.0, 0.2) == {
        "current": "none", "gamma": 0.0, "eps": 0.2, "noise": "uniform"}
    assert reproduce.grid_setting("constant", 0.3, 0.0)["noise"] == "none"
