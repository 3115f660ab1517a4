"""Fixtures of the Lightning tests (shared with tests/configs through ``_lt_fixtures``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.lightning._lt_fixtures import shared_dataset


@pytest.fixture(scope="session")
def lt_root(tmp_path_factory) -> Path:
    """A tiny synthetic dataset (8 sequences) with its caches built, shared by the session."""
    return shared_dataset(tmp_path_factory)
