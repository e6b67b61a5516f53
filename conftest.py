"""Names every docstring example may use without importing them (``pytest --doctest-modules``).

This file sits at the repository root so that it applies to the doctests of
``src/trailblazer`` as well as to ``tests/`` (``tests/conftest.py`` holds the tests'
fixtures). The Examples sections use ``np`` (numpy), ``GridSpec``
(:class:`trailblazer.grid.GridSpec`) and ``Raster`` (:class:`trailblazer.raster.Raster`)
as given.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from trailblazer.grid import GridSpec
from trailblazer.raster import Raster


@pytest.fixture(scope="session", autouse=True)
def _doctest_names(doctest_namespace: dict[str, Any]) -> None:
    doctest_namespace.update(np=np, GridSpec=GridSpec, Raster=Raster)
