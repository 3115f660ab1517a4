"""Fixtures of the model tests."""

from __future__ import annotations

import pytest
import torch
from tests.models._model_fixtures import TINY, make_inputs


@pytest.fixture
def tiny() -> dict:
    return dict(TINY)


@pytest.fixture
def inputs() -> tuple[torch.Tensor, torch.Tensor, dict]:
    return make_inputs()
