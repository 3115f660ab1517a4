"""D_hand and the heuristic task success rate on hand-made trajectories."""

from __future__ import annotations

import torch

from mamihoi.metrics.functional import hand_distance_on_contact, task_success, transport_frames


def test_hand_distance_on_ground_truth_contact_frames() -> None:
    distance = torch.tensor([[[0.02, 0.5], [0.3, 0.04], [0.1, 0.1], [9.0, 9.0]]], dtype=torch.float64)
    contact = torch.tensor([[True, True, False, True]])
    mask = torch.tensor([[True, True, True, False]])
    value, valid = hand_distance_on_contact(distance, contact, mask)
    torch.testing.assert_close(value, torch.tensor([0.03], dtype=torch.float64))
    assert valid.tolist() == [True]
    value, valid = hand_distance_on_contact(distance, torch.zeros_like(contact), mask)
    assert valid.tolist() == [False] and value.item() == 0.0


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
