"""agents.bench.stats and agents.bench.output (what the benchmarks share): verdicts and --strict;
the render benchmark."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from agents.bench import output, stats
from scripts import bench_render


@pytest.mark.parametrize("values,expected", [
    ((1.0, 2.0), True), ((1.0, 9.0), False), ((None, 2.0), True), ((None, 9.0), False),
    ((None, None), True),
])
def test_all_pass_is_a_bool_and_na_is_not_judged(values, expected):
    targets = {f"t{i}": stats.target(f"t{i}", v, 5.0, "max") for i, v in enumerate(values)}
    assert stats.all_pass(targets) is expected
    assert stats.not_judged(targets) == [t["label"] for t in targets.values()
                                          if t["value"] is None]


@pytest.mark.parametrize("strict,values,status", [
    (True, (None, 9.0), 1), (True, (None, 1.0), 0), (False, (None, 9.0), 0), (True, (9.0,), 1),
])
def test_strict_fails_on_any_fail_even_beside_na(tmp_path, strict, values, status, capsys):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = {f"t{i}": stats.target(f"t{i}", v, 5.0, "max") for i, v in enumerate(values)}
    result = {"benchmark": "demo", "targets": targets, "method": {"total_wall_s": 0.0}}
    args = SimpleNamespace(out=tmp_path, strict=strict)
    assert output.finish(args, result, lambda: plt.figure()) == status
    written = json.loads((tmp_path / "demo.json").read_text())
    assert written["all_pass"] is all(v is None or v <= 5.0 for v in values)
    if None in values:
        assert "n/a" in capsys.readouterr().out


def test_bench_render_quick(tmp_path):
    assert bench_render.main(["--out", str(tmp_path), "--quick", "--no-progress"]) == 0
    report = json.loads((tmp_path / "bench_render.json").read_text())
    (row,) = report["results"]
    assert row["n_agents"] == 4 and row["frame_shape"] == [600, 600, 3]
    assert row["frames_per_s"] > 0 and report["targets"]["fps"]["value"] == row["frames_per_s"]
    assert (tmp_path / "bench_render.png").stat().st_size > 1000
