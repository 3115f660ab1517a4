"""Hand and foot proxy points: a few points rigidly attached to the hands and feet of the 24-joint skeleton,
used in place of SMPL-X vertices when no SMPL-X model files are available.

Body axes. The rest-frame body axes (``lateral``: right -> left hip, ``up``: pelvis -> neck made orthogonal
to ``lateral``, ``forward = lateral x up``) are recovered from the motion itself: FK gives
``rest_offsets[j] = global_rot[parent]^T (joints[j] - joints[parent])`` (or pass ``rest_offsets``). So the
proxies do not depend on the rest-frame convention of the data (z-up for :data:`DEFAULT_REST_OFFSETS`, SMPL-X's
y-up for the real records).

Hand frame (per hand, metres): origin the wrist ``w``; ``a = (m - w) / L`` with ``m`` the middle-finger joint and
``L = |m - w|``; palm normal ``n`` = the wrist's global rotation applied to ``-up`` (the rest pose has palms
down), made orthogonal to ``a``; ``c`` = the wrist rotation applied to ``forward`` (the thumb side in the rest
pose) made orthogonal to ``a`` and ``n``. Point ``k`` is ``w + L * (HAND_PROXY_COEFFS[k] @ [a, c, n])``, see
:data:`HAND_PROXY_NAMES` for what each is.

Foot frame (per foot): ankle ``k``, toe joint ``t`` (SMPL's "foot" joint, at the ball of the foot),
``F = |t - k|``; heel ``= k + F * R_ankle (-0.55 up - 0.30 forward)``; toe tip ``= t + 0.35 F * R_toe forward``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from mamihoi.body import skeleton as S

__all__ = [
    "HAND_PROXY_NAMES", "HAND_PROXY_COEFFS", "FOOT_PROXY_NAMES", "NUM_HAND_PROXIES", "NUM_FOOT_PROXIES",
    "rest_body_axes", "hand_proxy_points", "foot_proxy_points",
]

HAND_PROXY_NAMES: tuple[str, ...] = (
    "wrist", "middle_joint", "palm_centre", "palm_thumb_side", "palm_little_side", "knuckles_palm",
    "middle_tip", "thumb_tip",
)
# Coefficients along (a: wrist -> middle joint, c: thumb side, n: out of the palm), in units of L.
HAND_PROXY_COEFFS: torch.Tensor = torch.tensor(
    [
        [0.00, 0.00, 0.00],  # wrist joint
        [1.00, 0.00, 0.00],  # middle-finger joint (knuckle, inside the hand)
        [0.50, 0.00, 0.15],  # palm centre, on the palm skin (~1.5 cm below the joint line for L = 9.5 cm)
        [0.50, 0.35, 0.15],  # palm, thumb side
        [0.50, -0.35, 0.15],  # palm, little-finger side
        [1.00, 0.00, 0.15],  # knuckle line, palm side
        [1.85, 0.00, 0.00],  # middle fingertip (flat hand: straight past the middle joint)
        [0.70, 0.70, 0.10],  # thumb tip
    ]
)
FOOT_PROXY_NAMES: tuple[str, ...] = ("ankle", "toe_joint", "heel", "toe_tip")
NUM_HAND_PROXIES = len(HAND_PROXY_NAMES)
NUM_FOOT_PROXIES = len(FOOT_PROXY_NAMES)

_HEEL_DOWN, _HEEL_BACK, _TOE_TIP = 0.55, 0.30, 0.35


def _check(joints: torch.Tensor, joint_rot: torch.Tensor) -> None:
    if joints.dim() < 2 or joints.shape[-2:] != (S.NUM_JOINTS, 3):
        raise ValueError(f"joints: expected shape [..., 24, 3], got {list(joints.shape)}")
    if joint_rot.dim() < 3 or joint_rot.shape[-3] not in (22, 24) or joint_rot.shape[-2:] != (3, 3):
        raise ValueError(f"joint_rot: expected shape [..., 22, 3, 3] (or 24), got {list(joint_rot.shape)}")
    if joints.shape[:-2] != joint_rot.shape[:-3]:
        raise ValueError(f"joints {list(joints.shape)} and joint_rot {list(joint_rot.shape)}: leading dims differ")


def _orthonormal(v: torch.Tensor, *against: torch.Tensor) -> torch.Tensor:
    for u in against:
        v = v - (v * u).sum(-1, keepdim=True) * u
    return F.normalize(v, dim=-1, eps=1e-9)


def _apply(rot: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (rot @ v[..., None])[..., 0]


def rest_body_axes(
    joints: torch.Tensor | None = None,
    joint_rot: torch.Tensor | None = None,
    *,
    rest_offsets: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unit ``lateral`` (towards the left), ``up`` and ``forward`` axes of the rest frame, each ``[..., 3]``.

    From ``rest_offsets [..., 24, 3]`` when given, otherwise from ``joints [..., 24, 3]`` and global
    ``joint_rot [..., 22, 3, 3]`` through ``offset[j] = R[parent]^T (joints[j] - joints[parent])``.
    """
    spine_chain = (S.SPINE1, S.SPINE2, S.SPINE3, S.NECK)
    if rest_offsets is not None:
        lateral = rest_offsets[..., S.LEFT_HIP, :] - rest_offsets[..., S.RIGHT_HIP, :]
        up = sum(rest_offsets[..., j, :] for j in spine_chain)
    else:
        if joints is None or joint_rot is None:
            raise ValueError("rest_body_axes: pass rest_offsets, or both joints and joint_rot")

        def offset(j: int) -> torch.Tensor:
            p = S.PARENTS[j]
            return _apply(joint_rot[..., p, :, :].transpose(-1, -2), joints[..., j, :] - joints[..., p, :])

        lateral = offset(S.LEFT_HIP) - offset(S.RIGHT_HIP)
        up = sum(offset(j) for j in spine_chain)
    lateral = F.normalize(lateral, dim=-1, eps=1e-9)
    up = _orthonormal(up, lateral)
    return lateral, up, torch.linalg.cross(lateral, up, dim=-1)


