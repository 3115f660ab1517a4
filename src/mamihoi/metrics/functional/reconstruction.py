"""Ground-truth difference metrics (paper Appendix B.5): MPJPE, root and object translation, rotation error.

Every function returns a per-sequence mean over valid frames, ``[B]``; positions in metres. ``validate_args``
(default True) checks shapes, dtypes, the mask and finiteness; skip it only for pre-validated inputs.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mamihoi.metrics.functional._checks import check_finite, check_float, check_mask, check_same_shape, zero_padding


def _frame_mean(per_frame: Tensor, mask: Tensor) -> Tensor:
    per_frame = torch.where(mask, per_frame, torch.zeros((), dtype=per_frame.dtype, device=per_frame.device))
    return per_frame.sum(dim=1) / mask.sum(dim=1).clamp(min=1).to(per_frame.dtype)


def _checked(
    name: str, pred: Tensor, target: Tensor, mask: Tensor, trailing: tuple[int | None, ...], validate_args: bool
) -> None:
    if not validate_args:
        return
    check_float(f"pred_{name}", pred, trailing, batch_dims=2)
    check_same_shape(f"pred_{name}", pred, f"target_{name}", target)
    check_mask(mask, pred.shape[0], pred.shape[1])
    check_finite(f"pred_{name}", pred, mask)
    check_finite(f"target_{name}", target, mask)


def mpjpe(
    pred_joints: Tensor, target_joints: Tensor, mask: Tensor, *, root_joint: int = 0, validate_args: bool = True
) -> Tensor:
    """Root-relative mean per-joint position error over all joints (the root itself contributes 0).

    Args:
        pred_joints, target_joints: ``[B, T, J, 3]`` metres.
        mask: ``[B, T]`` bool prefix mask.

    Returns:
        ``[B]`` metres.
    """
    _checked("joints", pred_joints, target_joints, mask, (None, 3), validate_args)
    pred = zero_padding(pred_joints, mask)
    target = zero_padding(target_joints, mask)
    pred = pred - pred[:, :, root_joint : root_joint + 1]
    target = target - target[:, :, root_joint : root_joint + 1]
    return _frame_mean(torch.linalg.vector_norm(pred - target, dim=-1).mean(dim=-1), mask)


def translation_error(
    pred_position: Tensor, target_position: Tensor, mask: Tensor, *, validate_args: bool = True
) -> Tensor:
    """Mean Euclidean distance between two trajectories (Troot with the root joint, Tobj with the object COM).

    Args:
        pred_position, target_position: ``[B, T, 3]`` metres.
        mask: ``[B, T]`` bool prefix mask.

    Returns:
        ``[B]`` metres.
    """
    _checked("position", pred_position, target_position, mask, (3,), validate_args)
    diff = zero_padding(pred_position, mask) - zero_padding(target_position, mask)
    return _frame_mean(torch.linalg.vector_norm(diff, dim=-1), mask)


def rotation_error(pred_rot: Tensor, target_rot: Tensor, mask: Tensor, *, validate_args: bool = True) -> Tensor:
    """Mean Frobenius norm ``||R_pred R_gt^T - I||_F`` (= 2 sqrt(2) sin(theta / 2) for a relative angle theta).

    ``R_gt^T`` stands for ``R_gt^-1``: both inputs are rotation matrices.

    Args:
        pred_rot, target_rot: ``[B, T, 3, 3]``.
        mask: ``[B, T]`` bool prefix mask.

    Returns:
        ``[B]`` (dimensionless, in [0, 2 sqrt(2)]).
    """
    _checked("rot", pred_rot, target_rot, mask, (3, 3), validate_args)
    relative = zero_padding(pred_rot, mask) @ zero_padding(target_rot, mask).transpose(-1, -2)
    eye = torch.eye(3, dtype=relative.dtype, device=relative.device)
    return _frame_mean(torch.linalg.matrix_norm(relative - eye, ord="fro"), mask)
