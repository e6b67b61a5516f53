"""Shared fixtures. ``shared_data`` is the one way tests reach ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from trailblazer.resources import find_shared_data


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real public data folder: skip without it, fail without it under CI."""
    p = find_shared_data()
    if p is None:
        msg = (
            "shared real data not found (set TRAILBLAZER_DATA or place shared/data beside "
            "the checkout)"
        )
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + " — CI must have it")
        pytest.skip(msg)
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
