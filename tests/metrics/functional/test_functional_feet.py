"""Foot sliding, foot height and the floor estimator on motions with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mamihoi.metrics.functional import estimate_floor_height, foot_height, foot_sliding


def _sliding_feet(frames: int, speed: float, ankle_z: float, toe_z: float) -> torch.Tensor:
    joints = torch.zeros(1, frames, 24, 3, dtype=torch.float64)
    joints[..., 2] = 0.5
    joints[:, :, [7, 8], 2] = ankle_z
    joints[:, :, [10, 11], 2] = toe_z
    joints[:, :, [7, 8, 10, 11], 0] = speed * torch.arange(frames, dtype=torch.float64)[None, :, None]
    return joints


def test_foot_sliding_at_a_known_speed_below_the_thresholds() -> None:
    frames, speed = 50, 0.01
    # h / H = 0.5 for ankles (4 cm of 8) and toes (2 cm of 4): weight 2 - sqrt(2)
    joints = _sliding_feet(frames, speed, 0.04 + 0.1, 0.02 + 0.1)
    mask = torch.ones(1, frames, dtype=torch.bool)
    expected = (frames - 1) * speed * (2 - math.sqrt(2)) / frames
    torch.testing.assert_close(foot_sliding(joints, mask, 0.1), torch.tensor([expected], dtype=torch.float64))


def test_foot_sliding_ignores_feet_at_or_above_the_threshold_and_padding() -> None:
    frames = 30
    joints = _sliding_feet(frames, 0.02, 0.08, 0.05)  # ankles exactly at H (strict <), toes above
    mask = torch.ones(1, frames, dtype=torch.bool)
    assert foot_sliding(joints, mask, 0.0).item() == 0.0
    joints = _sliding_feet(frames, 0.02, 0.0, 0.0)  # on the floor: weight 1
    mask[:, 20:] = False
    joints[:, 20:] = float("nan")
    torch.testing.assert_close(foot_sliding(joints, mask, 0.0), torch.tensor([19 * 0.02 / 20], dtype=torch.float64))


def test_foot_height_is_the_mean_toe_height_above_the_floor() -> None:
    joints = _sliding_feet(10, 0.0, 0.3, 0.05)
    joints[:, :, 11, 2] = 0.07
    mask = torch.ones(1, 10, dtype=torch.bool)
    torch.testing.assert_close(foot_height(joints, mask, 0.01), torch.tensor([0.05], dtype=torch.float64))
    floor = torch.tensor([0.02], dtype=torch.float64)
    torch.testing.assert_close(foot_height(joints, mask, floor), torch.tensor([0.04], dtype=torch.float64))


def test_floor_is_a_low_quantile_of_static_toe_heights() -> None:
    rng = np.random.default_rng(0)
    frames = 40
    joints = torch.zeros(2, frames, 24, 3, dtype=torch.float64)
    heights = rng.uniform(0.01, 0.03, size=frames)
    joints[0, :, 10, 2] = torch.from_numpy(heights)  # static in xy; height steps < 5 mm
    joints[0, :, 11, 0] = 0.1 * torch.arange(frames)  # right toe always moving: never static
    joints[0, :, 11, 2] = -1.0
    joints[1, :, [10, 11], 0] = 0.1 * torch.arange(frames, dtype=torch.float64)[:, None]  # no static toe at all
    joints[1, :, [10, 11], 2] = 0.3
    mask = torch.ones(2, frames, dtype=torch.bool)
    steps = np.abs(np.diff(heights))
    static = np.append(steps, steps[-1]) < 0.005
    floor = estimate_floor_height(joints, mask)
    assert floor[0].item() == pytest.approx(np.quantile(heights[static], 0.1), abs=1e-12)
    assert floor[1].item() == 0.0  # the reference's fallback


def test_floor_estimate_ignores_padding() -> None:
    joints = torch.zeros(1, 20, 24, 3, dtype=torch.float64)
    joints[:, :, [10, 11], 2] = 0.02
    joints[:, 12:, [10, 11], 2] = -5.0  # padding, static and very low
    mask = torch.arange(20)[None, :] < 12
    assert estimate_floor_height(joints, mask).item() == pytest.approx(0.02)
