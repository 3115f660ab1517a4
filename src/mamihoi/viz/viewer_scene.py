"""The viewer's scene as plain data: :func:`build_scene` turns a :class:`~mamihoi.viz.viewer_data.ViewerResult`
into :class:`SceneNode` s (what to create, and which property changes per frame), which
:mod:`mamihoi.viz.viewer` records into viser. Kept free of viser so it is tested on its own.

Colours follow the GIF previews: the sample's bones blue (left), red (right), grey (spine), its object orange;
the ground truth is drawn beside it (its group frame offset sideways) in violet with a teal object. Hand and foot
markers turn large and green on frames whose contact channel exceeds 0.5. Waypoints: black spheres where x, y, z
are given, grey discs on the floor where only x, y are.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mamihoi.body.skeleton import HEAD, NUM_JOINTS, PARENTS
from mamihoi.viz.body_mesh import BODY_MESH_COLOUR
from mamihoi.viz.layout import CONTACT_COLOUR, CONTACT_JOINTS, FREE_COLOUR, OBJECT_COLOUR, SIDE_COLOURS, contact_frames
from mamihoi.viz.viewer_data import ViewerMotion, ViewerResult

__all__ = ["SceneNode", "Palette", "SAMPLE_PALETTE", "GROUND_TRUTH_PALETTE", "build_scene", "rgb8", "bone_colours",
           "matrix_to_wxyz", "ground_truth_offset", "camera_pose"]


def rgb8(colour: tuple[float, float, float]) -> tuple[int, int, int]:
    """RGB 0-1 -> 0-255."""
    return tuple(int(round(255 * c)) for c in colour)  # type: ignore[return-value]


@dataclass(frozen=True)
class Palette:
    """Colours of one motion (RGB 0-1): bones per body side, object, body mesh."""

    left: tuple[float, float, float]
    right: tuple[float, float, float]
    centre: tuple[float, float, float]
    object: tuple[float, float, float]
    body: tuple[float, float, float]


SAMPLE_PALETTE = Palette(SIDE_COLOURS["left"], SIDE_COLOURS["right"], SIDE_COLOURS["centre"], OBJECT_COLOUR,
                         BODY_MESH_COLOUR)
GROUND_TRUTH_PALETTE = Palette((0.55, 0.35, 0.80), (0.80, 0.35, 0.70), (0.50, 0.45, 0.58), (0.25, 0.65, 0.65),
                               (0.75, 0.65, 0.85))
#: bones as (parent, child) joint pairs, in joint order
BONES = tuple((PARENTS[j], j) for j in range(1, NUM_JOINTS))


@dataclass
class SceneNode:
    """One viser scene node.

    Attributes:
        name: scene path (``/sample/body/bones``). kind: the viser ``scene.add_<kind>`` to call.
        create: keyword arguments of that call (the values at frame 0 included).
        frames: property -> ``[T, ...]`` value per frame, assigned to the handle on frames where it changes.
        timeline: False for static nodes (created once, outside the recorded timeline). A node's parents are
            created with it, so the children of a timeline node are timeline nodes too.
    """

    name: str
    kind: str
    create: dict[str, Any]
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    timeline: bool = True


def bone_colours(palette: Palette) -> np.ndarray:
    """``[23, 2, 3]`` uint8 colours of the bone segments (both ends alike), by the child joint's side."""
    from mamihoi.body.skeleton import JOINT_NAMES

    sides = ["left" if JOINT_NAMES[c].startswith("left") else "right" if JOINT_NAMES[c].startswith("right")
             else "centre" for _, c in BONES]
    colours = np.array([rgb8(getattr(palette, side)) for side in sides], dtype=np.uint8)
    return np.repeat(colours[:, None], 2, axis=1)


def matrix_to_wxyz(rot: np.ndarray) -> np.ndarray:
    """``[..., 3, 3]`` rotation matrices -> ``[..., 4]`` unit quaternions (w, x, y, z), float32."""
    import torch

    from mamihoi.body.rotations import matrix_to_quaternion

    return matrix_to_quaternion(torch.from_numpy(np.asarray(rot, dtype=np.float64))).float().numpy()


