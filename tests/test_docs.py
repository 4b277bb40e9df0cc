"""The documentation builds and its examples run as written.

- The site (``mkdocs.yml``, ``docs/``) builds with ``mkdocs build --strict``: any warning, a
  broken link or anchor, a docstring mkdocstrings cannot render, is an error.
- Every ```python block of README.md and of the pages under ``docs/`` is executed, each in a
  fresh namespace with a temporary folder as the working directory (files an example writes
  land there). A block right after a visible ``<!-- no-run -->`` comment (a long training, say)
  is only compiled.
- Every ``python -m scripts.NAME --flag`` they name is a script that takes those flags (checked
  against its ``--help``).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
NO_RUN = "<!-- no-run -->"
#: a python block, with the no-run marker when one stands right before it
BLOCK = re.compile(r"(?P<marker><!--\s*no-run\s*-->[ \t]*\n(?:[ \t]*\n)*)?"
                   r"^```python[ \t]*\n(?P<code>.*?)^```[ \t]*$", flags=re.S | re.M)
COMMAND = re.compile(r"python -m (scripts\.\w+)((?: --?[\w-]+(?: [^\s`|-][^\s`|]*)*)*)")


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _blocks() -> list[tuple[str, int, str, bool]]:
    """(page, index on the page, code, runs) of every python block."""
    out = []
    for path in PAGES:
        for index, match in enumerate(BLOCK.finditer(path.read_text())):
            out.append((_name(path), index, match["code"], match["marker"] is None))
    return out


BLOCKS = _blocks()
COMMANDS = sorted({(module, flags) for path in PAGES
                   for module, flags in COMMAND.findall(path.read_text())})


def _needs(block: str) -> list[str]:
    """Optional extras a block imports (it is skipped, with the reason, when one is missing)."""
    extras = {"agents.rl.sb3": "stable_baselines3", "agents.rl.training": "stable_baselines3",
              "torch": "torch"}
    return [module for name, module in extras.items()
            if re.search(rf"^\s*(from|import) {re.escape(name)}\b", block, flags=re.M)]


def test_readme_and_docs_have_examples():
    readme = [b for b in BLOCKS if b[0] == "README.md"]
    assert len(readme) >= 4 and len(BLOCKS) > len(readme) and COMMANDS


def test_no_run_marks_stand_right_before_a_python_block():
    for path in PAGES:
        text = path.read_text()
        marked = sum(match["marker"] is not None for match in BLOCK.finditer(text))
        assert text.count(NO_RUN) == marked, f"{_name(path)}: a {NO_RUN} not before a block"
    assert sum(not runs for *_, runs in BLOCKS) <= len(BLOCKS) // 4, "no-run is for the few"


@pytest.mark.parametrize("page,index,code,runs", BLOCKS,
                         ids=[f"{page}-{index}" for page, index, *_ in BLOCKS])
def test_python_block_runs(page, index, code, runs, tmp_path, monkeypatch):
    compiled = compile(code, f"{page} python block {index}", "exec")
    if not runs:
        return  # marked no-run: it compiles, that is all
    for module in _needs(code):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{page} block {index} needs {module} (an optional extra)")
    monkeypatch.chdir(tmp_path)  # files an example writes land here
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compiled, {"__name__": "__docs__"})
    assert out.getvalue().strip(), "every example prints what it shows"


@pytest.mark.parametrize("module,flags", COMMANDS)
def test_commands_name_real_scripts_and_flags(module, flags, capsys):
    script = importlib.import_module(module)
    with pytest.raises(SystemExit) as done:
        script.main(["--help"])
    assert done.value.code == 0
    help_text = capsys.readouterr().out
    for flag in re.findall(r"--[\w-]+", flags):
        assert flag in help_text, f"`python -m {module}{flags}`: {flag} unknown"


def test_site_builds_with_warnings_as_errors(tmp_path):
    for module in ("mkdocs", "material", "mkdocstrings"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"the docs build needs {module} (the dev extra)")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                           "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir",
                           str(tmp_path / "site")], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    for page in ("index.html", "shield/index.html", "results/index.html",
                 "api/shields/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    api = (tmp_path / "site" / "api" / "shields" / "index.html").read_text()
    assert 'id="shields.Shield"' in api and ":class:<code>" not in api
