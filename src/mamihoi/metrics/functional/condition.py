"""Condition matching (paper Appendix B.2): how well the object follows the sparse waypoints.

All inputs are in the same frame (world or canonical), metres; outputs are per sequence, metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.metrics.functional._checks import check_finite, check_float, check_mask, check_same_shape
from mamihoi.metrics.functional._results import MaskedValue, StartEnd



def _checked(pred_com: Tensor, target_com: Tensor, mask: Tensor, validate_args: bool) -> Tensor:
    if not validate_args:
        return mask.sum(dim=1)
    check_float("pred_com", pred_com, (3,), batch_dims=2)
    check_same_shape("pred_com", pred_com, "target_com", target_com)
    lengths = check_mask(mask, pred_com.shape[0], pred_com.shape[1])
    check_finite("pred_com", pred_com, mask)
    check_finite("target_com", target_com, mask)
    return lengths


def object_start_end_error(
    pred_com: Tensor, target_com: Tensor, mask: Tensor, *, validate_args: bool = True
) -> StartEnd:
    """Ts and Te: Euclidean object-COM error at the first and at the last valid frame.

    Args:
        pred_com, target_com: ``[B, T, 3]`` object centre of mass, metres.
        mask: ``[B, T]`` bool, valid frames (a prefix of each sequence).
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).

    Returns:
        :class:`StartEnd` ``(start [B], end [B])`` in metres.
    """
    lengths = _checked(pred_com, target_com, mask, validate_args)
    batch = torch.arange(pred_com.shape[0], device=pred_com.device)
    start = torch.linalg.vector_norm(pred_com[:, 0] - target_com[:, 0], dim=-1)
    last = lengths - 1
    end = torch.linalg.vector_norm(pred_com[batch, last] - target_com[batch, last], dim=-1)
    return StartEnd(start, end)


def waypoint_xy_error(
    pred_com: Tensor,
    target_com: Tensor,
    mask: Tensor,
    *,
    frames: Sequence[int] = WAYPOINT_FRAMES,
    validate_args: bool = True,
) -> MaskedValue:
    """Txy: mean horizontal (xy) object-COM error over the waypoint frames that lie inside the valid length.

    Args:
        pred_com, target_com: ``[B, T, 3]`` metres.
        mask: ``[B, T]`` bool prefix mask.
        frames: the waypoint frame indices (default :data:`mamihoi.format.protocol.WAYPOINT_FRAMES`).
        validate_args: check the inputs (see :func:`object_start_end_error`).

    Returns:
        :class:`MaskedValue` ``(value [B] metres, valid [B] bool)``; ``valid`` is False (and the error 0)
        for a sequence too short to contain any waypoint frame.
    """
    lengths = _checked(pred_com, target_com, mask, validate_args)
    if len(frames) == 0:
        raise ValueError("frames: expected at least one waypoint frame index")
    index = torch.as_tensor(list(frames), dtype=torch.long, device=pred_com.device)
    if bool((index < 0).any()):
        raise ValueError(f"frames: indices must be >= 0, got {list(frames)}")
    inside = index[None, :] < lengths[:, None]  # [B, K]
    safe = index.clamp(max=pred_com.shape[1] - 1)
    diff = (pred_com[:, safe, :2] - target_com[:, safe, :2]).nan_to_num()
    dist = torch.linalg.vector_norm(diff, dim=-1)  # [B, K]
    count = inside.sum(dim=1)
    total = torch.where(inside, dist, torch.zeros_like(dist)).sum(dim=1)
    error = total / count.clamp(min=1)
    return MaskedValue(error, count > 0)