def _axes(joints, joint_rot, rest_offsets):
    _, up, forward = rest_body_axes(joints, joint_rot, rest_offsets=rest_offsets)
    lead = joints.shape[:-2]
    return up.to(joints.dtype).expand(*lead, 3), forward.to(joints.dtype).expand(*lead, 3)


def hand_proxy_points(
    joints: torch.Tensor, joint_rot: torch.Tensor, *, rest_offsets: torch.Tensor | None = None
) -> torch.Tensor:
    """Hand proxy points (left, right). ``joints [..., 24, 3]``, ``joint_rot [..., 22, 3, 3]`` global
    -> ``[..., 2, 8, 3]`` metres, point order :data:`HAND_PROXY_NAMES`. ``rest_offsets [..., 24, 3]`` optional."""
    _check(joints, joint_rot)
    up, forward = _axes(joints, joint_rot, rest_offsets)
    coeffs = HAND_PROXY_COEFFS.to(joints)
    hands = []
    for wrist, middle in ((S.LEFT_WRIST, S.LEFT_MIDDLE), (S.RIGHT_WRIST, S.RIGHT_MIDDLE)):
        w, m, rot = joints[..., wrist, :], joints[..., middle, :], joint_rot[..., wrist, :, :]
        d = m - w
        length = d.norm(dim=-1, keepdim=True)
        a = F.normalize(d, dim=-1, eps=1e-9)
        n = _orthonormal(_apply(rot, -up), a)
        c = _orthonormal(_apply(rot, forward), a, n)
        frame = torch.stack([a, c, n], dim=-2)  # [..., 3 axes, 3]
        hands.append(w[..., None, :] + length[..., None, :] * (coeffs @ frame))
    return torch.stack(hands, dim=-3)


def foot_proxy_points(
    joints: torch.Tensor, joint_rot: torch.Tensor, *, rest_offsets: torch.Tensor | None = None
) -> torch.Tensor:
    """Foot proxy points (left, right). ``joints [..., 24, 3]``, ``joint_rot [..., 22, 3, 3]`` global
    -> ``[..., 2, 4, 3]`` metres, point order :data:`FOOT_PROXY_NAMES`."""
    _check(joints, joint_rot)
    up, forward = _axes(joints, joint_rot, rest_offsets)
    feet = []
    for ankle, toe in ((S.LEFT_ANKLE, S.LEFT_FOOT), (S.RIGHT_ANKLE, S.RIGHT_FOOT)):
        k, t = joints[..., ankle, :], joints[..., toe, :]
        length = (t - k).norm(dim=-1, keepdim=True)
        heel = k + length * _apply(joint_rot[..., ankle, :, :], -_HEEL_DOWN * up - _HEEL_BACK * forward)
        tip = t + _TOE_TIP * length * _apply(joint_rot[..., toe, :, :], forward)
        feet.append(torch.stack([k, t, heel, tip], dim=-2))
    return torch.stack(feet, dim=-3)
