"""Fixtures for the adapter tests; the test DiTs live in _adapter_dits.py."""

from __future__ import annotations

import pytest
from torch import nn

from tests.adapters._adapter_dits import trained_dit


@pytest.fixture(params=["mdm", "adaln"])
def dit(request) -> nn.Module:
    """Each foreign DiT style in turn, with non-trivial weights, eval mode."""
    return trained_dit(request.param)
