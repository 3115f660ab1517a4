"""Canonical frame of a window: the world -> canonical rigid transform and its application to points and rotations.

``canonical = canon_rot @ world + canon_trans`` with ``canon_rot`` a rotation about z (gravity stays along z).
The default heading rule, ``"root_x"``, is the released code's (lijiaman/chois_release ``manip/lafan1/utils.py``,
``rotate_at_frame_w_obj`` with ``floor_z=True``, then ``CanoObjectTrajDataset.process_window_data``): rotate about
z so that the xy part of ``R_root(frame 0) e_x`` points along +x, then translate so that the frame-0 *translation*
``trans = root joint + trans2joint`` has x = y = 0, i.e. the frame-0 root joint lands at ``-trans2joint`` in x, y
(z kept). ``"left_hip"`` is an alternative: the frame-0 direction root -> left hip, projected on xy, along +x, and
the frame-0 root joint at x = y = 0. Because ``canon_rot`` is a rotation about z, the first two rows of
``canon_rot @ G`` only depend on the first two rows of ``G``, so 6D rotations are canonicalised directly.
"""

from __future__ import annotations

from typing import Literal

import torch

from mamihoi.body.rotations import rotation_z
from mamihoi.body.skeleton import LEFT_HIP, PELVIS

__all__ = [
    "canonical_transform", "to_canonical", "from_canonical", "rotations_to_canonical", "rotations_from_canonical",
    "left_multiply",
]


def canonical_transform(
    joints0: torch.Tensor, root_rot6d0: torch.Tensor | None = None, trans2joint: torch.Tensor | None = None, *,
    heading: Literal["root_x", "left_hip"] = "root_x",
) -> tuple[torch.Tensor, torch.Tensor]:
    """World -> canonical transform of N windows: ``canon_rot [N, 3, 3]`` (a rotation about z), ``canon_trans [N, 3]``.

    Args:
        joints0: ``[N, 24, 3]`` frame-0 joints, metres.
        root_rot6d0: ``[N, 6]`` frame-0 global root rotation, 6D (first two rows); needed for ``"root_x"``.
        trans2joint: ``[N, 3]`` per-window ``trans - root joint`` offsets, metres; needed for ``"root_x"``.
        heading: ``"root_x"``: yaw of ``R_root e_x`` (its xy part ``(R[0,0], R[1,0])``) onto +x, frame-0 root joint
            to ``-trans2joint`` in x, y; ``"left_hip"``: root -> left hip onto +x, root joint to x = y = 0.
    """
    root = joints0[:, PELVIS]
    if heading == "root_x":
        if root_rot6d0 is None or trans2joint is None:
            raise ValueError("canonical_transform: heading='root_x' needs root_rot6d0 [N, 6] and trans2joint [N, 3]")
        direction = torch.stack([root_rot6d0[:, 0], root_rot6d0[:, 3]], dim=-1).to(joints0.dtype)
        target_xy = -trans2joint[:, :2].to(joints0.dtype)
    elif heading == "left_hip":
        direction = (joints0[:, LEFT_HIP] - root)[:, :2]
        target_xy = torch.zeros_like(root[:, :2])
    else:
        raise ValueError(f"canonical_transform: heading must be 'root_x' or 'left_hip', got {heading!r}")
    angle = torch.atan2(direction[:, 1], direction[:, 0])
    rot = rotation_z(-angle)
    rotated_root = (rot @ root[:, :, None])[..., 0]
    trans = torch.cat([target_xy - rotated_root[:, :2], torch.zeros_like(angle)[:, None]], dim=-1)
    return rot, trans


def to_canonical(points: torch.Tensor, canon_rot: torch.Tensor, canon_trans: torch.Tensor) -> torch.Tensor:
    """World points ``[N, ..., 3]`` -> canonical, with ``canon_rot [N,3,3]``, ``canon_trans [N,3]``.

    One batched GEMM over the flattened middle dims (much faster than N x ... tiny 3x3 products).
    """
    flat = points.reshape(points.shape[0], -1, 3)
    rot, trans = canon_rot.to(points.dtype), canon_trans.to(points.dtype)
    return torch.baddbmm(trans[:, None, :], flat, rot.transpose(1, 2)).reshape(points.shape)


def from_canonical(points: torch.Tensor, canon_rot: torch.Tensor, canon_trans: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`to_canonical`: ``world = canon_rot^T (p - canon_trans)``."""
    flat = points.reshape(points.shape[0], -1, 3) - canon_trans.to(points.dtype)[:, None, :]
    return torch.bmm(flat, canon_rot.to(points.dtype)).reshape(points.shape)


def left_multiply(rot: torch.Tensor, matrices: torch.Tensor) -> torch.Tensor:
    """``rot[n] @ matrices[n, k]`` for ``rot [N, r, c]``, ``matrices [N, ..., c, 3]`` -> ``[N, ..., r, 3]``."""
    N, r, c = rot.shape
    lead = matrices.shape[1:-2]
    cols = matrices.reshape(N, -1, c, 3).permute(0, 2, 1, 3).reshape(N, c, -1)  # [N, c, K*3]
    out = torch.bmm(rot.to(matrices.dtype), cols).reshape(N, r, -1, 3).permute(0, 2, 1, 3)
    return out.reshape(N, *lead, r, 3)


def rotations_to_canonical(rot: torch.Tensor, canon_rot: torch.Tensor) -> torch.Tensor:
    """World rotations ``[N, ..., 3, 3]`` -> canonical: ``canon_rot @ rot``."""
    return left_multiply(canon_rot, rot)


def rotations_from_canonical(rot: torch.Tensor, canon_rot: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`rotations_to_canonical`: ``canon_rot^T @ rot``."""
    return left_multiply(canon_rot.transpose(1, 2), rot)
