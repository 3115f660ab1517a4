"""Rotation conversions in pure torch, broadcasting over any leading dimensions.

Conventions (used throughout mamihoi):

* Rotation matrices act on column vectors: ``p_world = R @ p_local``.
* Axis-angle vectors are ``axis * angle`` (radians), shape ``[..., 3]``.
* Quaternions are ``(w, x, y, z)``, shape ``[..., 4]``; ``q`` and ``-q`` are the same rotation.
  Conversions *to* quaternions return the representative with ``w >= 0``.
* The 6D representation is the first two ROWS of the matrix, row-major:
  ``R[..., :2, :].reshape(..., 6)``; :func:`rot6d_to_matrix` rebuilds the matrix by Gram-Schmidt on those rows.

All functions are differentiable and stay finite near the identity and near half-turns.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_to_axis_angle",
    "axis_angle_to_quaternion",
    "quaternion_multiply",
    "quaternion_slerp",
    "rotation_z",
    "skew",
]

# Below this angle (radians) the Taylor expansions are used; they are exact to float64 round-off there.
_SMALL_ANGLE = 1e-4


def _check_last(x: torch.Tensor, size: int | tuple[int, ...], name: str) -> None:
    want = (size,) if isinstance(size, int) else size
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(want):]) != want or x.dim() < len(want):
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, want))}], got {list(x.shape)}")


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix ``[v]_x`` with ``[v]_x @ u == cross(v, u)``. ``[..., 3] -> [..., 3, 3]``."""
    _check_last(v, 3, "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``[..., 3]`` axis * angle (radians) -> ``[..., 3, 3]``."""
    _check_last(axis_angle, 3, "axis_angle")
    angle_sq = (axis_angle * axis_angle).sum(-1)
    angle = angle_sq.clamp_min(1e-30).sqrt()
    small = angle < _SMALL_ANGLE
    safe_angle = torch.where(small, torch.ones_like(angle), angle)
    # a = sin(t)/t, b = (1 - cos t)/t^2, with Taylor series for small t (keeps gradients finite at 0).
    a = torch.where(small, 1.0 - angle_sq / 6.0, torch.sin(safe_angle) / safe_angle)
    b = torch.where(small, 0.5 - angle_sq / 24.0, (1.0 - torch.cos(safe_angle)) / (safe_angle * safe_angle))
    # I + a K + b K^2 written out entry by entry (K^2 = v v^T - |v|^2 I): no batched 3x3 matmul and few
    # temporaries, about 2x faster on the ~20M joint rotations of a dataset build.
    cos = 1.0 - b * angle_sq
    x, y, z = axis_angle.unbind(-1)
    bx, by, bz, ax, ay, az = b * x, b * y, b * z, a * x, a * y, a * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    entries = [cos + bx * x, bxy - az, bxz + ay, bxy + az, cos + by * y, byz - ax, bxz - ay, byz + ax, cos + bz * z]
    return torch.stack(entries, dim=-1).reshape(*axis_angle.shape[:-1], 3, 3)


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` (w, x, y, z), normalised internally -> ``[..., 3, 3]``."""
    _check_last(quaternion, 4, "quaternion")
    q = F.normalize(quaternion, dim=-1)
    w, x, y, z = q.unbind(-1)
    m = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return m.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 4]`` (w, x, y, z) with ``w >= 0``.

    Shepperd's method: of the four algebraically equivalent formulas, each element uses the one whose
    divisor (4 |q_i|) is largest, so the result is accurate for every rotation including half-turns.
    """
    _check_last(matrix, (3, 3), "matrix")
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z.
    four_sq = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1
    )
    two_abs = four_sq.clamp_min(1e-12).sqrt()  # 2 |q_i|
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s10, s20, s21 = m[..., 1, 0] + m[..., 0, 1], m[..., 2, 0] + m[..., 0, 2], m[..., 2, 1] + m[..., 1, 2]
    # Row i holds 4 q_i * q (unnormalised candidates); dividing by 2 * (2|q_i|) gives q.
    candidates = torch.stack(
        [
            torch.stack([four_sq[..., 0], d21, d02, d10], dim=-1),
            torch.stack([d21, four_sq[..., 1], s10, s20], dim=-1),
            torch.stack([d02, s10, four_sq[..., 2], s21], dim=-1),
            torch.stack([d10, s20, s21, four_sq[..., 3]], dim=-1),
        ],
        dim=-2,
    ) / (2.0 * two_abs[..., None])
    best = four_sq.argmax(dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = F.normalize(q, dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """``[..., 4]`` (w, x, y, z) -> ``[..., 3]`` axis * angle with angle in ``[0, pi]``."""
    _check_last(quaternion, 4, "quaternion")
    q = F.normalize(quaternion, dim=-1)
    q = torch.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    sin_half_sq = (v * v).sum(-1, keepdim=True)
    sin_half = sin_half_sq.clamp_min(1e-30).sqrt()
    half = torch.atan2(sin_half, w)
    small = sin_half < _SMALL_ANGLE
    # angle / sin(angle/2) = 2 * half / sin(half); for small half: 2 / w * (1 + |v|^2 / (6 w^2)) approximately.
    safe_sin = torch.where(small, torch.ones_like(sin_half), sin_half)
    scale = torch.where(small, 2.0 / w * (1.0 - sin_half_sq / (3.0 * w * w)), 2.0 * half / safe_sin)
    return v * scale


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` -> ``[..., 4]`` (w, x, y, z)."""
    _check_last(axis_angle, 3, "axis_angle")
    angle_sq = (axis_angle * axis_angle).sum(-1, keepdim=True)
    angle = angle_sq.clamp_min(1e-30).sqrt()
    small = angle < _SMALL_ANGLE
    safe = torch.where(small, torch.ones_like(angle), angle)
    sin_half_over_angle = torch.where(small, 0.5 - angle_sq / 48.0, torch.sin(0.5 * safe) / safe)
    return torch.cat([torch.cos(0.5 * angle), axis_angle * sin_half_over_angle], dim=-1)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 3]`` axis * angle, angle in ``[0, pi]`` (robust near 0 and near pi)."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``). ``[..., 4]`` each."""
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 6]``: the first two rows, row-major."""
    _check_last(matrix, (3, 3), "matrix")
    return matrix[..., :2, :].reshape(*matrix.shape[:-2], 6)


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """``[..., 6]`` (two rows) -> ``[..., 3, 3]`` by Gram-Schmidt on the rows; row 3 = row 1 x row 2."""
    _check_last(rot6d, 6, "rot6d")
    r1 = F.normalize(rot6d[..., 0:3], dim=-1)
    r2 = rot6d[..., 3:6]
    r2 = F.normalize(r2 - (r1 * r2).sum(-1, keepdim=True) * r1, dim=-1)
    r3 = torch.cross(r1, r2, dim=-1)
    return torch.stack([r1, r2, r3], dim=-2)


def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc.

    Args:
        q0, q1: ``[..., 4]`` (w, x, y, z) quaternions (normalised internally).
        t: interpolation weight, a float or a tensor broadcastable to ``q0[..., 0]`` (``0 -> q0``, ``1 -> q1``).

    Returns:
        ``[..., 4]`` unit quaternions.
    """
    _check_last(q0, 4, "q0")
    _check_last(q1, 4, "q1")
    q0 = F.normalize(q0, dim=-1)
    q1 = F.normalize(q1, dim=-1)
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    near = sin_theta < 1e-6
    safe = torch.where(near, torch.ones_like(sin_theta), sin_theta)
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * theta) / safe)
    w1 = torch.where(near, t, torch.sin(t * theta) / safe)
    return F.normalize(w0 * q0 + w1 * q1, dim=-1)


def rotation_z(angle: torch.Tensor | float) -> torch.Tensor:
    """Rotation about +z by ``angle`` radians (counter-clockwise seen from above). ``[...] -> [..., 3, 3]``."""
    angle = torch.as_tensor(angle)
    if not angle.is_floating_point():
        angle = angle.to(torch.get_default_dtype())
    c, s = torch.cos(angle), torch.sin(angle)
    o, i = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, o, s, c, o, o, o, i], dim=-1).reshape(*angle.shape, 3, 3)
