"""agents.sweep.cells, agents.sweep.executors, scripts.sweep: the grid's checks, a tiny sweep on
local Ray (the same rows as in turn), resuming, the process pool, the report files."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest

from agents.sweep import cells as sweep
from agents.sweep.cells import SweepGrid, mode_options
from agents.sweep.executors import cell_path, run_sweep
from agents.sweep.report import aggregate, plot_wall_times, table_rows, write_report

TIMING = ("cpu_s", "step_ms")  # the only columns that differ between runs of a cell


def _tiny(**changes) -> SweepGrid:
    """Two cells (unshielded and filtered), one 0.5 s episode each, on test seeds."""
    options = dict(policies=("random",), shields=("none", "filter"), n_agents=(2,), episodes=1,
                   seeds_per_cell=1, seed=7, max_time=0.5, gammas=(0.5,), epss=(0.2,))
    return SweepGrid(**{**options, **changes})


def _untimed(results: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in TIMING} for row in table_rows(results)]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    return run_sweep(_tiny(), tmp_path_factory.mktemp("serial"), "serial", progress=False)


@pytest.fixture(scope="module")
def serial_results(serial_run):
    return serial_run.results


@pytest.mark.parametrize("changes,message", [
    (dict(policies=("ppo2",)), "SweepGrid.policies: 'ppo2'"),
    (dict(shields=("half",)), "SweepGrid.shields: 'half'"),
    (dict(modes=("central",)), "SweepGrid.modes: 'central'"),
    (dict(policies=()), "SweepGrid.policies=()"),
    (dict(n_agents=(2.5,)), "SweepGrid.n_agents"),
    (dict(gammas=("0.5",)), "SweepGrid.gammas"),
    (dict(episodes=0), "SweepGrid.episodes=0"),
    (dict(seeds_per_cell=True), "SweepGrid.seeds_per_cell=True"),
    (dict(seed=-1), "SweepGrid.seed=-1"),
    (dict(currents=("gulf",)), "current='gulf'"),
    (dict(epss=(11.0,)), "eps=11.0"),
    (dict(n_agents=(0,)), "n_agents=0"),
    (dict(max_time=-1.0), "max_time=-1.0"),
])
def test_grid_names_the_bad_value(changes, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        _tiny(**changes)


def test_cells_cover_the_grid_once():
    grid = _tiny(policies=("random", "zero"), shields=("none", "filter", "full"),
                 gammas=(0.0, 0.5), currents=("adversarial", "constant"), episodes=5,
                 seeds_per_cell=2)
    cells = grid.cells()
    assert len({c.key for c in cells}) == len(cells) == len(set(cells))
    # gamma 0 runs without current (one cell for both models); `none` has no strategy
    assert {c.current for c in cells if c.gamma == 0} == {"none"}
    assert {c.mode for c in cells if c.shield == "none"} == {sweep.NO_MODE}
    configs = {dataclasses.replace(c, seeds=()) for c in cells}
    assert len(configs) == 2 * 3 * 3  # policies x shields x (no current, two current models)
    for config in configs:  # seeds 7..11 in blocks of 2, each once
        blocks = [c.seeds for c in cells if dataclasses.replace(c, seeds=()) == config]
        assert sorted(s for b in blocks for s in b) == list(range(7, 12))
        assert max(len(b) for b in blocks) == 2


def _fake_config(accepted):
    @dataclasses.dataclass(frozen=True)
    class Config:
        mode: str = "centralized"

        def __post_init__(self):
            if self.mode not in accepted:
                raise ValueError(f"ShieldConfig.mode={self.mode!r}: expected one of {accepted}")

    return Config


def test_modes_follow_what_the_installed_shield_config_accepts(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class WithoutMode:
        clf: bool = True

    monkeypatch.setattr(sweep, "ShieldConfig", WithoutMode)
    assert mode_options("centralized") == {}
    with pytest.raises(ValueError, match="'decentralized' needs Shield.*no `mode` field"):
        _tiny(modes=("centralized", "decentralized"))
    _tiny(shields=("none",), modes=("decentralized",))  # no shield: no strategy to check
    monkeypatch.setattr(sweep, "ShieldConfig", _fake_config(("centralized", "decentralized")))
    assert mode_options("decentralized") == {"mode": "decentralized"}
    assert len(_tiny(modes=("centralized", "decentralized")).cells()) == 3
    monkeypatch.setattr(sweep, "ShieldConfig", _fake_config(("centralized",)))
    with pytest.raises(ValueError, match="'decentralized' rejected by ShieldConfig"):
        _tiny(modes=("decentralized",))


def test_cell_builds_its_shield():
    bare, filtered = _tiny().cells()
    assert not hasattr(bare.make_env(), "core")
    env = filtered.make_env()
    assert env.config.clf is False and env.unwrapped.gamma == 0.5
    full = dataclasses.replace(filtered, shield="full").make_env()
    assert full.config.clf is True


def test_serial_rows_are_true_state_figures(serial_results):
    rows = table_rows(serial_results)
    assert [r["shield"] for r in rows] == ["none", "filter"]
    for row in rows:
        assert row["steps"] == 10 and row["agent_steps"] == 20  # 0.5 s of dt = 0.05
        assert row["step_ms"] > 0 and row["worst_h"] == row["worst_h"]
    assert rows[0]["intervention"] is None and rows[1]["intervention"] >= 0


def test_tiny_ray_sweep_matches_serial_and_resumes(tmp_path, serial_results):
    pytest.importorskip("ray", reason="the ray extra is not installed")
    first = run_sweep(_tiny(), tmp_path, "ray", workers=2, progress=False)
    assert (first.cells, first.cells_run, first.episodes_run) == (2, 2, 2)
    assert first.startup_s > 0 and first.wall_s >= first.startup_s
    assert _untimed(first.results) == _untimed(serial_results)
    files = sorted((tmp_path / "cells").glob("*.json"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    again = run_sweep(_tiny(), tmp_path, "ray", progress=False)  # nothing left: Ray not started
    assert (again.cells_run, again.episodes_run, again.startup_s) == (0, 0, 0.0)
    assert again.results == first.results
    assert [f.stat().st_mtime_ns for f in files] == stamps
    more = run_sweep(_tiny(episodes=2), tmp_path, "serial", progress=False)  # two new cells
    assert (more.cells, more.cells_run) == (4, 2)
    assert {r["seed"] for r in table_rows(more.results)} == {7, 8}


def test_pool_matches_serial_and_a_broken_file_is_rerun(tmp_path, serial_results):
    run = run_sweep(_tiny(), tmp_path, "pool", workers=2, progress=False)
    assert run.cells_run == 2 and _untimed(run.results) == _untimed(serial_results)
    broken = cell_path(tmp_path, _tiny().cells()[0])
    broken.write_text("{half")
    assert run_sweep(_tiny(), tmp_path, "serial", progress=False).cells_run == 1
    assert json.loads(broken.read_text())["key"] == _tiny().cells()[0].key


def test_run_sweep_rejects_bad_executor_and_workers(tmp_path):
    with pytest.raises(ValueError, match="executor='dask'"):
        run_sweep(_tiny(), tmp_path, "dask")
    with pytest.raises(ValueError, match="workers=0"):
        run_sweep(_tiny(), tmp_path, "pool", workers=0)


def test_without_ray_the_error_names_the_extra(monkeypatch, tmp_path):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[ray\]'"):
        run_sweep(_tiny(), tmp_path, "ray")


def test_report_files(tmp_path, serial_run, serial_results):
    assert serial_run.cells_wall_s == pytest.approx(sum(r["wall_s"] for r in serial_results))
    assert 0 <= serial_run.overhead_s < serial_run.wall_s
    run = serial_run.as_dict()
    written = write_report(serial_results, run, tmp_path)
    write_report(serial_results, {**run, "cells_run": 0}, tmp_path)  # a resumed run adds up
    assert [p.name for p in written] == ["sweep.csv", "summary.md", "sweep.png", "sweep.json"]
    with open(tmp_path / "sweep.csv") as handle:
        table = list(csv.DictReader(handle))
    assert [r["shield"] for r in table] == ["none", "filter"] and table[0]["intervention"] == ""
    assert [r["cells_run"] for r in json.loads((tmp_path / "sweep.json").read_text())["runs"]] \
        == [2, 0]
    summary = (tmp_path / "summary.md").read_text()
    assert "| shield |" in summary and "| none |" in summary and "| filter |" in summary
    assert f"| serial | 1 | 2/2 | 2 | {run['wall_s']:.1f} |" in summary
    assert plot_wall_times([run, run], tmp_path / "executors.png").exists()
    rows = table_rows(serial_results)
    pooled = aggregate(rows, ("shield",))
    assert [a["episodes"] for a in pooled] == [1, 1]
    assert pooled[1]["step_ms"] == pytest.approx(1e3 * rows[1]["cpu_s"] / rows[1]["steps"])
    # the safety status shares: none unshielded, summing to 100% behind the filter
    assert pooled[0]["safety"] == "-" and table[0]["safety_certified"] == ""
    assert sum(float(v) for v in pooled[1]["safety"].split("/")) == pytest.approx(100.0, abs=0.3)
    assert "| safety |" in summary


def test_script_runs_and_writes(tmp_path, capsys):
    from scripts import sweep as script

    script.main(["--out", str(tmp_path), "--shield", "none", "full", "--n-agents", "2",
                 "--episodes", "1", "--seed", "3", "--max-time", "0.5", "--executor", "serial",
                 "--no-progress"])
    printed = capsys.readouterr().out
    assert "| full |" in printed and "wrote:" in printed
    assert (tmp_path / "sweep.csv").exists() and (tmp_path / "sweep.png").exists()
    with pytest.raises(SystemExit):
        script.main(["--out", str(tmp_path), "--episodes", "0"])
    assert "SweepGrid.episodes=0" in capsys.readouterr().err
