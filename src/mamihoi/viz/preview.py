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


def preview_faces(rest_vertices: np.ndarray, faces: np.ndarray, *, max_faces: int = 500) -> tuple[np.ndarray, np.ndarray]:
    """Faces to draw: the mesh's own when it has at most ``max_faces``, else its convex hull's.

    Returns ``(vertex_index [V'], faces [F', 3])``: the preview mesh uses ``vertices[:, vertex_index]``.
    """
    faces = np.asarray(faces)
    if len(faces) <= max_faces:
        return np.arange(len(rest_vertices)), faces
    from scipy.spatial import ConvexHull

    hull = ConvexHull(np.asarray(rest_vertices, dtype=np.float64))
    used = np.unique(hull.simplices)
    remap = np.full(len(rest_vertices), -1)
    remap[used] = np.arange(len(used))
    return used, remap[hull.simplices]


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
    panel_size: float = 3.6,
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
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if not panels:
        raise ValueError("render_preview: no panels")
    frames = panels[0].joints.shape[0]
    if any(p.joints.shape[0] != frames for p in panels):
        raise ValueError(f"render_preview: panels differ in length {[p.joints.shape[0] for p in panels]}")
    if stride < 1 or fps < 1:
        raise ValueError(f"render_preview: stride and fps must be >= 1, got {stride}, {fps}")
    if any(p.object_vertices is not None for p in panels) and faces is None:
        raise ValueError("render_preview: object vertices given without faces")

    points = [p.joints.reshape(-1, 3)] + [p.object_vertices.reshape(-1, 3) for p in panels
                                          if p.object_vertices is not None]
    cloud = np.concatenate(points)
    lo, hi = np.nanmin(cloud, axis=0), np.nanmax(cloud, axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi[:2] - lo[:2])) / 2 + 0.3, 1.0)
    top = max(float(hi[2]) + 0.1, 2.0)

    bones = {side: [(PARENTS[j], j) for j in range(1, NUM_JOINTS) if _side(j) == side] for side in _SIDES}
    figure = plt.figure(figsize=(panel_size * len(panels), panel_size), dpi=dpi)
    heading = figure.suptitle(title, fontsize=8)
    updates = []
    for column, panel in enumerate(panels):
        axis = figure.add_subplot(1, len(panels), column + 1, projection="3d")
        axis.set_title(panel.title, fontsize=9)
        axis.view_init(elev=elevation, azim=azimuth)
        axis.set_xlim(centre[0] - half, centre[0] + half)
        axis.set_ylim(centre[1] - half, centre[1] + half)
        axis.set_zlim(0.0, top)
        axis.set_box_aspect((1.0, 1.0, top / (2 * half)))
        axis.tick_params(labelsize=5)
        grid = np.linspace(-half, half, 9)
        for offset in grid:
            axis.plot([centre[0] + offset] * 2, [centre[1] - half, centre[1] + half], [0, 0], color="0.85", lw=0.5)
            axis.plot([centre[0] - half, centre[0] + half], [centre[1] + offset] * 2, [0, 0], color="0.85", lw=0.5)
        if waypoints is not None and len(waypoints):
            flat = ~np.isfinite(waypoints[:, 2])
            axis.scatter(waypoints[flat, 0], waypoints[flat, 1], np.zeros(flat.sum()), marker="x", color="k", s=18)
            axis.scatter(waypoints[~flat, 0], waypoints[~flat, 1], waypoints[~flat, 2], marker="o", color="k", s=10)
        lines = {side: (axis.plot([], [], [], color=colour, lw=1.6)[0], _bone_path(panel.joints, bones[side]))
                 for side, colour in _SIDES.items()}
        hands = [axis.plot([], [], [], marker="o", ms=4, ls="", color="0.2")[0] for _ in range(2)]
        mesh = None
        if panel.object_vertices is not None:
            mesh = Poly3DCollection([], facecolor=(0.95, 0.65, 0.2, 0.55), edgecolor=(0.5, 0.3, 0.1, 0.4), lw=0.3)
            axis.add_collection3d(mesh)
        updates.append((panel, lines, hands, mesh))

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
                mesh.set_verts(panel.object_vertices[t][faces])
        heading.set_text(f"{title}  frame {t}/{frames - 1}".strip())
        figure.canvas.draw()
        images.append(np.asarray(figure.canvas.buffer_rgba())[..., :3].copy())
    plt.close(figure)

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
