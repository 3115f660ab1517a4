"""Motion quality of the feet (paper Appendix B.3): foot sliding FS, foot height Hfeet, floor estimation.

Joint indices follow ``mamihoi.body.skeleton``: ankles 7/8, toes ("feet") 10/11. z is up, metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from mamihoi.metrics.functional._checks import check_finite, check_float, check_mask, zero_padding

ANKLE_JOINTS: tuple[int, int] = (7, 8)
TOE_JOINTS: tuple[int, int] = (10, 11)
SLIDING_JOINTS: tuple[int, ...] = (7, 8, 10, 11)
SLIDING_HEIGHTS: tuple[float, ...] = (0.08, 0.08, 0.04, 0.04)
STATIC_TOE_STEP = 0.005  # metres per frame (0.15 m/s at 30 fps), the reference's static-foot threshold
FLOOR_QUANTILE = 0.1


def _checked_joints(joints: Tensor, mask: Tensor, validate_args: bool) -> Tensor:
    if not validate_args:
        return mask.sum(dim=1)
    check_float("joints", joints, (None, 3), batch_dims=2)
    lengths = check_mask(mask, joints.shape[0], joints.shape[1])
    check_finite("joints", joints, mask)
    return lengths


def _floor_tensor(floor_height: Tensor | float, joints: Tensor) -> Tensor:
    floor = torch.as_tensor(floor_height, dtype=joints.dtype, device=joints.device)
    if floor.dim() == 0:
        floor = floor.expand(joints.shape[0])
    if tuple(floor.shape) != (joints.shape[0],):
        raise ValueError(f"floor_height: expected a float or shape [{joints.shape[0]}], got {list(floor.shape)}")
    if not bool(torch.isfinite(floor).all()):
        raise ValueError("floor_height: must be finite")
    return floor


def estimate_floor_height(
    joints: Tensor,
    mask: Tensor,
    *,
    toe_joints: Sequence[int] = TOE_JOINTS,
    static_step: float = STATIC_TOE_STEP,
    quantile: float = FLOOR_QUANTILE,
    validate_args: bool = True,
) -> Tensor:
    """Per-sequence floor height from the heights of static toes.

    A toe sample at frame t is *static* when the toe moves less than ``static_step`` metres to frame t + 1
    (the last valid frame reuses the step into it). The floor is the ``quantile`` (default 10th percentile,
    linear interpolation) of the z of all static samples of both toes. A sequence with no static sample
    (or a single frame) gets floor 0, as in the reference code.

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).

    Returns:
        ``[B]`` floor heights, metres.
    """
    lengths = _checked_joints(joints, mask, validate_args)
    if not 0.0 <= quantile <= 1.0:
        raise ValueError(f"quantile: expected a value in [0, 1], got {quantile}")
    toes = zero_padding(joints[:, :, list(toe_joints)], mask)  # [B, T, 2, 3]
    frames = joints.shape[1]
    if frames < 2:
        return torch.zeros(joints.shape[0], dtype=joints.dtype, device=joints.device)
    step = torch.linalg.vector_norm(toes[:, 1:] - toes[:, :-1], dim=-1)  # [B, T-1, 2]
    # the step out of frame t, and for the last valid frame the step into it
    t = torch.arange(frames, device=joints.device)
    src = torch.minimum(t[None, :], (lengths - 2).clamp(min=0)[:, None]).clamp(max=frames - 2)
    step_full = torch.gather(step, 1, src[:, :, None].expand(-1, -1, step.shape[-1]))  # [B, T, 2]
    static = (step_full < static_step) & mask[:, :, None] & (lengths >= 2)[:, None, None]
    heights = torch.where(static, toes[..., 2], torch.full_like(toes[..., 2], float("nan")))
    floor = torch.nanquantile(heights.reshape(joints.shape[0], -1), quantile, dim=1)
    return torch.nan_to_num(floor, nan=0.0)


def foot_sliding(
    joints: Tensor,
    mask: Tensor,
    floor_height: Tensor | float,
    *,
    foot_joints: Sequence[int] = SLIDING_JOINTS,
    height_thresholds: Sequence[float] = SLIDING_HEIGHTS,
    validate_args: bool = True,
) -> Tensor:
    """FS: height-weighted horizontal sliding of the feet, averaged over the four foot joints.

    Per joint with threshold H, over the consecutive valid frame pairs (t, t+1) where the height above the
    floor h_t < H: sum |xy_{t+1} - xy_t| * (2 - 2^(h_t / H)), divided by the number of valid frames T.

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).
        floor_height: a float or ``[B]`` metres.

    Returns:
        ``[B]`` metres per frame (x100 for the paper's cm).
    """
    lengths = _checked_joints(joints, mask, validate_args)
    if len(foot_joints) != len(height_thresholds) or len(foot_joints) == 0:
        raise ValueError("foot_joints and height_thresholds must be non-empty and of equal length")
    floor = _floor_tensor(floor_height, joints)
    feet = zero_padding(joints[:, :, list(foot_joints)], mask)  # [B, T, F, 3]
    thresholds = torch.as_tensor(list(height_thresholds), dtype=joints.dtype, device=joints.device)
    height = feet[:, :-1, :, 2] - floor[:, None, None]  # h_t, [B, T-1, F]
    step = torch.linalg.vector_norm(feet[:, 1:, :, :2] - feet[:, :-1, :, :2], dim=-1)
    pair_valid = mask[:, 1:, None]  # both frames valid for a prefix mask
    sliding = (step * (2.0 - torch.pow(2.0, height / thresholds))).abs()
    sliding = torch.where(pair_valid & (height < thresholds), sliding, torch.zeros_like(sliding))
    per_joint = sliding.sum(dim=1) / lengths[:, None].to(joints.dtype)  # [B, F]
    return per_joint.mean(dim=1)


def foot_height(
    joints: Tensor,
    mask: Tensor,
    floor_height: Tensor | float,
    *,
    foot_joints: Sequence[int] = TOE_JOINTS,
    validate_args: bool = True,
) -> Tensor:
    """Hfeet: mean height of the toe joints above the floor over valid frames (negative below the floor).

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).
        floor_height: a float or ``[B]`` metres.

    Returns:
        ``[B]`` metres.
    """
    lengths = _checked_joints(joints, mask, validate_args)
    floor = _floor_tensor(floor_height, joints)
    z = zero_padding(joints[:, :, list(foot_joints), 2], mask) - floor[:, None, None]  # [B, T, F]
    z = torch.where(mask[:, :, None], z, torch.zeros_like(z))
    return z.sum(dim=(1, 2)) / (lengths.to(joints.dtype) * len(foot_joints))