def contact_colours(contacts: np.ndarray | None, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame colours ``[T, 4, 3]`` uint8 of the hand / foot markers (contact green, else grey) and the
    flags ``[T, 4]`` bool they come from (channel > 0.5)."""
    flags = contact_frames(contacts, frames)
    colours = np.where(flags[..., None], np.array(rgb8(CONTACT_COLOUR), np.uint8),
                       np.array(rgb8(FREE_COLOUR), np.uint8))
    return colours.astype(np.uint8), flags


def _extent(result: ViewerResult, motion: ViewerMotion) -> tuple[np.ndarray, np.ndarray]:
    """``(lo [3], hi [3])`` of a motion's joints, object centre (+ its radius) and the waypoints."""
    radius = 0.0
    local = result.object_local_vertices()
    if local is not None:
        radius = float(np.linalg.norm(local, axis=1).max())
    points = [motion.joints.reshape(-1, 3), motion.obj_com - radius, motion.obj_com + radius]
    given = result.waypoints[np.isfinite(result.waypoints).all(axis=1)]
    points.append(given)
    cloud = np.concatenate(points)
    return cloud.min(axis=0), cloud.max(axis=0)


def ground_truth_offset(result: ViewerResult, gap: float = 0.6) -> np.ndarray:
    """``[3]`` shift of the ground truth's group: sideways along y, past the sample's extent plus ``gap`` metres."""
    lo, hi = _extent(result, result.sample)
    offset = np.zeros(3, dtype=np.float32)
    if result.ground_truth is not None:
        glo, ghi = _extent(result, result.ground_truth)
        offset[1] = hi[1] - glo[1] + gap
    return offset


def camera_pose(result: ViewerResult, offset: np.ndarray, fov: float) -> tuple[np.ndarray, np.ndarray]:
    """``(position [3], look_at [3])``: a camera from the front-left, above, seeing everything drawn."""
    lo, hi = _extent(result, result.sample)
    if result.ground_truth is not None:
        glo, ghi = _extent(result, result.ground_truth)
        lo, hi = np.minimum(lo, glo + offset), np.maximum(hi, ghi + offset)
    lo[2], hi[2] = min(lo[2], 0.0), max(hi[2], 1.0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.5)
    direction = np.array([1.0, -0.9, 0.55])
    distance = 1.05 * radius / np.tan(fov / 2)
    return centre + distance * direction / np.linalg.norm(direction), centre


def _motion_nodes(group: str, motion: ViewerMotion, result: ViewerResult, palette: Palette,
                  body_mesh: tuple[np.ndarray, np.ndarray] | None) -> list[SceneNode]:
    frames = motion.frames
    joints = motion.joints
    nodes: list[SceneNode] = []
    if body_mesh is None:
        bones = np.stack([joints[:, [p for p, _ in BONES]], joints[:, [c for _, c in BONES]]], axis=2)
        nodes.append(SceneNode(f"{group}/body/bones", "line_segments",
                               {"points": bones[0], "colors": bone_colours(palette), "thickness": 0.04},
                               {"points": bones}))
        nodes.append(SceneNode(f"{group}/body/joints", "point_cloud",
                               {"points": joints[0], "colors": (60, 60, 60), "point_size": 0.03,
                                "point_shape": "circle", "precision": "float32"}, {"points": joints}))
    else:
        vertices, faces = body_mesh
        nodes.append(SceneNode(f"{group}/body/mesh", "mesh_simple",
                               {"vertices": vertices[0], "faces": faces, "color": rgb8(palette.body)},
                               {"vertices": vertices}))
    marks = joints[:, list(CONTACT_JOINTS)]
    colours, _ = contact_colours(motion.contacts, frames)
    nodes.append(SceneNode(f"{group}/body/contacts", "point_cloud",
                           {"points": marks[0], "colors": colours[0], "point_size": 0.08, "point_shape": "circle",
                            "precision": "float32"}, {"points": marks, "colors": colours}))
    wxyz = matrix_to_wxyz(motion.obj_rot)
    local = result.object_local_vertices()
    if local is None:
        nodes.append(SceneNode(f"{group}/object", "frame",
                               {"axes_length": 0.25, "axes_radius": 0.015, "position": motion.obj_com[0],
                                "wxyz": wxyz[0]}, {"position": motion.obj_com, "wxyz": wxyz}))
    else:
        nodes.append(SceneNode(f"{group}/object", "mesh_simple",
                               {"vertices": local, "faces": result.object_faces.astype(np.uint32),
                                "color": rgb8(palette.object), "position": motion.obj_com[0], "wxyz": wxyz[0]},
                               {"position": motion.obj_com, "wxyz": wxyz}))
    return nodes


def build_scene(result: ViewerResult, *, body_meshes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
                gt_offset: np.ndarray | None = None) -> list[SceneNode]:
    """The nodes of ``result``: a static floor, per group (``/sample``, ``/ground_truth``) a static frame at
    the group's offset holding the body (bones + joints, or the SMPL-X mesh of ``body_meshes[group]``:
    ``(vertices [T, V, 3], faces [F, 3])``), contact markers, the object and the waypoints.

    ``gt_offset``: ``[3]`` shift of the ground truth (default :func:`ground_truth_offset`).
    """
    body_meshes = body_meshes or {}
    offset = ground_truth_offset(result) if gt_offset is None else np.asarray(gt_offset, np.float32)
    groups = [("/sample", "sample", result.sample, SAMPLE_PALETTE, np.zeros(3, np.float32))]
    if result.ground_truth is not None:
        groups.append(("/ground_truth", "ground truth", result.ground_truth, GROUND_TRUTH_PALETTE, offset))
    lo, hi = _extent(result, result.sample)
    size = float(max(hi[0] - lo[0], hi[1] - lo[1] + offset[1], 2.0)) * 2.5
    centre = (lo + hi) / 2 + offset / 2
    nodes = [SceneNode("/floor", "grid", {"width": size, "height": size, "plane": "xy", "cell_size": 0.25,
                                          "section_size": 1.0, "position": (float(centre[0]), float(centre[1]), 0.0)},
                       timeline=False)]
    full = np.isfinite(result.waypoints).all(axis=1)
    for group, label, motion, palette, shift in groups:
        nodes.append(SceneNode(group, "frame", {"show_axes": False, "position": shift}))
        nodes += _motion_nodes(group, motion, result, palette, body_meshes.get(group))
        # labels are static world-frame nodes: a label under a recorded group frame is not moved by it
        head = motion.joints[0, HEAD] + shift + np.array([0.0, 0.0, 0.3], np.float32)
        nodes.append(SceneNode(f"/labels{group}", "label", {"text": label, "position": head,
                                                             "anchor": "bottom-center"}, timeline=False))
        if full.any():
            nodes.append(SceneNode(f"{group}/waypoints/xyz", "point_cloud",
                                   {"points": result.waypoints[full], "colors": (20, 20, 20), "point_size": 0.07,
                                    "point_shape": "circle", "precision": "float32"}))
        if (~full).any():
            floor = result.waypoints[~full].copy()
            floor[:, 2] = 0.01
            nodes.append(SceneNode(f"{group}/waypoints/xy", "point_cloud",
                                   {"points": floor, "colors": (110, 110, 110), "point_size": 0.06,
                                    "point_shape": "diamond", "precision": "float32"}))
    return nodes
