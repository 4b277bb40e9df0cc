"""The ``marine-shield`` command line (``scripts.cli``) and the first-run compile notice."""

from __future__ import annotations

import importlib.util
import io
import json
import re
from pathlib import Path

import pytest

from marine_env import first_run
from scripts import cli


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert f"\n  {name} " in out, name
    for word in cli.BENCH:
        assert f"bench {word}" in out, word
    assert "Worst true barrier value against the control period dt" in out


def test_bench_help_lists_the_targets_and_no_command_is_an_error(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["bench", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert all(f"  {word} " in out for word in cli.BENCH)
    assert cli.main([]) == 2 and cli.main(["bench"]) == 2


def test_unknown_command_exits_2_naming_it_and_the_valid_ones(capsys):
    assert cli.main(["nosuch"]) == 2
    err = capsys.readouterr().err
    assert "'nosuch'" in err and "baseline" in err and "dt-sweep" in err
    assert cli.main(["bench", "nosuch"]) == 2
    assert "'nosuch'" in capsys.readouterr().err


def test_command_help_is_the_scripts_help(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["baseline", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "marine-shield baseline" in out and "--out" in out


COMMAND_LINES = [[name] for name in cli.COMMANDS] + [["bench", word] for word in cli.BENCH]


def test_every_module_in_scripts_is_a_command():
    scripts = {path.stem for path in Path(cli.__file__).parent.glob("*.py")} - {"__init__", "cli"}
    registered = {module.split(".")[1] for module in [*cli.COMMANDS.values(), *cli.BENCH.values()]}
    assert scripts <= registered, f"not commands (library code belongs in agents/): " \
                                  f"{sorted(scripts - registered)}"


def _options(help_text: str) -> list[tuple[str, str]]:
    """(invocation, help) of each option in an argparse help text."""
    blocks: list[list[str]] = []
    for line in help_text.split("\noptions:\n", 1)[1].splitlines():
        if re.match(r"  -", line):
            blocks.append([line])
        elif line.startswith("   ") and blocks:
            blocks[-1].append(line)
    out = []
    for block in blocks:
        invocation, _, first = block[0].strip().partition("  ")
        out.append((invocation, " ".join(" ".join([first, *block[1:]]).split())))
    return out


@pytest.mark.parametrize("words", COMMAND_LINES, ids=" ".join)
def test_every_command_helps_with_every_option_and_its_default(words, capsys):
    module = cli.BENCH[words[1]] if words[0] == "bench" else cli.COMMANDS[words[0]]
    if importlib.util.find_spec(module) is None:  # a command whose script is not installed
        assert cli.main([*words, "--help"]) == 2
        assert module in capsys.readouterr().err
        return
    with pytest.raises(SystemExit) as done:
        cli.main([*words, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: marine-shield {' '.join(words)} ")
    options = _options(out)
    assert {"--out", "--no-progress"} <= {flag for inv, _ in options for flag in
                                          re.findall(r"--[\w-]+", inv)}
    for invocation, text in options:
        assert text, f"{invocation}: no help"
        takes_value = re.search(r"--[\w-]+ [A-Z]", invocation)
        assert not takes_value or "(default:" in text, f"{invocation}: no default in {text!r}"


def test_a_missing_input_path_is_an_error_naming_it(tmp_path, capsys):
    for words in (["evaluate", "--model", str(tmp_path / "no.zip")],
                  ["evaluate", "--nominal", "--train-dir", str(tmp_path / "nowhere")],
                  ["train", "--resume", str(tmp_path / "no.zip")]):
        with pytest.raises(SystemExit) as done:
            cli.main(words)
        assert done.value.code == 2
        err = capsys.readouterr().err
        assert f"{words[-2]}: '{words[-1]}' is not an existing" in err and "expected" in err
    with pytest.raises(SystemExit):  # a folder without training runs in it
        cli.main(["evaluate", "--nominal", "--train-dir", str(tmp_path)])
    assert "no <variant>/train.json" in capsys.readouterr().err


def test_dt_sweep_runs_through_the_command_line(tmp_path):
    code = cli.main(["dt-sweep", "--out", str(tmp_path), "--dt", "0.1", "--max-time", "1",
                     "--no-progress"])
    assert code == 0
    rows = json.loads((tmp_path / "dt_sweep.json").read_text())
    assert {row["dt"] for row in rows} == {0.1}


def test_compile_notice_prints_only_without_the_cache_index(tmp_path, monkeypatch):
    monkeypatch.setattr(first_run, "cache_patterns", lambda: [str(tmp_path / "physics.*.nbi")])
    out = io.StringIO()
    assert first_run.compile_notice(out) and out.getvalue() == first_run.NOTICE + "\n"
    (tmp_path / "physics.integrate_step-1.py311.nbi").write_bytes(b"")
    out = io.StringIO()
    assert not first_run.compile_notice(out) and out.getvalue() == ""


def test_cache_patterns_look_next_to_the_physics_source():
    assert first_run.cache_patterns()[0].endswith("marine_env/__pycache__/physics.*.nbi")
