"""Contact decisions at known distances from a box face, and the precision / recall / F1 conventions."""

from __future__ import annotations

import pytest
import torch

from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.metrics.functional import contact_counts, contact_frames, hand_object_distance, precision_recall_f1

FACE_CENTRE = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)  # +z face centre of the centred small box


def _posed_points(rest_offsets: list[float], scale: float) -> tuple[torch.Tensor, ...]:
    """Hand points at rest-frame distances (metres / s) outside the +z face, in a rotated, scaled world pose."""
    frames = len(rest_offsets)
    rest = FACE_CENTRE + torch.tensor(rest_offsets, dtype=torch.float64)[:, None] * torch.tensor([0.0, 0.0, 1.0])
    rot = axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.7], dtype=torch.float64)).expand(1, frames, 3, 3)
    com = torch.tensor([0.4, -0.2, 0.9], dtype=torch.float64).expand(1, frames, 3)
    world = com[0] + scale * rest @ rot[0, 0].T  # [T, 3]
    hands = world[None, :, None, None, :].expand(1, frames, 2, 1, 3).clone()
    hands[:, :, 1] += 1.0  # the other hand is far away
    return hands, com.clone(), rot.clone(), torch.tensor([scale], dtype=torch.float64)


@pytest.mark.parametrize(("threshold", "below", "above"), [(0.004, 0.0039, 0.0041), (0.05, 0.049, 0.051)])
def test_contact_on_both_sides_of_the_threshold(boxes, threshold: float, below: float, above: float) -> None:
    scale = 1.25
    vertices, vertex_mask = boxes.padded_vertices(torch.tensor([0]))
    centred = (vertices - vertices.mean(dim=1, keepdim=True)).double()
    hands, com, rot, s = _posed_points([below / scale, above / scale, 0.0], scale)
    mask = torch.ones(1, 3, dtype=torch.bool)
    dist = hand_object_distance(hands, com, rot, s, centred, mask, vertex_mask=vertex_mask)
    torch.testing.assert_close(dist[0, :, 0], torch.tensor([below, above, 0.0], dtype=torch.float64))
    assert contact_frames(dist, mask, threshold).tolist() == [[True, False, True]]


def test_distances_take_the_library_rest_vertices_as_they_are(boxes) -> None:
    """``ObjectLibrary.padded_vertices`` hands out raw rest vertices (offset: the box's mean is not 0) and pads
    a smaller object with zeros; the distance must equal the brute-force distance to the posed vertices
    ``c + s R (v - m)`` (m the real vertices' mean; ``mamihoi.format.batch.HOIMotion``'s object pose) whether
    the vertices come raw or centred."""
    index = torch.tensor([0, 1])
    vertices, vertex_mask = boxes.padded_vertices(index)
    # zero padding as the library pads a smaller object (both boxes here have the same vertex count)
    vertices = torch.cat([vertices, torch.zeros(2, 7, 3)], dim=1)
    vertex_mask = torch.cat([vertex_mask, torch.zeros(2, 7, dtype=torch.bool)], dim=1)
    gen = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(torch.randn(2, 4, 3, generator=gen, dtype=torch.float64))
    com = torch.randn(2, 4, 3, generator=gen, dtype=torch.float64)
    scale = torch.tensor([0.8, 1.3], dtype=torch.float64)
    hands = com[:, :, None, None, :] + 0.2 * torch.randn(2, 4, 2, 5, 3, generator=gen, dtype=torch.float64)
    mask = torch.ones(2, 4, dtype=torch.bool)
    expected = torch.empty(2, 4, 2, dtype=torch.float64)
    for b in range(2):
        real = vertices[b][vertex_mask[b]].double()
        for t in range(4):
            posed = com[b, t] + scale[b] * (real - real.mean(0)) @ rot[b, t].T
            expected[b, t] = torch.cdist(hands[b, t].reshape(-1, 3), posed).min(dim=1).values.reshape(2, 5).amin(1)
    raw = hand_object_distance(hands, com, rot, scale, vertices.double(), mask, vertex_mask=vertex_mask)
    torch.testing.assert_close(raw, expected)
    weights = vertex_mask[..., None].double()
    mean = (vertices.double() * weights).sum(1, keepdim=True) / weights.sum(1, keepdim=True)
    centred = (vertices.double() - mean) * weights
    torch.testing.assert_close(hand_object_distance(hands, com, rot, scale, centred, mask, vertex_mask=vertex_mask),
                               expected)


def test_padded_frames_are_never_in_contact(boxes) -> None:
    vertices, _ = boxes.padded_vertices(torch.tensor([0]))
    centred = (vertices - vertices.mean(dim=1, keepdim=True)).double()
    hands, com, rot, s = _posed_points([0.0, 0.0], 1.0)
    hands[:, 1] = float("nan")
    mask = torch.tensor([[True, False]])
    dist = hand_object_distance(hands, com, rot, s, centred, mask)
    assert contact_frames(dist, mask, 0.004).tolist() == [[True, False]]


def test_precision_recall_f1_with_zero_denominators() -> None:
    pred = torch.tensor([[1, 1, 0, 0], [0, 0, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    gt = torch.tensor([[1, 0, 1, 0], [1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    mask = torch.ones(4, 4, dtype=torch.bool)
    counts = contact_counts(pred, gt, mask)
    assert counts["tp"].tolist() == [1, 0, 0, 0] and counts["fp"].tolist() == [1, 0, 2, 0]
    assert counts["fn"].tolist() == [1, 2, 0, 0] and counts["pred"].tolist() == [2, 0, 2, 0]
    precision, recall, f1 = precision_recall_f1(counts["tp"], counts["fp"], counts["fn"])
    assert precision.tolist() == [0.5, 0.0, 0.0, 0.0]
    assert recall.tolist() == [0.5, 0.0, 0.0, 0.0]
    assert f1.tolist() == [0.5, 0.0, 0.0, 0.0]
    p, r, f = precision_recall_f1(torch.tensor(3), torch.tensor(1), torch.tensor(3))
    assert (p.item(), r.item()) == (0.75, 0.5) and f.item() == pytest.approx(0.6)


def test_hand_object_distance_checks_its_inputs(boxes) -> None:
    vertices, _ = boxes.padded_vertices(torch.tensor([0]))
    hands, com, rot, s = _posed_points([0.0, 0.0], 1.0)
    mask = torch.ones(1, 2, dtype=torch.bool)
    with pytest.raises(ValueError, match="object_rot: expected shape"):
        hand_object_distance(hands, com, rot[..., :2], s, vertices.double(), mask)
    with pytest.raises(ValueError, match="object scales must be finite and > 0"):
        hand_object_distance(hands, com, rot, -s, vertices.double(), mask)
    with pytest.raises(TypeError, match="bool"):
        hand_object_distance(hands, com, rot, s, vertices.double(), mask.long())
