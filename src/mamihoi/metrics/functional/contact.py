"""Hand-object contact (paper Appendix B.4): distances, contact frames, precision / recall / F1 / C%.

Two definitions share this code, they differ only in the hand points and the threshold:
- paper: any hand point (SMPL-X hand vertices, or proxy points) within 4 mm of an object vertex;
- reference code: a middle-finger joint (22 / 23) within 5 cm of an object vertex.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mamihoi.body import skeleton as S
from mamihoi.metrics.functional._checks import check_finite, check_float, check_mask, check_scale, zero_padding
from mamihoi.metrics.functional._results import PrecisionRecallF1
from mamihoi.metrics.functional.geometry import (
    DEFAULT_CHUNK_ELEMENTS,
    NearestBackend,
    nearest_vertex_distance,
    world_to_object,
)

PAPER_CONTACT_THRESHOLD = 0.004
REFERENCE_CONTACT_THRESHOLD = 0.05
MIDDLE_FINGER_JOINTS: tuple[int, int] = (S.LEFT_MIDDLE, S.RIGHT_MIDDLE)


def _check_distance_inputs(
    hand_points: Tensor,
    object_com: Tensor,
    object_rot: Tensor,
    object_scale: Tensor,
    vertices: Tensor,
    mask: Tensor,
    vertex_mask: Tensor | None,
) -> None:
    check_float("hand_points", hand_points, (None, None, 3), batch_dims=2)
    batch, frames = hand_points.shape[:2]
    check_float("object_com", object_com, (3,), batch_dims=2)
    check_float("object_rot", object_rot, (3, 3), batch_dims=2)
    check_float("vertices", vertices, (None, 3), batch_dims=1)
    for name, x in (("object_com", object_com), ("object_rot", object_rot)):
        if tuple(x.shape[:2]) != (batch, frames):
            raise ValueError(f"{name}: expected leading shape [{batch}, {frames}], got {list(x.shape[:2])}")
    if vertices.shape[0] != batch:
        raise ValueError(f"vertices: expected batch {batch}, got {vertices.shape[0]}")
    if vertex_mask is not None and tuple(vertex_mask.shape) != tuple(vertices.shape[:2]):
        raise ValueError(f"vertex_mask: expected shape {list(vertices.shape[:2])}, got {list(vertex_mask.shape)}")
    check_scale("object_scale", object_scale, batch)
    check_mask(mask, batch, frames)
    for name, x in (("hand_points", hand_points), ("object_com", object_com), ("object_rot", object_rot)):
        check_finite(name, x, mask)


def hand_object_distance(
    hand_points: Tensor,
    object_com: Tensor,
    object_rot: Tensor,
    object_scale: Tensor,
    vertices: Tensor,
    mask: Tensor,
    *,
    vertex_mask: Tensor | None = None,
    object_index: Tensor | None = None,
    max_distance: float | None = None,
    backend: NearestBackend = "auto",
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
    validate_args: bool = True,
) -> Tensor:
    """Per frame and hand, the distance from the hand's closest point to the closest object vertex.

    The object's vertex in a frame is ``c + s R (v - m)``, with ``c`` the object centre of mass (the posed
    vertex mean) and ``m`` the mean of the real rest vertices, which this function takes itself: pass the rest
    vertices as :meth:`mamihoi.data.objects.ObjectLibrary.padded_vertices` returns them (centred ones work
    too, their mean is 0). Computed in the object's rest frame (``R^T (p - c) / s``) and scaled back by ``s``,
    which is exact for a similarity transform. Padded frames are skipped and return 0.

    Args:
        hand_points: ``[B, T, H, P, 3]`` world points (H hands, P points each), metres.
        object_com: ``[B, T, 3]``; object_rot: ``[B, T, 3, 3]`` rest -> frame; object_scale: ``[B]``.
        vertices: ``[B, V, 3]`` rest vertices (zero-padded), object units, any offset.
        mask: ``[B, T]`` bool prefix mask.
        vertex_mask: ``[B, V]`` bool, True on real vertices.
        object_index: ``[B]`` object ids (sequences with the same id share vertices), to build one k-d tree
            per object; optional.
        max_distance: metres; distances at or beyond it are returned as ``inf`` (faster when only a contact
            decision is needed). ``None``: every distance exact.
        backend: nearest-vertex search, see :func:`~mamihoi.metrics.functional.geometry.nearest_vertex_distance`.
        validate_args: check shapes, dtypes, the mask, scales and finiteness.

    Returns:
        ``[B, T, H]`` metres.
    """
    if validate_args:
        _check_distance_inputs(hand_points, object_com, object_rot, object_scale, vertices, mask, vertex_mask)
    batch, frames, hands, per_hand, _ = hand_points.shape
    lengths = mask.sum(dim=1)
    vertices = vertices.to(hand_points)
    weights = (torch.ones_like(vertices[..., 0]) if vertex_mask is None else vertex_mask.to(vertices))[..., None]
    vertices = vertices - (vertices * weights).sum(dim=1, keepdim=True) / weights.sum(dim=1, keepdim=True)
    rot = zero_padding(object_rot, mask)
    local = world_to_object(
        zero_padding(hand_points, mask).reshape(batch, frames, hands * per_hand, 3),
        zero_padding(object_com, mask),
        rot,
        object_scale,
    )
    # gather the valid frames of each sequence into one point list per sequence: [B, Tmax * H * P, 3]
    max_len = int(lengths.max()) if batch > 0 else 0
    local = local[:, :max_len].reshape(batch, -1, 3)
    bound = None if max_distance is None else float(max_distance) / object_scale.detach().double()
    dist = nearest_vertex_distance(
        local, vertices, vertex_mask, groups=object_index, max_distance=bound, backend=backend,
        chunk_elements=chunk_elements,
    )
    dist = dist.reshape(batch, max_len, hands, per_hand).amin(dim=-1) * object_scale[:, None, None]
    out = dist.new_zeros(batch, frames, hands)
    out[:, :max_len] = dist
    return torch.where(mask[:, :, None], out, torch.zeros_like(out))


def contact_frames(distance: Tensor, mask: Tensor, threshold: float) -> Tensor:
    """A frame is in contact when any hand is strictly closer than ``threshold``.

    Args:
        distance: ``[B, T, H]`` hand-object distances, metres.
        mask: ``[B, T]`` bool.

    Returns:
        ``[B, T]`` bool (False on padding).
    """
    return (distance < threshold).any(dim=-1) & mask


def contact_counts(pred_contact: Tensor, target_contact: Tensor, mask: Tensor) -> dict[str, Tensor]:
    """Per-sequence frame counts: true/false positives, false negatives, predicted-contact and valid frames.

    Args:
        pred_contact, target_contact, mask: ``[B, T]`` bool.

    Returns:
        dict of ``[B]`` long tensors: ``tp``, ``fp``, ``fn``, ``pred``, ``frames``.
    """
    if pred_contact.shape != target_contact.shape or pred_contact.shape != mask.shape:
        raise ValueError(
            f"pred_contact, target_contact and mask must share a shape, got {list(pred_contact.shape)}, "
            f"{list(target_contact.shape)} and {list(mask.shape)}"
        )
    pred = pred_contact & mask
    gt = target_contact & mask
    return {
        "tp": (pred & gt).sum(dim=1),
        "fp": (pred & ~gt).sum(dim=1),
        "fn": (~pred & gt).sum(dim=1),
        "pred": pred.sum(dim=1),
        "frames": mask.sum(dim=1),
    }


def precision_recall_f1(tp: Tensor, fp: Tensor, fn: Tensor) -> PrecisionRecallF1:
    """Precision, recall and F1 from counts (any matching shapes); each is 0 where its denominator is 0.

    F1 is the harmonic mean of the precision and recall values (0 when both are 0), as in the reference code.
    """
    tp, fp, fn = (x.to(torch.float64) for x in (tp, fp, fn))
    precision = torch.where(tp + fp > 0, tp / (tp + fp).clamp(min=1), torch.zeros_like(tp))
    recall = torch.where(tp + fn > 0, tp / (tp + fn).clamp(min=1), torch.zeros_like(tp))
    denom = precision + recall
    f1 = torch.where(denom > 0, 2 * precision * recall / denom.clamp(min=1e-300), torch.zeros_like(tp))
    return PrecisionRecallF1(precision, recall, f1)


def contact_percentage(pred_contact: Tensor, mask: Tensor) -> Tensor:
    """C%: per-sequence fraction of valid frames with predicted contact, ``[B]`` in [0, 1]."""
    counts = mask.sum(dim=1).clamp(min=1).to(torch.float64)
    return (pred_contact & mask).sum(dim=1).to(torch.float64) / counts
