"""The shared flags (agents.cli_args) and the printed tables (agents.text_table)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agents import cli_args
from agents.text_table import NA, table


def test_a_concept_keeps_its_name_and_help_and_takes_one_or_many_values():
    p = cli_args.parser("demo", "A demo.\n\nMore.", out="results/x")
    cli_args.add(p, "gamma", (0.0, 0.5), many=True)
    cli_args.add(p, "eps", 0.2, note="of the one cell")
    args = p.parse_args(["--gamma", "0.1", "0.3"])
    assert args.gamma == [0.1, 0.3] and args.eps == 0.2 and args.out == Path("results/x")
    assert p.parse_args([]).gamma == [0.0, 0.5] and not args.no_progress
    text = " ".join(p.format_help().split())
    assert "current bound |w| <= gamma, m/s (0: no current) (one or more) (default: 0.0 0.5)" \
        in text
    assert "(0: no noise); of the one cell (default: 0.2)" in text
    assert "--no-progress no progress bars" in text and "(default: False)" not in text


def test_choices_are_named_in_the_help_and_a_bad_one_is_an_error(capsys):
    p = cli_args.parser("demo", "A demo.")
    cli_args.add(p, "current", "none")
    assert "(none, constant, time_varying, field, adversarial)" in " ".join(
        p.format_help().split())
    with pytest.raises(SystemExit):
        p.parse_args(["--current", "gale"])
    assert "'gale'" in capsys.readouterr().err


def test_a_path_that_does_not_exist_is_an_error_naming_it_and_what_was_expected(tmp_path, capsys):
    p = cli_args.parser("demo", "A demo.")
    cli_args.add(p, "model")
    (tmp_path / "m.zip").write_bytes(b"")
    assert p.parse_args(["--model", str(tmp_path / "m.zip")]).model == tmp_path / "m.zip"
    for bad in (tmp_path / "none.zip", tmp_path):
        with pytest.raises(SystemExit):
            p.parse_args(["--model", str(bad)])
        assert (f"--model: '{bad}' is not an existing file (expected an SB3 model zip)"
                in capsys.readouterr().err)


def test_table_aligns_columns_and_marks_what_does_not_apply():
    rows = [{"name": "ppo", "fallback": 0.012, "steps": 40},
            {"name": "nominal", "fallback": None, "steps": 4000},
            {"name": "bare", "fallback": math.nan, "steps": 7}]
    lines = table([("policy", "name", ""), ("fallback", "fallback", ".1%"),
                   ("steps", "steps", "d")], rows).splitlines()
    assert lines[0] == "policy   fallback  steps" and set(lines[1]) == {"-"}
    assert lines[2] == "ppo          1.2%     40"
    assert lines[3].split() == ["nominal", NA, "4000"] and lines[4].split()[1] == NA
    assert len({len(line) for line in lines}) == 1
