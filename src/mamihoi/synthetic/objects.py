"""The synthetic object catalogue: named like the real release's objects, built from disjoint primitives.

Rest frame of every object: metres, z up, resting on ``z = 0``, centred on the z axis. The person grasping it
stands on its **+y** side facing **-y** (the rest facing of :data:`mamihoi.body.DEFAULT_REST_OFFSETS`), so the
person's left hand works on the object's **+x** side. Each action an object supports names where the two
hands go (:class:`GraspSpec`); :meth:`ObjectSpec.grasp` turns that into surface points, outward normals and
finger directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mamihoi._io import atomic_write
from mamihoi.synthetic.primitives import _IDENTITY, Box, Cylinder, Primitive, rotation_xyz

__all__ = ["GraspSpec", "Grasp", "ObjectSpec", "CATALOG", "object_names", "get_object", "PART_GAP", "unseen_objects"]

PART_GAP = 0.001  # metres between touching parts: keeps the bodies disjoint (exact union SDF, no shared edges)
ACTIONS = ("carry", "push", "pull")


@dataclass(frozen=True)
class Grasp:
    """Two hand contacts (left, right) in the object's rest frame, unscaled.

    Attributes:
        points: ``[2, 3]`` contact points on the surface, metres.
        normals: ``[2, 3]`` outward unit surface normals there.
        fingers: ``[2, 3]`` unit finger directions, tangent to the surface.
        hand_point: where on the palm the contact is, as a fraction of the wrist -> middle-finger length along
            the fingers (0.5: palm centre on flat surfaces; 1.0: the knuckle line, for thin poles that the
            fingers would wrap).
    """

    points: np.ndarray
    normals: np.ndarray
    fingers: np.ndarray
    hand_point: float = 0.5


@dataclass(frozen=True)
class GraspSpec:
    """Where the hands go, relative to parts of the object.

    Attributes:
        kind: ``"sides"`` (palms on the -x/+x faces, pressing inwards), ``"front"`` (palms on the +y face, the
            person's side), ``"top"`` (palms down on the top face) or ``"pole"`` (a thin cylinder held from
            both sides at two heights).
        parts: indices of the parts under the (left, right) hands.
        height: contact height for ``sides`` / ``front`` (left hand for ``pole``), metres.
        height_right: right-hand height for ``pole``.
        lateral: |x| of the contacts for ``front`` / ``top`` (from the object's axis).
        inset: distance from the part's +y face along -y, for ``sides`` / ``top`` on boxes.
        hand_point: the palm point placed on the surface, in hand lengths along the fingers from the wrist
            (0.5 palm centre; 1.0 the knuckle line, for thin parts).
    """

    kind: str
    parts: tuple[int, int] = (0, 0)
    height: float = 0.0
    height_right: float = 0.0
    lateral: float = 0.0
    inset: float = 0.0
    hand_point: float = 0.5


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class ObjectSpec:
    """One object category.

    Attributes:
        name: file name stem, as in the real release (``{name}_cleaned_simplified.obj``).
        display: the name used in sentences ("large box").
        parts: disjoint primitives whose union is the solid.
        grasps: action (``carry`` / ``push`` / ``pull``) -> where the hands go.
        carry_lift: typical lift height for ``carry`` of tall objects (lifted a little: the planner tries 0.7,
            1 and 1.4 times it); ``None`` lets the planner choose any comfortable carrying height.
        scale_range: range of the per-sequence ``obj_scale``.
    """

    name: str
    display: str
    parts: tuple[Primitive, ...]
    grasps: dict[str, GraspSpec] = field(hash=False)
    carry_lift: float | None = None
    scale_range: tuple[float, float] = (0.95, 1.05)

    @property
    def actions(self) -> tuple[str, ...]:
        return tuple(a for a in ACTIONS if a in self.grasps)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of the rest solid (unscaled), metres, negative inside. ``[..., 3] -> [...]``."""
        return np.min(np.stack([p.sdf(points) for p in self.parts]), axis=0)

    def bounds(self) -> np.ndarray:
        """``[2, 3]`` axis-aligned bounds of the rest solid."""
        b = np.stack([p.bounds() for p in self.parts])
        return np.stack([b[:, 0].min(0), b[:, 1].max(0)])

    def surface(self, max_edge: float = 0.035) -> tuple[np.ndarray, np.ndarray]:
        """Rest mesh: ``(vertices [V, 3] float64, faces [F, 3] int64)``, one closed body per part."""
        verts, faces, offset = [], [], 0
        for part in self.parts:
            v, f = part.surface(max_edge)
            verts.append(v)
            faces.append(f + offset)
            offset += len(v)
        return np.concatenate(verts), np.concatenate(faces).astype(np.int64)

    def grasp(self, action: str) -> Grasp:
        """Contact points, normals and finger directions of both hands for ``action``."""
        if action not in self.grasps:
            raise KeyError(f"object {self.name!r} supports actions {self.actions}, not {action!r}")
        g = self.grasps[action]
        points, normals, fingers = [], [], []
        for hand, side in ((0, 1.0), (1, -1.0)):  # left hand on +x, right hand on -x
            part = self.parts[g.parts[hand]]
            if g.kind in ("sides", "pole"):
                z = g.height if (g.kind == "sides" or hand == 0) else g.height_right
                if isinstance(part, Cylinder):
                    point = (part.cx + side * part.radius, part.cy, z)
                else:
                    point = (part.centre[0] + side * part.half[0], part.centre[1] + part.half[1] - g.inset, z)
                normal = (side, 0.0, 0.0)
                finger = (0.0, -1.0, 0.0) if g.kind == "pole" else (0.0, -1.0, -0.5)
            elif g.kind == "front":
                point = (side * g.lateral, part.centre[1] + part.half[1], g.height)
                normal, finger = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
            elif g.kind == "top":
                point = (side * g.lateral, part.centre[1] + part.half[1] - g.inset, part.centre[2] + part.half[2])
                normal, finger = (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)
            else:
                raise ValueError(f"GraspSpec.kind must be sides/front/top/pole, got {g.kind!r}")
            points.append(point)
            normals.append(_unit(normal))
            fingers.append(_unit(finger))
        return Grasp(np.asarray(points, np.float64), np.stack(normals), np.stack(fingers),
                     hand_point=g.hand_point)


def _box(x: float, y: float, z0: float, z1: float, sx: float, sy: float) -> Box:
    """Axis-aligned box over heights ``[z0, z1]`` centred at ``(x, y)``."""
    return Box((x, y, (z0 + z1) / 2.0), (sx, sy, z1 - z0))


def _legs(x: float, y: float, z1: float, side: float) -> tuple[Box, ...]:
    """Four square legs at ``(+-x, +-y)`` from the floor to ``z1``."""
    return tuple(_box(sx * x, sy * y, 0.0, z1, side, side) for sx in (-1, 1) for sy in (-1, 1))


def _tripod_leg(azimuth: float, top_radius: float = 0.07, bottom_radius: float = 0.30,
                top_z: float = 0.90 - PART_GAP, thickness: float = 0.025) -> Box:
    """A tilted leg whose lowest corner touches the floor and whose highest corner is at ``top_z``."""
    tilt = math.atan2(bottom_radius - top_radius, top_z)
    rotation = rotation_xyz(ry=-tilt, rz=azimuth)
    length = math.hypot(bottom_radius - top_radius, top_z)
    mid_r = (top_radius + bottom_radius) / 2.0
    leg = Box((mid_r * math.cos(azimuth), mid_r * math.sin(azimuth), top_z / 2.0), (thickness, thickness, length),
              rotation)
    lo, hi = leg.bounds()[:, 2]
    shrink = (hi - lo) - top_z  # the tilted end faces overhang; shorten so the leg spans exactly [0, top_z]
    leg = Box(leg.centre, (thickness, thickness, length - shrink / math.cos(tilt)), rotation)
    lo = leg.bounds()[0, 2]
    return Box((leg.centre[0], leg.centre[1], leg.centre[2] - lo), leg.size, rotation)


def _catalog() -> dict[str, ObjectSpec]:
    g = PART_GAP
    specs = [
        ObjectSpec("largebox", "large box", (_box(0, 0, 0, 0.55, 0.60, 0.45),),
                   {"carry": GraspSpec("sides", height=0.40, inset=0.15)}),
        ObjectSpec("smallbox", "small box", (_box(0, 0, 0, 0.30, 0.34, 0.28),),
                   {"carry": GraspSpec("sides", height=0.22, inset=0.10)}),
        ObjectSpec("plasticbox", "plastic box", (_box(0, 0, 0, 0.30, 0.52, 0.36),),
                   {"carry": GraspSpec("sides", height=0.22, inset=0.12)}),
        ObjectSpec("suitcase", "suitcase",
                   (_box(0, 0, 0, 0.60, 0.42, 0.24), _box(-0.07, 0, 0.60 + g, 0.64, 0.02, 0.02),
                    _box(0.07, 0, 0.60 + g, 0.64, 0.02, 0.02), _box(0, 0, 0.64 + g, 0.665, 0.18, 0.03)),
                   {"carry": GraspSpec("sides", height=0.45, inset=0.10)}),
        ObjectSpec("trashcan", "trash can",
                   (Cylinder(0, 0, 0.0, 0.55, 0.17), Cylinder(0, 0, 0.55 + g, 0.57, 0.18)),
                   {"carry": GraspSpec("sides", height=0.40)}),
        ObjectSpec("monitor", "monitor",
                   (_box(0, 0, 0, 0.02, 0.24, 0.18), _box(0, 0, 0.02 + g, 0.16, 0.05, 0.03),
                    _box(0, 0, 0.16 + g, 0.50, 0.56, 0.04)),
                   {"carry": GraspSpec("sides", parts=(2, 2), height=0.34, inset=0.02)}),
        ObjectSpec("largetable", "large table",
                   (_box(0, 0, 0.70, 0.74, 1.20, 0.70),) + _legs(0.55, 0.30, 0.70 - g, 0.05),
                   {"carry": GraspSpec("top", lateral=0.25, inset=0.06),
                    "push": GraspSpec("top", lateral=0.25, inset=0.06),
                    "pull": GraspSpec("top", lateral=0.25, inset=0.06)}),
        ObjectSpec("smalltable", "small table",
                   (_box(0, 0, 0.52, 0.555, 0.60, 0.50),) + _legs(0.26, 0.21, 0.52 - g, 0.04),
                   {"carry": GraspSpec("sides", height=0.5375, inset=0.12)}),
        ObjectSpec("woodchair", "wooden chair",
                   (_box(0, 0, 0.43, 0.47, 0.44, 0.42),) + _legs(0.19, 0.18, 0.43 - g, 0.035)
                   + (_box(0.19, 0.18, 0.47 + g, 0.90, 0.035, 0.035), _box(-0.19, 0.18, 0.47 + g, 0.90, 0.035, 0.035),
                      _box(0, 0.18, 0.72, 0.88, 2 * (0.19 - 0.0175 - g), 0.02)),
                   {"carry": GraspSpec("sides", parts=(5, 6), height=0.82, inset=0.0175),
                    "push": GraspSpec("top", parts=(5, 6), lateral=0.19, inset=0.0175, hand_point=0.8),
                    "pull": GraspSpec("sides", parts=(5, 6), height=0.82, inset=0.0175)}),
        ObjectSpec("whitechair", "white chair",
                   (_box(0, 0, 0.42, 0.47, 0.46, 0.44),) + _legs(0.19, 0.18, 0.42 - g, 0.045)
                   + (_box(0, 0.20, 0.47 + g, 0.87, 0.46, 0.04),),
                   {"carry": GraspSpec("sides", parts=(5, 5), height=0.78, inset=0.02),
                    "push": GraspSpec("top", parts=(5, 5), lateral=0.15, inset=0.02),
                    "pull": GraspSpec("sides", parts=(5, 5), height=0.78, inset=0.02)}),
        ObjectSpec("floorlamp", "floor lamp",
                   (Cylinder(0, 0, 0.0, 0.03, 0.14), Cylinder(0, 0, 0.03 + g, 1.45, 0.015),
                    Cylinder(0, 0, 1.45 + g, 1.70, 0.20)),
                   {"carry": GraspSpec("pole", parts=(1, 1), height=1.0, height_right=1.15, hand_point=1.0)},
                   carry_lift=0.18),
        ObjectSpec("clothesstand", "clothes stand",
                   (Cylinder(0, 0, 0.0, 0.035, 0.20), Cylinder(0, 0, 0.035 + g, 1.70, 0.02),
                    Cylinder(0, 0, 1.70 + g, 1.74, 0.035),
                    Box((0.0805, 0, 1.56), (0.12, 0.02, 0.02)), Box((-0.0805, 0, 1.56), (0.12, 0.02, 0.02))),
                   {"carry": GraspSpec("pole", parts=(1, 1), height=1.0, height_right=1.15, hand_point=1.0)},
                   carry_lift=0.18),
        ObjectSpec("tripod", "tripod",
                   tuple(_tripod_leg(a) for a in (math.pi / 2, math.pi / 2 + 2 * math.pi / 3,
                                                  math.pi / 2 + 4 * math.pi / 3))
                   + (Cylinder(0, 0, 0.90, 1.0, 0.05), Cylinder(0, 0, 1.0 + g, 1.35, 0.015),
                      _box(0, 0, 1.35 + g, 1.43, 0.12, 0.08)),
                   {"carry": GraspSpec("pole", parts=(4, 4), height=1.06, height_right=1.22, hand_point=1.0)},
                   carry_lift=0.18),
    ]
    return {s.name: s for s in specs}


CATALOG: dict[str, ObjectSpec] = _catalog()


def object_names() -> tuple[str, ...]:
    """Names of all catalogue objects (sorted)."""
    return tuple(sorted(CATALOG))


def get_object(name: str) -> ObjectSpec:
    try:
        return CATALOG[name]
    except KeyError:
        raise KeyError(f"unknown synthetic object {name!r}; choose from {object_names()}") from None


#: stretch range of the held-out shapes per axis (x, y, z): new proportions, still graspable by the same rules
UNSEEN_STRETCH = ((0.8, 1.25), (0.8, 1.25), (0.85, 1.2))


def _stretched(part: Primitive, f: np.ndarray) -> Primitive:
    """``part`` under the axis scaling ``diag(f)``; a cylinder's radius scales by ``min(fx, fy)``, so it stays
    inside the scaled (elliptic) cylinder and disjoint parts stay disjoint."""
    if isinstance(part, Cylinder):
        return Cylinder(part.cx * f[0], part.cy * f[1], part.z0 * f[2], part.z1 * f[2], part.radius * min(f[0], f[1]))
    return Box(tuple(np.asarray(part.centre) * f), tuple(np.asarray(part.size) * f))


def unseen_objects(count: int, seed: int = 0) -> tuple[ObjectSpec, ...]:
    """``count`` held-out shapes: catalogue objects (axis-aligned parts only) with new proportions.

    Shape ``k`` stretches base object ``k`` (in a seeded order) along x, y and z by factors drawn from
    :data:`UNSEEN_STRETCH`, grasp heights, insets and lateral offsets with it; it is named ``{base}unseen{k}``
    (no underscore: names are the middle of ``sub{N}_{object}_{idx}``) and keeps the base's display name.
    """
    if count < 0:
        raise ValueError(f"unseen_objects: count must be >= 0, got {count}")
    bases = [n for n in object_names() if all(isinstance(p, Cylinder) or p.rotation == _IDENTITY
                                               for p in CATALOG[n].parts)]
    order = np.random.default_rng([int(seed), 7727]).permutation(len(bases))
    out = []
    for k in range(count):
        base = CATALOG[bases[int(order[k % len(bases)])]]
        rng = np.random.default_rng([int(seed), 7727, k])
        f = np.array([rng.uniform(lo, hi) for lo, hi in UNSEEN_STRETCH])
        grasps = {a: replace(g, height=g.height * f[2], height_right=g.height_right * f[2], lateral=g.lateral * f[0],
                             inset=g.inset * f[1]) for a, g in base.grasps.items()}
        out.append(ObjectSpec(f"{base.name}unseen{k}", base.display, tuple(_stretched(p, f) for p in base.parts),
                              grasps, None if base.carry_lift is None else base.carry_lift * f[2], base.scale_range))
    return tuple(out)


def write_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a plain OBJ (``v`` and 1-based ``f`` lines only), so readers get exactly these vertices."""
    lines = ["# mamihoi synthetic object"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(vertices, np.float64)]
    lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(faces, np.int64) + 1]
    atomic_write(path, "\n".join(lines) + "\n")
