"""The 24-joint skeleton of FullBodyManipulation: SMPL's 22 body joints + the two middle-finger joints.

Joints 22 (left middle finger) and 23 (right middle finger) are children of the wrists 20 / 21 and carry no
rotation of their own: they take their wrist's global rotation. Joint indices are in depth order (every parent
index is smaller than its children's), so forward kinematics is one pass over the joints.

Rest skeleton convention of :data:`DEFAULT_REST_OFFSETS` (what synthetic data uses): z up, the person faces
**-y**, and their left side is **+x** (root -> left hip points along +x). With z up and the left hip at +x a
right-handed (non-mirrored) body necessarily faces -y; this is also what SMPL's own rest pose (y up, facing +z,
left +x) becomes after the usual y-up -> z-up turn of +90 degrees about x. Records of the real dataset keep
SMPL-X's y-up rest frame in their ``rest_offsets`` (the turn to z-up lives in ``root_orient``); nothing in
mamihoi depends on which rest frame a record uses.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "JOINT_NAMES", "PARENTS", "NUM_JOINTS", "NUM_ROT_JOINTS",
    "PELVIS", "LEFT_HIP", "RIGHT_HIP", "SPINE1", "SPINE2", "SPINE3", "NECK", "HEAD", "LEFT_KNEE", "RIGHT_KNEE",
    "LEFT_ANKLE", "RIGHT_ANKLE", "LEFT_FOOT", "RIGHT_FOOT", "LEFT_COLLAR", "RIGHT_COLLAR", "LEFT_SHOULDER",
    "RIGHT_SHOULDER", "LEFT_ELBOW", "RIGHT_ELBOW",
    "LEFT_WRIST", "RIGHT_WRIST", "LEFT_MIDDLE", "RIGHT_MIDDLE", "HAND_JOINTS", "FOOT_JOINTS",
    "DEFAULT_REST_OFFSETS", "forward_kinematics", "global_to_local", "rest_pose_joints",
]

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_middle", "right_middle",
)
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)
NUM_JOINTS = 24
NUM_ROT_JOINTS = 22

PELVIS, LEFT_HIP, RIGHT_HIP, SPINE1 = 0, 1, 2, 3
LEFT_KNEE, RIGHT_KNEE = 4, 5
SPINE2, SPINE3, NECK, HEAD = 6, 9, 12, 15
LEFT_ANKLE, RIGHT_ANKLE, LEFT_FOOT, RIGHT_FOOT = 7, 8, 10, 11
LEFT_COLLAR, RIGHT_COLLAR, LEFT_SHOULDER, RIGHT_SHOULDER = 13, 14, 16, 17
LEFT_ELBOW, RIGHT_ELBOW, LEFT_WRIST, RIGHT_WRIST = 18, 19, 20, 21
LEFT_MIDDLE, RIGHT_MIDDLE = 22, 23
HAND_JOINTS: tuple[int, ...] = (LEFT_WRIST, RIGHT_WRIST, LEFT_MIDDLE, RIGHT_MIDDLE)
FOOT_JOINTS: tuple[int, ...] = (LEFT_ANKLE, RIGHT_ANKLE, LEFT_FOOT, RIGHT_FOOT)

# Plausible adult proportions (SMPL-like, about 1.70 m tall), metres, z up, facing -y, left = +x.
# Row j is joint j's offset from its parent in the rest pose (row 0, the root, is unused by FK).
# With the root at height 0.96 m the ankles are 0.08 m and the toe joints 0.02 m above the floor.
_REST_OFFSETS_ROWS: tuple[tuple[float, float, float], ...] = (
    (0.000, 0.000, 0.000),    # 0 pelvis (root)
    (0.060, 0.015, -0.085),   # 1 left hip
    (-0.060, 0.015, -0.085),  # 2 right hip
    (0.000, 0.035, 0.115),    # 3 spine1
    (0.040, -0.005, -0.375),  # 4 left knee
    (-0.040, -0.005, -0.375), # 5 right knee
    (0.000, -0.020, 0.135),   # 6 spine2
    (-0.010, 0.035, -0.420),  # 7 left ankle
    (0.010, 0.035, -0.420),   # 8 right ankle
    (0.000, -0.005, 0.055),   # 9 spine3
    (0.025, -0.120, -0.060),  # 10 left foot (toe joint)
    (-0.025, -0.120, -0.060), # 11 right foot (toe joint)
    (0.000, 0.030, 0.210),    # 12 neck
    (0.075, 0.015, 0.115),    # 13 left collar
    (-0.075, 0.015, 0.115),   # 14 right collar
    (0.000, -0.050, 0.090),   # 15 head
    (0.110, 0.010, 0.045),    # 16 left shoulder
    (-0.110, 0.010, 0.045),   # 17 right shoulder
    (0.255, 0.020, -0.015),   # 18 left elbow
    (-0.255, 0.020, -0.015),  # 19 right elbow
    (0.250, 0.005, 0.005),    # 20 left wrist
    (-0.250, 0.005, 0.005),   # 21 right wrist
    (0.095, 0.000, -0.010),   # 22 left middle finger
    (-0.095, 0.000, -0.010),  # 23 right middle finger
)
DEFAULT_REST_OFFSETS: torch.Tensor = torch.tensor(_REST_OFFSETS_ROWS, dtype=torch.float32)
DEFAULT_REST_OFFSETS.requires_grad_(False)


def _check_shape(x: torch.Tensor, tail: tuple[int, ...], name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(tail) or tuple(x.shape[-len(tail):]) != tail:
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, tail))}], got {list(x.shape)}")


def forward_kinematics(
    local_rot: torch.Tensor, rest_offsets: torch.Tensor, root_position: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Global joint rotations and positions of the 24-joint tree.

    ``global_rot[j] = global_rot[parent] @ local_rot[j]`` and
    ``joints[j] = joints[parent] + global_rot[parent] @ rest_offsets[j]``; the root is placed at
    ``root_position`` (``rest_offsets[..., 0, :]`` is ignored). Finger joints 22/23 have identity local rotation.

    Args:
        local_rot: ``[..., 22, 3, 3]`` local (parent-relative) rotations; joint 0's is the global root orientation.
        rest_offsets: ``[..., 24, 3]`` offsets from the parents, metres (broadcast against ``local_rot``).
        root_position: ``[..., 3]`` root joint position, metres.

    Returns:
        ``global_rot [..., 24, 3, 3]`` and ``joints [..., 24, 3]``.
    """
    _check_shape(local_rot, (NUM_ROT_JOINTS, 3, 3), "local_rot")
    _check_shape(rest_offsets, (NUM_JOINTS, 3), "rest_offsets")
    _check_shape(root_position, (3,), "root_position")
    # numpy's broadcast rule, not torch.broadcast_shapes: the latter imports sympy (~2 s) on first use.
    lead = np.broadcast_shapes(local_rot.shape[:-3], rest_offsets.shape[:-2], root_position.shape[:-1])
    dtype = torch.promote_types(local_rot.dtype, rest_offsets.dtype)
    local_rot = local_rot.to(dtype).expand(*lead, NUM_ROT_JOINTS, 3, 3)
    rest_offsets = rest_offsets.to(dtype).expand(*lead, NUM_JOINTS, 3)
    root_position = root_position.to(dtype).expand(*lead, 3)

    rots: list[torch.Tensor] = [local_rot[..., 0, :, :]]
    positions: list[torch.Tensor] = [root_position]
    for j in range(1, NUM_JOINTS):
        parent_rot = rots[PARENTS[j]]
        rots.append(parent_rot @ local_rot[..., j, :, :] if j < NUM_ROT_JOINTS else parent_rot)
        positions.append(positions[PARENTS[j]] + (parent_rot @ rest_offsets[..., j, :, None])[..., 0])
    return torch.stack(rots, dim=-3), torch.stack(positions, dim=-2)


