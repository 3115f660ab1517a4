"""Fixtures of the config tests: the tiny dataset of the Lightning tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.lightning._lt_fixtures import shared_dataset


@pytest.fixture(scope="session")
def cfg_root(tmp_path_factory) -> Path:
    """The tiny synthetic dataset (8 sequences, caches built), shared with tests/lightning."""
    return shared_dataset(tmp_path_factory)
