"""Shared helpers for the marine_env tests."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # no display in tests; rgb_array rendering only

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
