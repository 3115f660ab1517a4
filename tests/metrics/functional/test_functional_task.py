"""D_hand and the heuristic task success rate on hand-made trajectories."""

from __future__ import annotations

import torch

from mamihoi.metrics.functional import MaskedValue, hand_distance_on_contact, task_success, transport_frames


def test_hand_distance_on_ground_truth_contact_frames() -> None:
    distance = torch.tensor([[[0.02, 0.5], [0.3, 0.04], [0.1, 0.1], [9.0, 9.0]]], dtype=torch.float64)
    contact = torch.tensor([[True, True, False, True]])
    mask = torch.tensor([[True, True, True, False]])
    value, valid = hand_distance_on_contact(distance, contact, mask)
    torch.testing.assert_close(value, torch.tensor([0.03], dtype=torch.float64))
    assert valid.tolist() == [True]
    value, valid = hand_distance_on_contact(distance, torch.zeros_like(contact), mask)
    assert valid.tolist() == [False] and value.item() == 0.0


def test_hand_distance_drop_zero_and_named_fields() -> None:
    """``drop_zero``: DON738110198/MaMi-HOI ``train/trainer_control_GAPA_chois.py`` averages only the sequences
    whose D_hand is > 0, so a sequence touching the object on every contact frame (value exactly 0) is left out
    like one without contact frames."""
    distance = torch.tensor([[[0.0], [0.0]], [[0.02], [0.04]], [[0.5], [0.5]]], dtype=torch.float64)
    contact = torch.tensor([[True, True], [True, True], [False, False]])
    mask = torch.ones(3, 2, dtype=torch.bool)
    kept = hand_distance_on_contact(distance, contact, mask)
    dropped = hand_distance_on_contact(distance, contact, mask, drop_zero=True)
    assert isinstance(kept, MaskedValue) and kept.valid.tolist() == [True, True, False]
    assert dropped.valid.tolist() == [False, True, False]
    torch.testing.assert_close(dropped.value, torch.tensor([0.0, 0.03, 0.0], dtype=torch.float64))


def _carry(frames: int = 10):
    target = torch.zeros(4, frames, 3, dtype=torch.float64)
    target[:, 3:7, 0] = torch.arange(1, 5, dtype=torch.float64) * 0.1  # moves 10 cm per frame on frames 2..5
    target[:, 7:, 0] = 0.4
    pred = target.clone()
    distance = torch.full((4, frames, 2), 0.05, dtype=torch.float64)
    mask = torch.ones(4, frames, dtype=torch.bool)
    return pred, target, distance, mask


def test_transport_frames_are_where_the_ground_truth_object_moves() -> None:
    _, target, _, mask = _carry()
    assert torch.nonzero(transport_frames(target, mask)[0]).flatten().tolist() == [2, 3, 4, 5]


def test_task_success_cases() -> None:
    pred, target, distance, mask = _carry()
    pred[1, -1, 1] += 0.21  # final object 21 cm from the target: fails
    pred[2, -1, 1] += 0.19  # 19 cm: still succeeds
    distance[2, 8] = 1.0  # hands far away after the carry: does not matter
    distance[3, 4] = torch.tensor([0.2, 0.16])  # both hands > 15 cm during transport: fails
    assert task_success(pred, target, distance, mask).tolist() == [1.0, 0.0, 1.0, 0.0]
