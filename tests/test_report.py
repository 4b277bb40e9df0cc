"""The results page (``agents.report``, ``scripts.report``): one section per result file found,
each with its table and the command that writes it, figures copied and linked relative to the
page, and a line naming the command of every kind not found. Synthetic result files: no
episode is run here."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from agents import report
from scripts import adversarial
from scripts import report as report_script

CASE = {"t_bar": 30.0, "goal_reach_time": {"vessel_0": 16.5, "vessel_1": None},
        "max_true_barrier": -1.08,
        "max_true_barrier_by_kind": {"h_ij": -1.5, "h_R": -92.0, "h_phi": -1.08},
        "min_distance": 1.6, "gamma": 0.0, "eps": 0.0, "qp_failures": 0, "fallbacks": 3,
        "fraction_certified": 0.75, "chatter": 0.0, "steps": 800,
        "shield": {"dt": 0.05, "clf": True, "clf_row": "sampled", "pair_lead": 0.0,
                   "automatic": []}}


def _png(path, width=1200, height=600):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.zeros((height, width, 3), dtype=np.uint8)
    pixels[:, : width // 2] = (200, 30, 30)
    Image.fromarray(pixels).save(path)


def _cell(eps):
    return {"scenario": "random", "policy": "random", "mode": "centralized", "clf": False,
            "current": "adversarial", "gamma": 0.5, "noise": "uniform", "eps": eps,
            "start_gap": None, "episodes": 2, "violating_episodes": 0,
            "unflagged_violations": 0, "worst_true_h": -0.5, "fallback_rate": 0.01,
            "certified_fraction": 0.2, "reach_rate": 0.5, "chatter_rate": 0.0,
            "mean_intervention": 1.0, "shield": {"dt": 0.05, "margin": "full",
                                                  "fallback": "elastic"},
            "per_episode": [{"seed": 20000, "n_agents": 4, "steps": 60},
                            {"seed": 20001, "n_agents": 4, "steps": 60}]}


@pytest.fixture
def results(tmp_path):
    root = tmp_path / "results"
    (root / "baseline").mkdir(parents=True)
    (root / "baseline" / "summary.json").write_text(json.dumps({"nominal": CASE}))
    _png(root / "baseline" / "paths.png")
    (root / "adv").mkdir()
    (root / "adv" / "adversarial.json").write_text(json.dumps([_cell(0.0), _cell(0.1)]))
    (root / "bench").mkdir()
    bench = {"benchmark": "bench_env", "description": "wall time per env.step",
             "command": ["python", "-m", "scripts.bench_env", "--out", "/elsewhere/b",
                         "--quick"],
             "targets": {"a": {"label": "N=4 median <= 100 us", "value": 87.3, "unit": "us",
                               "pass": True},
                         "b": {"label": "N=1024 median <= 20 ms", "value": None, "unit": "ms",
                               "pass": None}},
             "machine": {"cpu_count": 2, "python": "3.11"}}
    (root / "bench" / "bench_env.json").write_text(json.dumps(bench))
    (root / "other").mkdir()
    (root / "other" / "summary.json").write_text(json.dumps({"not": "a baseline"}))
    return root


def test_the_page_has_a_section_per_result_with_its_command_and_figures(results, tmp_path):
    page = report.write_page(results, tmp_path / "docs" / "results.md")
    text = page.read_text()
    assert text.startswith("# Results\n")
    assert "## The paper's case study (pure QP): `" in text and "| nominal | 0 | 0 | -1.080 |" \
        in text
    assert "| 1 / 2 | 16.5 | 3 |" in text  # one of two in by T_bar, its entry, fallback steps
    assert (f"Reproduce: `python -m scripts.baseline --out {results.as_posix()}/baseline "
            "--case nominal`") in text
    assert text.count("## Safety Monte-Carlo") == 1 and text.count("| centralized |") == 2
    assert "--out /elsewhere" not in text and f"--out {results.as_posix()}/bench" in text
    assert "| N=1024 median <= 20 ms | n/a | n/a |" in text
    assert "not a baseline" not in text and text.count("## The paper's case study") == 1
    # figures: copied beside the page, smaller, linked relative to it
    assert "![paths](figures/baseline/paths.png)" in text
    from PIL import Image

    with Image.open(tmp_path / "docs" / "figures" / "baseline" / "paths.png") as image:
        assert image.width == 900 and image.mode == "P"
    # every kind not found is named with the command that writes it
    missing = text.split("## Not run here", 1)[1]
    assert "python -m scripts.evaluate" in missing and "scripts.bench_shield" in missing
    assert "scripts.baseline" not in missing and "scripts.bench_env" not in missing


def test_the_adversarial_command_is_rebuilt_with_flags_the_script_takes(capsys):
    argv = report.adversarial_argv([_cell(0.0), _cell(0.1)], "results/adv")
    text = " ".join(argv)
    assert "--eps 0 0.1" in text and "--gamma 0.5" in text and "--no-clf" in text
    assert "--margin full" in text and "--max-time 3" in text and "--seed 20000" in text
    with pytest.raises(SystemExit):
        adversarial.main(["--help"])
    help_text = capsys.readouterr().out
    assert all(flag in help_text for flag in re.findall(r"--[\w-]+", text))


def test_an_empty_results_folder_lists_every_command(tmp_path):
    (tmp_path / "results").mkdir()
    text = report.render_page(tmp_path / "results", tmp_path / "results.md",
                              tmp_path / "figures", shown="results")
    lines = [line for line in text.splitlines() if line.startswith("- ")]
    assert len(lines) == len(report.SOURCES)
    assert "- The paper's case study (pure QP): `python -m scripts.baseline --out " \
           "results/baseline`" in lines


def test_the_command_line(results, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        report_script.main(["--help"])
    assert done.value.code == 0
    help_text = capsys.readouterr().out
    for flag in ("--results", "--out", "--figures", "--max-width"):
        assert flag in help_text
    assert "(default: results)" in help_text and "(default: docs)" in help_text
    out = tmp_path / "site" / "results.md"
    assert report_script.main(["--results", str(results), "--out", str(out.parent),
                               "--max-width", "300"]) == 0
    assert "This page is generated: `python -m scripts.report --results" in out.read_text()
    with pytest.raises(SystemExit) as done:
        report_script.main(["--results", str(tmp_path / "absent")])
    assert done.value.code == 2
    assert "no such folder" in capsys.readouterr().err
