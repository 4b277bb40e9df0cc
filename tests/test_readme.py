"""The README's examples run as written: every ```python block is executed (in a temporary
folder, each in a fresh namespace), and every ``python -m scripts.NAME --flag`` it names is a
script that takes those flags (checked against its ``--help``)."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
TEXT = README.read_text()
BLOCKS = re.findall(r"^```python\n(.*?)^```", TEXT, flags=re.S | re.M)
COMMANDS = re.findall(r"python -m (scripts\.\w+)((?: --?[\w-]+(?: [^\s`|-][^\s`|]*)*)*)", TEXT)


def _needs(block: str) -> list[str]:
    """Optional extras a block imports (it is skipped, with the reason, when one is missing)."""
    extras = {"agents.rl.sb3": "stable_baselines3", "torch": "torch"}
    return [module for name, module in extras.items()
            if re.search(rf"^\s*(from|import) {re.escape(name)}\b", block, flags=re.M)]


def test_readme_has_examples():
    assert len(BLOCKS) >= 4 and COMMANDS


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    block = BLOCKS[index]
    for module in _needs(block):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"README block {index} needs {module} (an optional extra)")
    monkeypatch.chdir(tmp_path)  # files an example writes land here
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, f"README.md python block {index}", "exec"), {"__name__": "__readme__"})
    assert out.getvalue().strip(), "every example prints what it shows"


@pytest.mark.parametrize("module,flags", sorted(set(COMMANDS)))
def test_readme_commands_name_real_scripts_and_flags(module, flags, capsys):
    script = importlib.import_module(module)
    with pytest.raises(SystemExit) as done:
        script.main(["--help"])
    assert done.value.code == 0
    help_text = capsys.readouterr().out
    for flag in re.findall(r"--[\w-]+", flags):
        assert flag in help_text, f"README: `python -m {module}{flags}`: {flag} unknown"
