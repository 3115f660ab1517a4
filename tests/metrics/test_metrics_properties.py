"""Property tests: every value stays in its range and finite, also with no contact at all."""

from __future__ import annotations

import dataclasses
import math

import pytest
from mamihoi.metrics._testing import random_motion_pair
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mamihoi.metrics import COLUMNS, HOIMetrics

UNIT_INTERVAL = ("Cprec", "Crec", "CF1", "Cpct", "TSR")


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 10_000),
    lengths=st.lists(st.integers(1, 40), min_size=1, max_size=3),
    definition=st.sampled_from(["paper", "reference"]),
    averaging=st.sampled_from(["sequence", "frame"]),
)
def test_values_are_finite_and_in_range(boxes, seed, lengths, definition, averaging) -> None:
    prediction, target = random_motion_pair(boxes, lengths, max(lengths), seed=seed, points_per_hand=3)
    metric = HOIMetrics(boxes, contact_definition=definition, contact_averaging=averaging)
    metric.update(prediction, target)
    values = {k: float(v) for k, v in metric.compute().items()}
    assert list(values) == list(COLUMNS)
    assert all(math.isfinite(v) for v in values.values()), values
    for key in UNIT_INTERVAL:
        assert 0.0 <= values[key] <= 1.0, key
    for key in ("Ts_cm", "Te_cm", "Txy_cm", "FS_cm", "Phand_cm", "Dhand_cm", "MPJPE_cm", "Troot_cm", "Tobj_cm"):
        assert values[key] >= 0.0, key
    assert 0.0 <= values["Oobj"] <= 2 * math.sqrt(2) + 1e-6


@pytest.mark.parametrize("averaging", ["sequence", "frame"])
def test_no_contact_anywhere_gives_zeros_not_nan(boxes, averaging) -> None:
    prediction, target = random_motion_pair(boxes, [20, 12], 20, seed=2, points_per_hand=2)
    far = [dataclasses.replace(m, hand_points=m.hand_points + 10.0) for m in (prediction, target)]
    metric = HOIMetrics(boxes, contact_averaging=averaging)
    metric.update(*far)
    values = metric.compute()
    for key in ("Cprec", "Crec", "CF1", "Cpct", "Dhand_cm", "Phand_cm"):
        assert float(values[key]) == 0.0, key
