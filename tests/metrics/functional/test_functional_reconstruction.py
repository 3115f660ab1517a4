"""MPJPE, translation and rotation errors with exact expected values."""

from __future__ import annotations

import math

import pytest
import torch

from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.metrics.functional import mpjpe, rotation_error, translation_error


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.0, 2.5, math.pi])
def test_rotation_error_of_a_known_angle(angle: float) -> None:
    torch.manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(3, dtype=torch.float64), dim=0)
    base = axis_angle_to_matrix(torch.randn(1, 4, 3, dtype=torch.float64))
    rel = axis_angle_to_matrix(axis * angle)
    pred = rel @ base
    mask = torch.ones(1, 4, dtype=torch.bool)
    # ||R - I||_F^2 = 6 - 2 tr R = 4 - 4 cos(theta) = 8 sin^2(theta / 2)
    expected = 2 * math.sqrt(2) * math.sin(angle / 2)
    assert rotation_error(pred, base, mask).item() == pytest.approx(expected, abs=1e-12)
    assert math.sqrt(6 - 2 * torch.trace(rel).item()) == pytest.approx(expected, abs=1e-7)


def test_mpjpe_is_root_relative_and_averages_all_joints() -> None:
    target = torch.randn(2, 5, 24, 3, dtype=torch.float64)
    pred = target + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)  # global shift: no pose error
    mask = torch.ones(2, 5, dtype=torch.bool)
    torch.testing.assert_close(mpjpe(pred, target, mask), torch.zeros(2, dtype=torch.float64))
    pred[:, :, 13, 1] += 0.24
    torch.testing.assert_close(mpjpe(pred, target, mask), torch.full((2,), 0.01, dtype=torch.float64))


def test_translation_error_is_the_mean_distance_over_valid_frames() -> None:
    target = torch.zeros(1, 4, 3, dtype=torch.float64)
    pred = target.clone()
    pred[0, :, 0] = torch.tensor([0.0, 0.1, 0.3, 9.0], dtype=torch.float64)
    mask = torch.tensor([[True, True, True, False]])
    torch.testing.assert_close(translation_error(pred, target, mask), torch.tensor([0.4 / 3], dtype=torch.float64))
