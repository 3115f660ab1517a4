"""Watertight primitive solids with exact signed distances and finely gridded surface meshes.

Objects of the synthetic dataset are unions of *disjoint* primitives (parts are kept >= 1 mm apart), so the
union's signed distance is exactly ``min`` over the parts outside the solid and has the right sign inside,
and the object mesh is a set of closed, consistently oriented bodies. Surfaces are gridded (no edge longer
than ``max_edge``) so that every surface point lies within a few centimetres of a mesh vertex, like the
simplified scans of the real release.

Coordinates are metres in the object's rest frame (z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Box", "Cylinder", "Primitive", "rotation_xyz"]


def rotation_xyz(rx: float = 0.0, ry: float = 0.0, rz: float = 0.0) -> tuple[tuple[float, ...], ...]:
    """Rotation matrix ``Rz @ Ry @ Rx`` (radians) as a nested tuple (hashable, for frozen dataclasses)."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return tuple(tuple(float(v) for v in row) for row in mz @ my @ mx)


_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _box_sdf_local(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact SDF of an origin-centred box. ``q [..., 3]`` -> ``[...]``."""
    d = np.abs(q) - half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside


@dataclass(frozen=True)
class Box:
    """A box with centre ``centre``, side lengths ``size`` and orientation ``rotation`` (local -> rest frame)."""

    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[tuple[float, ...], ...] = field(default=_IDENTITY)

    def __post_init__(self) -> None:
        if len(self.centre) != 3 or len(self.size) != 3 or min(self.size) <= 0:
            raise ValueError(f"Box: centre and size need 3 values with positive sizes, got {self.centre}, {self.size}")

    @property
    def half(self) -> np.ndarray:
        return np.asarray(self.size, dtype=np.float64) / 2.0

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=np.float64)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance, metres, negative inside. ``[..., 3] -> [...]``."""
        local = (np.asarray(points, np.float64) - np.asarray(self.centre)) @ self.matrix
        return _box_sdf_local(local, self.half)

    def bounds(self) -> np.ndarray:
        """``[2, 3]`` axis-aligned bounds in the rest frame."""
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * self.half
        world = corners @ self.matrix.T + np.asarray(self.centre)
        return np.stack([world.min(0), world.max(0)])

    def surface(self, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
        """Gridded closed surface: ``(vertices [V, 3], faces [F, 3])``, outward winding, shared edges merged."""
        half = self.half
        counts = [max(1, math.ceil(2 * h / max_edge)) for h in half]
        verts, faces = [], []
        offset = 0
        for axis in range(3):
            u_axis, v_axis = (axis + 1) % 3, (axis + 2) % 3  # (u, v, axis) right-handed
            us = np.linspace(-half[u_axis], half[u_axis], counts[u_axis] + 1)
            vs = np.linspace(-half[v_axis], half[v_axis], counts[v_axis] + 1)
            uu, vv = np.meshgrid(us, vs, indexing="ij")
            nu, nv = uu.shape
            ids = np.arange(nu * nv).reshape(nu, nv)
            a, b, c, d = ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]
            quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
            for sign in (1.0, -1.0):
                p = np.zeros((nu * nv, 3))
                p[:, u_axis], p[:, v_axis], p[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
                tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
                if sign < 0:
                    tri = tri[:, ::-1]
                verts.append(p)
                faces.append(tri + offset)
                offset += len(p)
        v, f = _merge(np.concatenate(verts), np.concatenate(faces))
        return v @ self.matrix.T + np.asarray(self.centre), f


@dataclass(frozen=True)
class Cylinder:
    """A z-aligned solid cylinder of radius ``radius`` around ``(cx, cy)`` from height ``z0`` to ``z1``."""

    cx: float
    cy: float
    z0: float
    z1: float
    radius: float

    def __post_init__(self) -> None:
        if self.z1 <= self.z0 or self.radius <= 0:
            raise ValueError(f"Cylinder: need z1 > z0 and radius > 0, got z0={self.z0}, z1={self.z1}, "
                             f"radius={self.radius}")

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance of the true (round) cylinder. ``[..., 3] -> [...]``."""
        p = np.asarray(points, np.float64)
        radial = np.hypot(p[..., 0] - self.cx, p[..., 1] - self.cy) - self.radius
        axial = np.abs(p[..., 2] - (self.z0 + self.z1) / 2.0) - (self.z1 - self.z0) / 2.0
        d = np.stack([radial, axial], axis=-1)
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    def bounds(self) -> np.ndarray:
        r = self.radius
        return np.array([[self.cx - r, self.cy - r, self.z0], [self.cx + r, self.cy + r, self.z1]])

    def sections(self, max_edge: float) -> int:
        """Vertices per ring: a multiple of 4 (so +-x and +-y are vertices), chords <= ``max_edge`` and the
        polygon within 0.5 mm of the round cylinder (so :meth:`sdf` matches the mesh to that tolerance)."""
        sagitta_limited = math.pi / math.acos(max(-1.0, 1.0 - 5e-4 / self.radius))
        n = max(16, math.ceil(2 * math.pi * self.radius / max_edge), math.ceil(sagitta_limited))
        return 4 * math.ceil(n / 4)

    def surface(self, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
        """Closed polygonal surface (rings of :meth:`sections` vertices; caps as concentric rings)."""
        n = self.sections(max_edge)
        n_h = max(1, math.ceil((self.z1 - self.z0) / max_edge))
        n_r = max(1, math.ceil(self.radius / max_edge))
        angles = 2 * math.pi * np.arange(n) / n
        cos, sin = np.cos(angles), np.sin(angles)

        def ring(radius: float, z: float) -> np.ndarray:
            return np.stack([self.cx + radius * cos, self.cy + radius * sin, np.full(n, z)], axis=-1)

        j = np.arange(n)
        jn = (j + 1) % n
        verts: list[np.ndarray] = []
        faces: list[np.ndarray] = []

        def add(points: np.ndarray) -> int:
            start = sum(len(v) for v in verts)
            verts.append(points)
            return start

        # Side: rings from bottom to top, quads split in two (outward: counter-clockwise seen from outside).
        heights = np.linspace(self.z0, self.z1, n_h + 1)
        side = [add(ring(self.radius, z)) for z in heights]
        for lo, hi in zip(side[:-1], side[1:]):
            faces.append(np.stack([lo + j, lo + jn, hi + jn], -1))
            faces.append(np.stack([lo + j, hi + jn, hi + j], -1))
        # Caps: concentric rings (outer ring = the side's end ring) and a centre fan.
        for z, outer, up in ((self.z0, side[0], False), (self.z1, side[-1], True)):
            rings = [add(ring(self.radius * k / n_r, z)) for k in range(1, n_r)] + [outer]
            centre = add(np.array([[self.cx, self.cy, z]]))
            cap = [np.stack([np.full(n, centre), rings[0] + j, rings[0] + jn], -1)]
            for inner, out in zip(rings[:-1], rings[1:]):
                cap.append(np.stack([inner + j, out + j, out + jn], -1))
                cap.append(np.stack([inner + j, out + jn, inner + jn], -1))
            cap_faces = np.concatenate(cap)
            faces.append(cap_faces if up else cap_faces[:, ::-1])
        return _merge(np.concatenate(verts), np.concatenate(faces))


Primitive = Box | Cylinder


def _merge(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly coincident vertices (after rounding to 1e-9 m) and drop degenerate faces."""
    keys = np.round(vertices / 1e-9).astype(np.int64)
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    new_faces = inverse.reshape(-1)[faces]
    keep = (new_faces[:, 0] != new_faces[:, 1]) & (new_faces[:, 1] != new_faces[:, 2]) & (
        new_faces[:, 0] != new_faces[:, 2])
    return vertices[first], new_faces[keep]