def global_to_local(global_rot: torch.Tensor) -> torch.Tensor:
    """Invert the rotation part of FK: ``local[j] = global[parent]^T @ global[j]`` (root unchanged).

    Args:
        global_rot: ``[..., 22, 3, 3]`` global rotations of the 22 rotating joints (pass ``global_rot[..., :22]``
            of :func:`forward_kinematics`' output).

    Returns:
        ``[..., 22, 3, 3]`` local rotations.
    """
    _check_shape(global_rot, (NUM_ROT_JOINTS, 3, 3), "global_rot")
    parents = torch.tensor(PARENTS[1:NUM_ROT_JOINTS], device=global_rot.device)
    parent_rot = global_rot.index_select(-3, parents)
    child_local = parent_rot.transpose(-1, -2) @ global_rot[..., 1:, :, :]
    return torch.cat([global_rot[..., :1, :, :], child_local], dim=-3)


def rest_pose_joints(rest_offsets: torch.Tensor | None = None) -> torch.Tensor:
    """Joint positions of the rest pose with the root at the origin: cumulative offsets. ``[..., 24, 3]``."""
    offsets = DEFAULT_REST_OFFSETS if rest_offsets is None else rest_offsets
    _check_shape(offsets, (NUM_JOINTS, 3), "rest_offsets")
    eye = torch.eye(3, dtype=offsets.dtype, device=offsets.device).expand(
        *offsets.shape[:-2], NUM_ROT_JOINTS, 3, 3
    )
    root = torch.zeros(*offsets.shape[:-2], 3, dtype=offsets.dtype, device=offsets.device)
    return forward_kinematics(eye, offsets, root)[1]
