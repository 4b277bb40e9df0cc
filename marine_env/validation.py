"""The one check that every validated dataclass of the project builds on."""

from __future__ import annotations

import numpy as np


def is_real(value) -> bool:
    """A finite real number (int or float, numpy included; bool excluded)."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool) and bool(np.isfinite(value)))
