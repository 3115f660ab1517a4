"""Animated previews (GIF) of sampled interactions with matplotlib + imageio: skeleton, object mesh, floor and
waypoints, one panel per motion (e.g. the sample beside its ground truth), for a person to look at.

Bones of the body's left side are blue, the right side red, the spine grey; a hand marker turns green on frames
whose contact channel exceeds 0.5. Waypoints are drawn as crosses on the floor (x, y given) and a black dot
(the final x, y, z). The camera is fixed for the whole clip, framing every panel alike.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mamihoi.body.skeleton import LEFT_MIDDLE, NUM_JOINTS, PARENTS, RIGHT_MIDDLE

__all__ = ["PreviewPanel", "render_preview", "preview_faces", "panels_from_arrays"]

_OBJECT_COLOUR = (0.95, 0.65, 0.25)
_SIDES = {"left": (0.12, 0.35, 0.85), "right": (0.85, 0.2, 0.15), "centre": (0.35, 0.35, 0.35)}


def _side(joint: int) -> str:
    from mamihoi.body.skeleton import JOINT_NAMES

    name = JOINT_NAMES[joint]
    return "left" if name.startswith("left") else "right" if name.startswith("right") else "centre"


@dataclass
class PreviewPanel:
    """One animated panel.

    Attributes:
        title: panel title. joints: ``[T, 24, 3]`` metres, z up. object_vertices: ``[T, V, 3]`` or None.
        contacts: ``[T, 4]`` contact channels (left hand, right hand, ...) or None.
    """

    title: str
    joints: np.ndarray
    object_vertices: np.ndarray | None = None
    contacts: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, dtype=np.float32)
        if self.joints.ndim != 3 or self.joints.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"PreviewPanel.joints: expected [T, {NUM_JOINTS}, 3], got {list(self.joints.shape)}")
        frames = self.joints.shape[0]
        if self.object_vertices is not None:
            self.object_vertices = np.asarray(self.object_vertices, dtype=np.float32)
            if self.object_vertices.ndim != 3 or self.object_vertices.shape[0] != frames:
                raise ValueError(f"PreviewPanel.object_vertices: expected [{frames}, V, 3], got "
                                 f"{list(self.object_vertices.shape)}")
        if self.contacts is not None and np.asarray(self.contacts).shape[:1] != (frames,):
            raise ValueError(f"PreviewPanel.contacts: expected [{frames}, 4], got {list(np.shape(self.contacts))}")


def preview_faces(
    rest_vertices: np.ndarray, faces: np.ndarray, *, max_faces: int = 600,
) -> tuple[np.ndarray, np.ndarray]:
    """Faces to draw: the mesh's own when it has at most ``max_faces``, else a vertex-clustering decimation.

    The decimation snaps vertices to a grid (coarser until at most ``max_faces`` faces remain), keeps one
    original vertex per occupied cell and drops the faces that collapse. Winding is kept.

    Returns ``(vertex_index [V'], faces [F', 3])``: the preview mesh is ``vertices[:, vertex_index]`` with
    ``faces`` indexing into it.
    """
    vertices = np.asarray(rest_vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return np.arange(len(vertices)), faces
    low, extent = vertices.min(axis=0), float(np.ptp(vertices, axis=0).max()) or 1.0
    for cells in (48, 32, 24, 16, 12, 8, 6, 4):
        keys = np.floor((vertices - low) / (extent / cells)).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        merged = inverse.reshape(-1)[faces]
        keep = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) & (merged[:, 0] != merged[:, 2])
        merged = np.unique(merged[keep], axis=0)
        if len(merged) <= max_faces:
            break
    used = np.unique(merged)
    remap = np.full(len(first), -1)
    remap[used] = np.arange(len(used))
    return first[used], remap[merged]


def _shade(triangles: np.ndarray) -> np.ndarray:
    """Lambert-shaded RGB per triangle ``[F, 3, 3] -> [F, 3]`` (light from above, two-sided)."""
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.4, -0.5, 0.77]) / np.linalg.norm([-0.4, -0.5, 0.77])
    return np.clip((0.45 + 0.55 * np.abs(normal @ light))[:, None] * np.array(_OBJECT_COLOUR)[None], 0.0, 1.0)


def _bone_path(joints: np.ndarray, bones: Sequence[tuple[int, int]]) -> np.ndarray:
    """``[T, 24, 3]`` -> ``[T, 3 * len(bones), 3]``: parent, child, NaN for each bone (one polyline)."""
    parent = joints[:, [p for p, _ in bones]]
    child = joints[:, [c for _, c in bones]]
    gap = np.full_like(parent, np.nan)
    return np.stack([parent, child, gap], axis=2).reshape(joints.shape[0], -1, 3)


def render_preview(
    path: str | Path,
    panels: Sequence[PreviewPanel],
    *,
    faces: np.ndarray | None = None,
    waypoints: np.ndarray | None = None,
    title: str = "",
    fps: int = 15,
    stride: int = 2,
    panel_size: float = 4.0,
    dpi: int = 80,
    elevation: float = 22.0,
    azimuth: float = -60.0,
) -> Path:
    """Render ``panels`` side by side as an animated GIF at ``path`` (written atomically).

    Args:
        panels: motions of equal length T. faces: ``[F, 3]`` faces of the panels' object vertices.
        waypoints: ``[K, 3]`` given object COM positions (z NaN where only x, y are given).
        title: figure title (the frame number is appended). fps: playback rate of the GIF.
        stride: draw every ``stride``-th frame (30 fps data at stride 2 plays in real time at 15 fps).
        panel_size: inches per panel. dpi: resolution. elevation, azimuth: camera angles in degrees.
    """
    import imageio.v3 as iio
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    if not panels:
        raise ValueError("render_preview: no panels")
    frames = panels[0].joints.shape[0]
    if any(p.joints.shape[0] != frames for p in panels):
        raise ValueError(f"render_preview: panels differ in length {[p.joints.shape[0] for p in panels]}")
    if stride < 1 or fps < 1:
        raise ValueError(f"render_preview: stride and fps must be >= 1, got {stride}, {fps}")
    if any(p.object_vertices is not None for p in panels) and faces is None:
        raise ValueError("render_preview: object vertices given without faces")

    points = [p.joints.reshape(-1, 3) for p in panels]
    points += [p.object_vertices.reshape(-1, 3) for p in panels if p.object_vertices is not None]
    cloud = np.concatenate(points)
    lo, hi = np.nanmin(cloud, axis=0), np.nanmax(cloud, axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi[:2] - lo[:2])) / 2 + 0.2, 1.0)
    top = max(float(hi[2]) + 0.1, 2.0)  # metres shown above the floor (same scale as x, y)

    bones = {side: [(PARENTS[j], j) for j in range(1, NUM_JOINTS) if _side(j) == side] for side in _SIDES}
    figure = Figure(figsize=(panel_size * len(panels), panel_size), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    heading = figure.suptitle(title, fontsize=8)
    ticks = np.arange(np.ceil(-half / 0.5), np.floor(half / 0.5) + 1) * 0.5  # 0.5 m floor grid
    floor = [((centre[0] + x, centre[1] - half, 0.0), (centre[0] + x, centre[1] + half, 0.0)) for x in ticks]
    floor += [((centre[0] - half, centre[1] + y, 0.0), (centre[0] + half, centre[1] + y, 0.0)) for y in ticks]
    updates = []
    for column, panel in enumerate(panels):
        axis = figure.add_subplot(1, len(panels), column + 1, projection="3d")
        axis.set_title(panel.title, fontsize=9, y=0.92)
        axis.view_init(elev=elevation, azim=azimuth)
        axis.set_xlim(centre[0] - half, centre[0] + half)
        axis.set_ylim(centre[1] - half, centre[1] + half)
        axis.set_zlim(0.0, top)
        axis.set_box_aspect((1.0, 1.0, top / (2 * half)), zoom=1.25)
        axis.set_axis_off()
        axis.add_collection3d(Line3DCollection(floor, colors=(0.75, 0.75, 0.75), linewidths=0.5))
        if waypoints is not None and len(waypoints):
            flat = ~np.isfinite(waypoints[:, 2])
            axis.scatter(waypoints[flat, 0], waypoints[flat, 1], np.zeros(flat.sum()), marker="x", color="k", s=18)
            axis.scatter(waypoints[~flat, 0], waypoints[~flat, 1], waypoints[~flat, 2], marker="o", color="k", s=10)
        lines = {side: (axis.plot([], [], [], color=colour, lw=1.8)[0], _bone_path(panel.joints, bones[side]))
                 for side, colour in _SIDES.items()}
        hands = [axis.plot([], [], [], marker="o", ms=4, ls="", color="0.2")[0] for _ in range(2)]
        mesh = None
        if panel.object_vertices is not None:
            mesh = Poly3DCollection([], linewidths=0.0, alpha=0.9)
            axis.add_collection3d(mesh)
        updates.append((panel, lines, hands, mesh))
    figure.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.93, wspace=0.0)

    images = []
    for t in range(0, frames, stride):
        for panel, lines, hands, mesh in updates:
            for line, path_points in lines.values():
                line.set_data_3d(path_points[t, :, 0], path_points[t, :, 1], path_points[t, :, 2])
            for side, (marker, joint) in enumerate(zip(hands, (LEFT_MIDDLE, RIGHT_MIDDLE))):
                x, y, z = panel.joints[t, joint]
                marker.set_data_3d([x], [y], [z])
                touching = panel.contacts is not None and float(panel.contacts[t, side]) > 0.5
                marker.set_color((0.1, 0.75, 0.2) if touching else (0.2, 0.2, 0.2))
            if mesh is not None:
                triangles = panel.object_vertices[t][faces]
                mesh.set_verts(triangles)
                mesh.set_facecolor(_shade(triangles))
        heading.set_text(f"{title}  frame {t}/{frames - 1}".strip())
        canvas.draw()
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from mamihoi.viz.export import atomic_path

    temporary = atomic_path(path)
    try:
        iio.imwrite(temporary, np.stack(images), extension=".gif", duration=int(round(1000 / fps)), loop=0)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    return path


def panels_from_arrays(
    arrays: Mapping[str, np.ndarray], rest_vertices: np.ndarray | None = None, faces: np.ndarray | None = None,
    *, max_faces: int = 500,
) -> tuple[list[PreviewPanel], np.ndarray | None]:
    """Sample and ground-truth panels from the arrays of :func:`mamihoi.viz.export.sequence_arrays`.

    Returns ``(panels, preview_faces)``; without ``rest_vertices`` the panels have no object mesh.
    """
    from mamihoi.viz.export import object_vertices

    index, drawn_faces = (None, None) if rest_vertices is None else preview_faces(rest_vertices, faces,
                                                                                  max_faces=max_faces)
    panels = []
    for prefix, name in (("", "sample"), ("gt_", "ground truth")):
        verts = None
        if rest_vertices is not None:
            verts = object_vertices(rest_vertices, arrays[f"{prefix}obj_com"], arrays[f"{prefix}obj_rot"],
                                    float(arrays["obj_scale"]))[:, index]
        panels.append(PreviewPanel(name, arrays[f"{prefix}global_jpos"], verts, arrays[f"{prefix}contacts"]))
    return panels, drawn_faces
