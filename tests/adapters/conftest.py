"""Fixtures for the adapter tests; the test DiTs live in _adapter_dits.py."""

from __future__ import annotations

import pytest
from torch import nn

from tests.adapters._adapter_dits import DIT_KINDS, trained_dit


@pytest.fixture(params=DIT_KINDS)
def dit(request) -> nn.Module:
    """Each foreign DiT kind in turn (mdm, adaln, chois, hf, diffusers), with non-trivial weights, eval mode."""
    return trained_dit(request.param)
