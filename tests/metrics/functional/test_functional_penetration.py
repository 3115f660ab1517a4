"""P_hand at known depths inside a box (analytic SDF grid), both reductions, and the released rotation bug."""

from __future__ import annotations

import math

import pytest
import torch

from mamihoi.body.rotations import axis_angle_to_matrix, rotation_z
from mamihoi.metrics.functional import hand_penetration, world_to_object


def test_paper_sums_and_reference_averages_the_negative_distances() -> None:
    sdf = torch.tensor([[[-0.02, 0.01, -0.01], [0.0, 0.0, 0.0], [-0.03, -0.03, 0.3]]], dtype=torch.float64)
    mask = torch.tensor([[True, True, False]])
    paper = hand_penetration(sdf, mask, reduction="paper")
    reference = hand_penetration(sdf, mask, reduction="reference")
    torch.testing.assert_close(paper, torch.tensor([0.03 / 2], dtype=torch.float64))
    torch.testing.assert_close(reference, torch.tensor([0.03 / 6], dtype=torch.float64))
    with pytest.raises(ValueError, match="reduction"):
        hand_penetration(sdf, mask, reduction="sum")  # type: ignore[arg-type]


def _query(boxes, world: torch.Tensor, rot: torch.Tensor, com: torch.Tensor, scale: float, bug: bool) -> torch.Tensor:
    mean = boxes.rest_means[:1].double()
    rest = world_to_object(world, com, rot, torch.tensor([scale], dtype=torch.float64), vertex_mean=mean,
                           released_rotation_bug=bug)
    return boxes.sdf(rest.reshape(1, -1, 3).float(), torch.tensor([0])).double().reshape(world.shape[:3]) * scale


def test_known_depth_inside_a_rotated_scaled_box(boxes) -> None:
    scale = 1.5
    mean = boxes.rest_means[0].double()
    # 2 cm and 5 cm (rest units) below the +z face (half height 0.1), 3 cm outside the +x face
    rest = mean + torch.tensor([[0.0, 0.0, 0.08], [0.0, 0.0, 0.05], [0.23, 0.0, 0.0]], dtype=torch.float64)
    rot = axis_angle_to_matrix(torch.tensor([0.4, 0.9, -0.2], dtype=torch.float64)).expand(1, 1, 3, 3)
    com = torch.tensor([[[1.0, 2.0, 0.5]]], dtype=torch.float64)
    world = (com[0, 0] + scale * (rest - mean) @ rot[0, 0].T)[None, None]
    sdf = _query(boxes, world, rot, com, scale, bug=False)
    torch.testing.assert_close(sdf[0, 0], torch.tensor([-0.02, -0.05, 0.03], dtype=torch.float64) * scale,
                               rtol=0, atol=1e-6)
    mask = torch.ones(1, 1, dtype=torch.bool)
    paper = hand_penetration(sdf, mask)
    assert paper.item() == pytest.approx(0.07 * scale, abs=1e-6)
    # the released mapping R (p - c) reads the SDF at the wrong place for this rotation
    buggy = hand_penetration(_query(boxes, world, rot, com, scale, bug=True), mask)
    assert abs(buggy.item() - paper.item()) > 1e-3


def test_rotation_bug_is_harmless_for_identity_and_doubles_the_angle_about_z(boxes) -> None:
    mean = boxes.rest_means[0].double()
    rest = mean + torch.tensor([[0.15, 0.0, 0.0]], dtype=torch.float64)
    angle = math.pi / 2
    rot = rotation_z(torch.tensor(angle, dtype=torch.float64)).expand(1, 1, 3, 3)
    com = torch.zeros(1, 1, 3, dtype=torch.float64)
    world = ((rest - mean) @ rot[0, 0].T)[None, None]
    good = _query(boxes, world, rot, com, 1.0, bug=False)
    bad = _query(boxes, world, rot, com, 1.0, bug=True)
    torch.testing.assert_close(good, torch.tensor([[[-0.05]]], dtype=torch.float64), rtol=0, atol=1e-6)
    # with R instead of R^T the point lands rotated by 2 * 90 degrees: on the -x side, also 5 cm deep
    torch.testing.assert_close(bad, good, rtol=0, atol=1e-6)
    eye = torch.eye(3, dtype=torch.float64).expand(1, 1, 3, 3)
    torch.testing.assert_close(_query(boxes, rest[None, None] - mean, eye, com, 1.0, True),
                               _query(boxes, rest[None, None] - mean, eye, com, 1.0, False))
