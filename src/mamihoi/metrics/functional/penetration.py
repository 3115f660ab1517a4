"""Hand penetration P_hand (paper Appendix B.4, Eq. 7) from object signed distances.

The signed distances come from a rest-frame SDF grid (negative inside) queried at the hand points mapped with
``R^T (p - c) / s + m`` and scaled by ``s`` into metres.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from mamihoi.metrics.functional._checks import check_float, check_mask

PenetrationReduction = Literal["paper", "reference"]


def hand_penetration(
    signed_distance: Tensor, mask: Tensor, *, reduction: PenetrationReduction = "paper", validate_args: bool = True
) -> Tensor:
    """Per-sequence penetration depth of the hand points into the object.

    - ``"paper"`` (Eq. 7): mean over valid frames of the *sum* over hand points of ``|min(d, 0)|``;
    - ``"reference"`` (released code): mean over all hand points and valid frames of ``|min(d, 0)|``.

    Args:
        signed_distance: ``[B, T, N]`` metres (N hand points per frame, both hands), negative inside.
        mask: ``[B, T]`` bool prefix mask.
        reduction: ``"paper"`` or ``"reference"``.
        validate_args: check shapes, dtypes, the mask and NaN.

    Returns:
        ``[B]`` metres (x100 for the paper's cm), always >= 0.
    """
    if reduction not in ("paper", "reference"):
        raise ValueError(f"reduction: expected 'paper' or 'reference', got {reduction!r}")
    if validate_args:
        check_float("signed_distance", signed_distance, (None,), batch_dims=2)
        check_mask(mask, signed_distance.shape[0], signed_distance.shape[1])
        if bool((torch.isnan(signed_distance).any(dim=-1) & mask).any()):
            raise ValueError("signed_distance: NaN on a valid frame")
    lengths = mask.sum(dim=1)
    depth = (-signed_distance).clamp(min=0.0)
    per_frame = torch.where(mask, depth.sum(dim=-1), torch.zeros((), dtype=depth.dtype, device=depth.device))
    total = per_frame.sum(dim=1)
    denom = lengths.to(depth.dtype)
    if reduction == "reference":
        denom = denom * max(signed_distance.shape[-1], 1)
    return total / denom
