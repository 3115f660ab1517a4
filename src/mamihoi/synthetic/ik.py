"""Small numpy kinematics kit for the generator: frames, elementary rotations, time blends, two-bone IK.

Everything broadcasts over leading dimensions (frames, candidates); float64, metres, radians.
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = [
    "normalise", "orthogonalise", "frame", "align", "rot_x", "rot_z", "smoothstep", "smootherstep", "keyframes",
    "two_bone_ik", "apply",
]


def normalise(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Unit vectors along the last axis."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def orthogonalise(v: np.ndarray, against: np.ndarray) -> np.ndarray:
    """Unit component of ``v`` orthogonal to the unit vector ``against``."""
    return normalise(v - np.sum(v * against, axis=-1, keepdims=True) * against)


def normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """The earlier (US) name of :func:`normalise` (``DeprecationWarning``)."""
    warnings.warn("mamihoi.synthetic.ik.normalize is deprecated, use normalise", DeprecationWarning, stacklevel=2)
    return normalise(v, eps)


def orthogonalize(v: np.ndarray, against: np.ndarray) -> np.ndarray:
    """The earlier (US) name of :func:`orthogonalise` (``DeprecationWarning``)."""
    warnings.warn("mamihoi.synthetic.ik.orthogonalize is deprecated, use orthogonalise", DeprecationWarning,
                  stacklevel=2)
    return orthogonalise(v, against)


def frame(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal frame ``[..., 3, 3]`` (columns): ``first``, ``second`` made orthogonal, their cross."""
    e1 = normalise(first)
    e2 = orthogonalise(second, e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def align(rest_first: np.ndarray, rest_second: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """The rotation taking ``rest_first`` onto the direction ``first`` and the plane (``rest_first``,
    ``rest_second``) onto (``first``, ``second``): ``frame(first, second) @ frame(rest...)^T``."""
    rest = frame(rest_first, rest_second)
    return frame(first, second) @ np.swapaxes(rest, -1, -2)


def apply(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``rot [..., 3, 3] @ v [..., 3]``."""
    return np.einsum("...ij,...j->...i", rot, v)


def rot_x(angle: np.ndarray) -> np.ndarray:
    """Rotations about +x. ``[...] -> [..., 3, 3]``."""
    a = np.asarray(angle, np.float64)
    c, s, o, i = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([i, o, o, o, c, -s, o, s, c], axis=-1).reshape(*a.shape, 3, 3)


def rot_z(angle: np.ndarray) -> np.ndarray:
    """Rotations about +z (counter-clockwise seen from above). ``[...] -> [..., 3, 3]``."""
    a = np.asarray(angle, np.float64)
    c, s, o, i = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, -s, o, s, c, o, o, o, i], axis=-1).reshape(*a.shape, 3, 3)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """``3x^2 - 2x^3`` on ``x`` clipped to [0, 1]: 0 -> 1 with zero slope at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def smootherstep(x: np.ndarray) -> np.ndarray:
    """``6x^5 - 15x^4 + 10x^3`` on ``x`` clipped to [0, 1]: zero slope and zero curvature at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def keyframes(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Hold-and-ease interpolation: ``values[i]`` at ``times[i]`` (increasing), smoothstep between keys,
    constant before the first and after the last. ``times [K]``, ``values [K, ...]``, ``t [N]`` -> ``[N, ...]``."""
    times = np.asarray(times, np.float64)
    values = np.asarray(values, np.float64)
    if times.ndim != 1 or len(times) != len(values) or np.any(np.diff(times) < 0):
        raise ValueError(f"keyframes: need increasing times [K] and values [K, ...], got {times.shape}, "
                         f"{values.shape}")
    t = np.asarray(t, np.float64)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    j = np.minimum(i + 1, len(times) - 1)
    span = times[j] - times[i]
    w = smoothstep(np.where(span > 0, (t - times[i]) / np.where(span > 0, span, 1.0), 1.0))
    w = w.reshape(w.shape + (1,) * (values.ndim - 1))
    return values[i] + (values[j] - values[i]) * w


def two_bone_ik(
    base: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray,
    rest_upper: np.ndarray,
    rest_lower: np.ndarray,
    rest_pole: np.ndarray,
    *,
    max_stretch: float = 0.9995,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Analytic two-bone IK (hip-knee-ankle, shoulder-elbow-wrist) with a hinge middle joint.

    The middle joint is displaced from the base -> target line towards ``pole``. The upper bone's global rotation
    maps ``rest_upper`` onto base -> middle and the rest hinge axis ``rest_upper x rest_pole`` onto the target hinge
    axis; the lower bone's maps ``rest_lower`` onto middle -> end about the same axis, so the middle joint's local
    rotation is a pure hinge. Targets beyond ``max_stretch`` of the full length are pulled in along the line.

    Args:
        base: ``[..., 3]`` upper joint position (hip / shoulder).
        target: ``[..., 3]`` desired end position (ankle / wrist).
        pole: ``[..., 3]`` direction the middle joint (knee / elbow) points to.
        rest_upper, rest_lower: ``[3]`` rest offsets of the middle and end joints from their parents.
        rest_pole: ``[3]`` the middle joint's pointing direction in the rest frame.

    Returns:
        ``(upper_rot [..., 3, 3], lower_rot [..., 3, 3], middle [..., 3], end [..., 3])``: global rotations of the
        upper and middle joints and the reached middle and end positions.
    """
    l1, l2 = float(np.linalg.norm(rest_upper)), float(np.linalg.norm(rest_lower))
    delta = target - base
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    direction = normalise(delta)
    dist = np.clip(dist, abs(l1 - l2) + 1e-4, max_stretch * (l1 + l2))
    end = base + direction * dist
    side = orthogonalise(pole, direction)
    cos_a = np.clip((l1 * l1 + dist * dist - l2 * l2) / (2.0 * l1 * dist), -1.0, 1.0)
    upper_dir = cos_a * direction + np.sqrt(1.0 - cos_a * cos_a) * side
    middle = base + l1 * upper_dir
    hinge = normalise(np.cross(direction, side))
    rest_hinge = np.cross(rest_upper, rest_pole)
    upper_rot = align(rest_upper, rest_hinge, upper_dir, hinge)
    lower_rot = align(rest_lower, rest_hinge, end - middle, hinge)
    return upper_rot, lower_rot, middle, end
