"""Fixtures of the metrics tests: a small library of offset boxes with analytic SDF grids."""

from __future__ import annotations

import pytest
from mamihoi.metrics._testing import box_library

from mamihoi.data.objects import ObjectLibrary


@pytest.fixture(scope="session")
def boxes() -> ObjectLibrary:
    """Two offset boxes (face-centre vertices, analytic 33^3 SDF grids)."""
    return box_library(names=("box_small", "box_large"))
