"""Seams of long sequences (paper Table 4): the crossfade over a window's overlap and the seam speed statistic.

:func:`crossfade_world` blends the frames a window shares with the previous one, from the previous window's values
(first overlap frame) to the new window's own (last overlap frame): linear for positions and contacts, slerp for
rotations, as CHOIS does (lijiaman/chois_release ``manip/model/transformer_object_motion_cond_diffusion.py``,
``interpolate_transition``, used by ``p_sample_loop_sliding_window_w_canonical``). :func:`seam_speed_ratio`
measures how far the joint speed across a seam stands out from the speeds elsewhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from mamihoi.body.rotations import matrix_to_quaternion, matrix_to_rot6d, quaternion_slerp, quaternion_to_matrix
from mamihoi.body.rotations import rot6d_to_matrix

__all__ = ["WORLD_KEYS", "crossfade_world", "SeamSpeed", "seam_speed_ratio"]

#: keys of a world-frame motion dict (see :func:`mamihoi.diffusion.long_sequence.world_to_window`)
WORLD_KEYS = ("joints", "rot6d", "com", "obj_rot", "contacts")
_LINEAR = ("joints", "com", "contacts")


def _slerp_matrices(a: Tensor, b: Tensor, weight: Tensor) -> Tensor:
    """Slerp of rotation matrices ``[B, n, ..., 3, 3]`` with per-frame weights ``[n]``."""
    w = weight.reshape(1, -1, *[1] * (a.dim() - 4))
    return quaternion_to_matrix(quaternion_slerp(matrix_to_quaternion(a), matrix_to_quaternion(b), w))


def crossfade_world(previous: Mapping[str, Tensor], current: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Blend ``n`` overlap frames from ``previous`` (weight 1 at the first frame) to ``current`` (the last).

    Args:
        previous, current: world-frame dicts over the same ``n`` frames: ``joints [B,n,24,3]``,
            ``rot6d [B,n,22,6]`` (rows of the global rotations), ``com [B,n,3]``, ``obj_rot [B,n,3,3]``,
            ``contacts [B,n,4]`` (metres, rest -> world rotations).

    Returns:
        The blended dict: frame i has weight ``w_i = i / (n - 1)`` on ``current`` (``w = 0`` when ``n == 1``);
        positions and contacts ``(1 - w) p + w c``, rotations the slerp from the previous to the current one.
    """
    missing = [k for k in WORLD_KEYS if k not in previous or k not in current]
    if missing:
        raise KeyError(f"crossfade_world: missing key(s) {missing}; expected {list(WORLD_KEYS)}")
    n = previous["com"].shape[1]
    for key in WORLD_KEYS:
        if previous[key].shape != current[key].shape or previous[key].shape[1] != n:
            raise ValueError(f"crossfade_world: {key} has shapes {list(previous[key].shape)} and "
                             f"{list(current[key].shape)}; pass the same [B, n, ...] frames of both windows")
    ref = previous["com"]
    weight = torch.linspace(0.0, 1.0, n, dtype=ref.dtype, device=ref.device) if n > 1 else ref.new_zeros(1)
    out = {}
    for key in _LINEAR:
        w = weight.reshape(1, n, *[1] * (previous[key].dim() - 2))
        out[key] = (1.0 - w) * previous[key] + w * current[key]
    out["obj_rot"] = _slerp_matrices(previous["obj_rot"], current["obj_rot"], weight)
    out["rot6d"] = matrix_to_rot6d(_slerp_matrices(rot6d_to_matrix(previous["rot6d"]),
                                                   rot6d_to_matrix(current["rot6d"]), weight))
    return out


class SeamSpeed(NamedTuple):
    """Per sequence ``[B]``: ``ratio = seam_max / within``; joint speeds in m/s."""

    ratio: Tensor
    seam_max: Tensor
    within: Tensor


def seam_speed_ratio(joints: Tensor, seams: Sequence[int], *, fps: float = 30.0,
                     quantile: float = 0.99) -> SeamSpeed:
    """Largest joint speed across the seams over the ``quantile`` of joint speeds elsewhere.

    Speed of joint j between frames t and t + 1: ``|x_{t+1} - x_t| * fps``. Seam pairs: ``(f, f + 1)`` for f in
    ``seams`` (:attr:`~mamihoi.diffusion.long_sequence.LongSequence.seams`); every other pair, all joints pooled,
    gives the quantile.

    Args:
        joints: ``[B, N, J, 3]`` metres. seams: frame numbers in ``[0, N - 1)``. fps: frames per second.
    """
    if joints.dim() != 4 or joints.shape[-1] != 3:
        raise ValueError(f"joints: expected [B, N, J, 3], got {list(joints.shape)}")
    pairs = joints.shape[1] - 1
    if not seams or any(not 0 <= f < pairs for f in seams):
        raise ValueError(f"seams: expected frame numbers in [0, {pairs}) (at least one), got {list(seams)}")
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    speed = torch.linalg.vector_norm(joints[:, 1:] - joints[:, :-1], dim=-1) * fps  # [B, N-1, J]
    at_seam = torch.zeros(pairs, dtype=torch.bool, device=joints.device)
    at_seam[list(seams)] = True
    if bool(at_seam.all()):
        raise ValueError("seams: every frame pair is a seam, nothing is left to compare with")
    seam_max = speed[:, at_seam].flatten(1).amax(dim=1)
    within = torch.quantile(speed[:, ~at_seam].flatten(1).double(), quantile, dim=1).to(speed.dtype)
    return SeamSpeed(seam_max / within, seam_max, within)
