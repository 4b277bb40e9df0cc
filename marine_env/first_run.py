"""A one-line notice on stderr before the numba kernels' first compile, which takes about a
minute and prints nothing itself. It reads only the cache folders, never a compiled module."""

from __future__ import annotations

import glob
import hashlib
import os
import sys
from pathlib import Path

NOTICE = ("marine-shield: compiling the numba kernels (first run only, about a minute; "
          "cached afterwards)")
PACKAGE = Path(os.path.abspath(os.path.dirname(__file__)))  # as numba names it


def cache_patterns() -> list[str]:
    """Where numba's index of the env physics' cached kernels can be: next to the source, in
    ``NUMBA_CACHE_DIR`` when set, and in the user-wide cache (read-only installs)."""
    sub = f"{PACKAGE.name}_{hashlib.sha1(str(PACKAGE).encode()).hexdigest()}"
    user = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "numba"
    roots = [os.environ["NUMBA_CACHE_DIR"]] if os.environ.get("NUMBA_CACHE_DIR") else []
    return [str(PACKAGE / "__pycache__" / "physics.*.nbi"),
            *(str(Path(root) / sub / "physics.*.nbi") for root in [*roots, user])]


def compile_notice(stream=None) -> bool:
    """Print :data:`NOTICE` to ``stream`` (stderr) when no cached physics kernel is found, i.e.
    when this run compiles them; return whether it printed."""
    if any(glob.glob(pattern) for pattern in cache_patterns()):
        return False
    print(NOTICE, file=stream or sys.stderr, flush=True)
    return True
