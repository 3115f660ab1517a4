"""Foot sliding, foot height and the floor estimator on motions with known answers, and the floor against a
slow re-derivation of the released estimate (lijiaman/chois_release ``evaluation_metrics.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from mamihoi.metrics._testing import slow_floor, slow_lowest_median

from mamihoi.metrics.functional import dbscan_lowest_cluster_median, estimate_floor_height, foot_height, foot_sliding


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


def test_foot_height_of_a_lifted_body_rises_by_the_lift() -> None:
    """Hfeet is measured from the ground plane (paper Appendix B.3), so a body floating 10 cm up scores 10 cm
    more; a floor estimated from the motion itself would hide the lift."""
    joints = _sliding_feet(30, 0.0, 0.1, 0.04)
    mask = torch.ones(1, 30, dtype=torch.bool)
    lifted = joints.clone()
    lifted[..., 2] += 0.1
    torch.testing.assert_close(foot_height(lifted, mask, 0.0) - foot_height(joints, mask, 0.0),
                               torch.tensor([0.1], dtype=torch.float64))
    torch.testing.assert_close(estimate_floor_height(lifted, mask) - estimate_floor_height(joints, mask),
                               torch.tensor([0.1], dtype=torch.float64))


# ---------------------------------------------------------------------------------------------------------------
# floor estimate: the released code's DBSCAN, against a slow independent re-derivation
# ---------------------------------------------------------------------------------------------------------------


def _random_heights(rng: np.random.Generator, n: int) -> np.ndarray:
    """Heights with ties (a 1 mm grid for half the draws), several clusters, noise and outliers, metres."""
    kind = rng.integers(0, 4)
    if kind == 0:  # spread out: mostly or entirely noise
        x = rng.uniform(-0.1, 0.1, size=n)
    elif kind == 1:  # a few tight clusters plus noise
        centres = rng.uniform(-0.05, 0.08, size=rng.integers(1, 4))
        x = centres[rng.integers(0, len(centres), size=n)] + rng.normal(scale=0.003, size=n)
        x[rng.random(n) < 0.2] = rng.uniform(-0.2, 0.2, size=int((rng.random(n) < 0.2).sum()) or 1)[0]
    else:
        x = rng.normal(0.02, 0.006 * kind, size=n)
    return np.round(x, 3) if rng.random() < 0.5 else x


def test_dbscan_lowest_median_matches_a_slow_dbscan() -> None:
    rng = np.random.default_rng(0)
    for trial in range(60):
        rows = [_random_heights(rng, int(rng.integers(1, 50))) for _ in range(5)]
        min_samples = int(rng.integers(1, 6))  # > 3 lets non-core points be claimed by two clusters
        count = max(len(r) for r in rows)
        heights = torch.zeros(len(rows), count, dtype=torch.float64)
        valid = torch.zeros(len(rows), count, dtype=torch.bool)
        for b, r in enumerate(rows):
            heights[b, : len(r)] = torch.from_numpy(r)
            valid[b, : len(r)] = True
        # shuffle the padding in between the points: only ``valid`` may matter, and the row order of the rest
        perm = torch.from_numpy(rng.permutation(count))
        got = dbscan_lowest_cluster_median(heights[:, perm], valid[:, perm], min_samples=min_samples)
        for b, r in enumerate(rows):
            order = valid[b, perm].numpy()
            x = heights[b, perm].numpy()[order]
            assert got[b].item() == slow_lowest_median(x, 0.005, min_samples), (trial, b)


def test_dbscan_neighbourhoods_are_inclusive_and_noise_is_a_group() -> None:
    """Exact (dyadic) spacings: points exactly eps apart are neighbours (scikit-learn's ``<=``). With no
    cluster at all the released code's loop still sees the noise label -1, so the floor is the median of
    all points."""
    x = torch.tensor([[0.0, 0.25, 0.5, 2.0, 2.25, 3.0]], dtype=torch.float64)
    valid = torch.ones_like(x, dtype=torch.bool)
    # 0.25 is core (0, 0.25, 0.5 within eps): cluster {0, 0.25, 0.5} median 0.25; noise {2, 2.25, 3} median 2.25
    assert dbscan_lowest_cluster_median(x, valid, eps=0.25).item() == 0.25
    # no core point: everything is noise; floor = median of all six
    assert dbscan_lowest_cluster_median(x, valid, eps=0.2).item() == float(np.median(x.numpy()))
    # noise below the clusters wins when its median is lower (the released code keeps label -1)
    y = torch.tensor([[-1.0, -0.9, 0.0, 0.0, 0.0, 5.0]], dtype=torch.float64)
    assert dbscan_lowest_cluster_median(y, torch.ones_like(y, dtype=torch.bool), eps=0.01).item() == -0.9
    assert torch.isnan(dbscan_lowest_cluster_median(x, torch.zeros_like(valid))).all()


def test_floor_matches_the_released_estimate_on_random_walks() -> None:
    rng = np.random.default_rng(1)
    lengths = [120, 77, 2, 45, 120, 9]
    frames = max(lengths)
    joints = np.zeros((len(lengths), frames, 24, 3))
    for b in range(len(lengths)):
        step = rng.normal(scale=0.004, size=(frames, 2, 3))
        step[rng.random((frames, 2)) < 0.5] *= 0.1  # static phases
        toes = np.cumsum(step, axis=0) + rng.normal(scale=0.02, size=(1, 2, 3))
        if b == 3:
            toes[..., 0] += 0.05 * np.arange(frames)[:, None]  # always moving: no static sample, floor 0
        if b == 4:
            toes = np.round(toes, 3)  # ties
        joints[b, :, [10, 11]] = toes.transpose(1, 0, 2)
    mask = np.arange(frames)[None, :] < np.asarray(lengths)[:, None]
    padded = joints.copy()
    padded[~mask] = np.nan
    got = estimate_floor_height(torch.from_numpy(padded), torch.from_numpy(mask))
    expected = [slow_floor(joints[b, :n]) for b, n in enumerate(lengths)]
    assert got.tolist() == pytest.approx(expected, abs=0, rel=0)
    assert got[3].item() == 0.0 and len(set(expected)) == len(expected)


def test_floor_quantile_option_and_fallbacks() -> None:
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
    floor = estimate_floor_height(joints, mask, quantile=0.1)
    assert floor[0].item() == pytest.approx(np.quantile(heights[static], 0.1), abs=1e-12)
    assert floor[1].item() == 0.0  # the released code's fallback
    assert estimate_floor_height(joints, mask)[1].item() == 0.0
    with pytest.raises(ValueError, match="quantile"):
        estimate_floor_height(joints, mask, quantile=1.5)


def test_floor_estimate_ignores_padding() -> None:
    joints = torch.zeros(1, 20, 24, 3, dtype=torch.float64)
    joints[:, :, [10, 11], 2] = 0.02
    joints[:, 12:, [10, 11], 2] = -5.0  # padding, static and very low
    mask = torch.arange(20)[None, :] < 12
    assert estimate_floor_height(joints, mask).item() == pytest.approx(0.02)
