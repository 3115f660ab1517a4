"""Ts / Te / Txy on known object-COM offsets."""

from __future__ import annotations

import pytest
import torch

from mamihoi.metrics.functional import (
    MaskedValue,
    PrecisionRecallF1,
    StartEnd,
    object_start_end_error,
    precision_recall_f1,
    waypoint_xy_error,
)


def _pair(frames: int = 100, lengths: tuple[int, ...] = (70, 100)):
    target = torch.rand(len(lengths), frames, 3, dtype=torch.float64)
    mask = torch.arange(frames)[None, :] < torch.tensor(lengths)[:, None]
    return target, target.clone(), mask


def test_start_end_errors_are_the_offsets_at_first_and_last_valid_frame() -> None:
    target, pred, mask = _pair()
    pred[:, 0] += torch.tensor([0.03, 0.04, 0.0], dtype=torch.float64)  # 5 cm
    pred[0, 69] += torch.tensor([0.0, 0.0, 0.02], dtype=torch.float64)  # last valid frame of sequence 0
    pred[1, 99] += torch.tensor([0.0, 0.06, 0.08], dtype=torch.float64)  # 10 cm
    pred[0, 99] += 5.0  # padding of sequence 0: ignored
    start, end = object_start_end_error(pred, target, mask)
    torch.testing.assert_close(start, torch.tensor([0.05, 0.05], dtype=torch.float64))
    torch.testing.assert_close(end, torch.tensor([0.02, 0.10], dtype=torch.float64))


def test_waypoint_error_uses_xy_of_the_waypoints_inside_the_length() -> None:
    target, pred, mask = _pair()
    pred[:, 29, :2] += torch.tensor([0.03, 0.04], dtype=torch.float64)  # 5 cm
    pred[:, 59, 0] += 0.01  # 1 cm
    pred[:, 59, 2] += 1.0  # z is not part of Txy
    pred[:, 89, 1] += 0.09  # 9 cm: only inside sequence 1 (length 100)
    pred[:, 30] += 1.0  # not a waypoint
    error, valid = waypoint_xy_error(pred, target, mask)
    torch.testing.assert_close(error, torch.tensor([0.03, 0.05], dtype=torch.float64))
    assert valid.tolist() == [True, True]


def test_waypoint_error_is_undefined_without_waypoint_frames() -> None:
    target, pred, mask = _pair(frames=40, lengths=(29, 40))
    pred += 1.0
    error, valid = waypoint_xy_error(pred, target, mask)
    assert valid.tolist() == [False, True]
    assert error[0] == 0.0


def test_returns_are_named_tuples() -> None:
    """Tuple unpacking and the field names give the same tensors (the documented return convention)."""
    target, pred, mask = _pair()
    pred += 0.01
    both = object_start_end_error(pred, target, mask)
    assert isinstance(both, StartEnd) and both.start is both[0] and both.end is both[1]
    txy = waypoint_xy_error(pred, target, mask)
    assert isinstance(txy, MaskedValue) and txy.value is txy[0] and txy.valid is txy[1]
    counts = precision_recall_f1(torch.tensor([1]), torch.tensor([1]), torch.tensor([3]))
    assert isinstance(counts, PrecisionRecallF1)
    assert (counts.precision.item(), counts.recall.item()) == (0.5, 0.25)


def test_condition_inputs_are_checked() -> None:
    target, pred, mask = _pair()
    with pytest.raises(ValueError, match=r"pred_com: expected shape \[B, T, 3\], got \[2, 100, 2\]"):
        object_start_end_error(pred[:, :, :2], target, mask)
    with pytest.raises(ValueError, match="same shape"):
        object_start_end_error(pred[:, :50], target, mask)
    with pytest.raises(TypeError, match="floating"):
        object_start_end_error(pred.long(), target.long(), mask)
    with pytest.raises(ValueError, match="prefix"):
        object_start_end_error(pred, target, mask.flip(1))
    pred[0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="non-finite values on valid frame 3 of sequence 0"):
        object_start_end_error(pred, target, mask)
