"""Animated previews (GIF) of sampled interactions with matplotlib + Pillow: skeleton (or the SMPL-X body mesh
when an SMPL-X model folder is configured, :mod:`mamihoi.viz.body_mesh`), object mesh, floor and waypoints, one
panel per motion (e.g. the sample beside its ground truth), for a person to look at.

Bones of the body's left side are blue, the right side red, the spine grey. The middle fingers and toes carry a
marker that turns large and green on frames whose contact channel (left hand, right hand, left foot, right foot)
exceeds 0.5. The given object positions are drawn in every panel: a cross on the floor under each waypoint and a
hollow circle where x, y and z are given (start and end). A legend under the panels keys all of this; each panel
is framed on its own motion (layout in :mod:`mamihoi.viz.layout`), the camera fixed for the whole clip.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mamihoi.body.skeleton import NUM_JOINTS, PARENTS
from mamihoi.viz.body_mesh import BODY_MESH_COLOUR
from mamihoi.viz.layout import OBJECT_COLOUR as _OBJECT_COLOUR
from mamihoi.viz.layout import SIDE_COLOURS as _SIDES

__all__ = ["PreviewPanel", "render_preview", "preview_faces", "panels_from_arrays"]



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
        body_vertices: ``[T, Vb, 3]`` body mesh drawn instead of the bones, with body_faces ``[Fb, 3]``, or None.
    """

    title: str
    joints: np.ndarray
    object_vertices: np.ndarray | None = None
    contacts: np.ndarray | None = None
    body_vertices: np.ndarray | None = None
    body_faces: np.ndarray | None = None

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
        if (self.body_vertices is None) != (self.body_faces is None):
            raise ValueError("PreviewPanel: give body_vertices and body_faces together (or neither)")
        if self.body_vertices is not None:
            self.body_vertices = np.asarray(self.body_vertices, dtype=np.float32)
            self.body_faces = np.asarray(self.body_faces, dtype=np.int64)
            if (self.body_vertices.ndim != 3 or self.body_vertices.shape[0] != frames
                    or self.body_faces.max() >= self.body_vertices.shape[1]):
                raise ValueError(f"PreviewPanel.body_vertices: expected [{frames}, V, 3] with body_faces indexing V, "
                                 f"got {list(self.body_vertices.shape)}")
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


def _shade(triangles: np.ndarray, colour: Sequence[float] = _OBJECT_COLOUR) -> np.ndarray:
    """Lambert-shaded RGB per triangle ``[F, 3, 3] -> [F, 3]`` (light from above, two-sided)."""
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.4, -0.5, 0.77]) / np.linalg.norm([-0.4, -0.5, 0.77])
    return np.clip((0.45 + 0.55 * np.abs(normal @ light))[:, None] * np.array(colour)[None], 0.0, 1.0)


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
    shared_view: bool = False,
    colours: int = 32,
) -> Path:
    """Render ``panels`` side by side as an animated GIF at ``path`` (written atomically).

    Each panel is framed on its own motion: the bounding box of its joints and object over all frames and of the
    waypoints, 10 cm margin, floor included, equal scale on x, y, z (``shared_view``: one box for all panels).
    The title is wrapped to the figure width; a legend under the panels keys colours and markers.

    Args:
        panels: motions of equal length T. faces: ``[F, 3]`` faces of the panels' object vertices.
        waypoints: ``[K, 3]`` given object COM positions, metres (z NaN where only x, y are given).
        title: figure title. fps: playback rate of the GIF.
        stride: draw every ``stride``-th frame (30 fps data at stride 2 plays in real time at 15 fps).
        panel_size: inches per panel (square). dpi: resolution. elevation, azimuth: camera angles in degrees.
        shared_view: frame every panel alike. colours: GIF palette size (2-256).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from mamihoi.viz.layout import (
        CONTACT_COLOUR, CONTACT_JOINTS, FREE_COLOUR, contact_frames, fit_view, frame_limits, legend_handles,
        title_width, wrap_title, write_gif,
    )

    if not panels:
        raise ValueError("render_preview: no panels")
    frames = panels[0].joints.shape[0]
    if any(p.joints.shape[0] != frames for p in panels):
        raise ValueError(f"render_preview: panels differ in length {[p.joints.shape[0] for p in panels]}")
    if stride < 1 or fps < 1:
        raise ValueError(f"render_preview: stride and fps must be >= 1, got {stride}, {fps}")
    if any(p.object_vertices is not None for p in panels) and faces is None:
        raise ValueError("render_preview: object vertices given without faces")
    given = np.zeros((0, 3)) if waypoints is None else np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    flat = ~np.isfinite(given[:, 2])
    on_floor = np.concatenate([given[:, :2], np.zeros((len(given), 1))], axis=1)  # every waypoint's xy mark
    limits = [frame_limits(p.joints, *([] if p.object_vertices is None else [p.object_vertices]), on_floor,
                           given[~flat]) for p in panels]
    if shared_view:
        limits = [(np.min([lo for lo, _ in limits], axis=0), np.max([hi for _, hi in limits], axis=0))] * len(panels)

    width = panel_size * len(panels)
    heading = wrap_title(title, title_width(width - 0.2, 9.0)) if title else ""
    head = (heading.count("\n") + 1) * 9.0 * 1.3 / 72 + 0.12 if heading else 0.05
    handles = legend_handles(objects=faces is not None, waypoints=len(given) > 0,
                             contacts=any(p.contacts is not None for p in panels))
    columns = min(len(handles), max(1, int(width / 1.45)))
    foot = -(-len(handles) // columns) * 0.17 + 0.12
    height = panel_size + head + foot
    figure = Figure(figsize=(width, height), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    if heading:
        figure.text(0.5, 1 - 0.06 / height, heading, ha="center", va="top", fontsize=9)
    figure.legend(handles=handles, loc="lower center", ncol=columns, fontsize=7, frameon=False,
                  bbox_to_anchor=(0.5, 0.0), handlelength=1.5, columnspacing=1.0)
    counter = figure.text(0.995, foot / height, "", ha="right", va="bottom", fontsize=7, color="0.3")
    bones = {side: [(PARENTS[j], j) for j in range(1, NUM_JOINTS) if _side(j) == side] for side in _SIDES}
    updates = []
    for column, (panel, (lo, hi)) in enumerate(zip(panels, limits)):
        axis = figure.add_axes((column / len(panels), foot / height, 1 / len(panels), panel_size / height),
                               projection="3d")
        axis.view_init(elev=elevation, azim=azimuth)
        axis.set_axis_off()
        fit_view(axis, lo, hi)
        axis.text2D(0.5, 0.99, panel.title, transform=axis.transAxes, ha="center", va="top", fontsize=9)
        axis.add_collection3d(Line3DCollection(_floor_grid(lo, hi), colors=(0.8, 0.8, 0.8), linewidths=0.5))
        if len(given):
            axis.scatter(on_floor[:, 0], on_floor[:, 1], on_floor[:, 2], marker="x", color="k", s=22,
                         depthshade=False)
            axis.scatter(*given[~flat].T, marker="o", facecolors="none", edgecolors="k", s=22, depthshade=False)
        lines = {} if panel.body_vertices is not None else {
            side: (axis.plot([], [], [], color=colour, lw=1.8)[0], _bone_path(panel.joints, bones[side]))
            for side, colour in _SIDES.items()}
        body = None
        if panel.body_vertices is not None:
            body = Poly3DCollection([], linewidths=0.0)
            axis.add_collection3d(body)
        marks = axis.scatter(*panel.joints[0, list(CONTACT_JOINTS)].T, s=8, depthshade=False)
        mesh = None
        if panel.object_vertices is not None:
            mesh = Poly3DCollection([], linewidths=0.0, alpha=0.9)
            axis.add_collection3d(mesh)
        updates.append((panel, lines, marks, contact_frames(panel.contacts, frames), mesh, body))

    images = []
    for t in range(0, frames, stride):
        for panel, lines, marks, touching, mesh, body in updates:
            for line, path_points in lines.values():
                line.set_data_3d(path_points[t, :, 0], path_points[t, :, 1], path_points[t, :, 2])
            marks._offsets3d = tuple(panel.joints[t, list(CONTACT_JOINTS)].T)
            marks.set_color([CONTACT_COLOUR if c else FREE_COLOUR for c in touching[t]])
            marks.set_sizes(np.where(touching[t], 30.0, 8.0))
            if mesh is not None:
                triangles = panel.object_vertices[t][faces]
                mesh.set_verts(triangles)
                mesh.set_facecolor(_shade(triangles))
            if body is not None:
                triangles = panel.body_vertices[t][panel.body_faces]
                body.set_verts(triangles)
                body.set_facecolor(_shade(triangles, BODY_MESH_COLOUR))
        counter.set_text(f"frame {t}/{frames - 1}")
        canvas.draw()
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    key = [CONTACT_COLOUR, FREE_COLOUR, _OBJECT_COLOUR, (0.0, 0.0, 0.0), *_SIDES.values(), BODY_MESH_COLOUR]
    return write_gif(path, images, fps=fps, colours=colours, keep=key)


def _floor_grid(lo: np.ndarray, hi: np.ndarray, step: float = 0.5) -> list:
    """Segments of a ``step``-metre floor grid (z = 0) over the x, y range of ``lo..hi``."""
    xs = np.arange(np.ceil(lo[0] / step), np.floor(hi[0] / step) + 1) * step
    ys = np.arange(np.ceil(lo[1] / step), np.floor(hi[1] / step) + 1) * step
    return ([((x, lo[1], 0.0), (x, hi[1], 0.0)) for x in xs] + [((lo[0], y, 0.0), (hi[0], y, 0.0)) for y in ys])


def panels_from_arrays(
    arrays: Mapping[str, np.ndarray], rest_vertices: np.ndarray | None = None, faces: np.ndarray | None = None,
    *, max_faces: int = 500, body_model_folder: str | os.PathLike | None = None, max_body_faces: int = 800,
) -> tuple[list[PreviewPanel], np.ndarray | None]:
    """Sample and ground-truth panels from the arrays of :func:`mamihoi.viz.export.sequence_arrays`.

    Returns ``(panels, preview_faces)``; without ``rest_vertices`` the panels have no object mesh. With
    ``body_model_folder`` (SMPL-X, ``smplx/SMPLX_NEUTRAL.npz``) each panel draws the body mesh, decimated to at
    most ``max_body_faces`` faces (:func:`preview_faces`), instead of the skeleton.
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
        body_vertices = body_faces = None
        if body_model_folder is not None:
            from mamihoi.viz.body_mesh import smplx_mesh_frames

            body_vertices, all_faces = smplx_mesh_frames(arrays[f"{prefix}joint_rot"],
                                                         arrays[f"{prefix}global_jpos"][:, 0], body_model_folder)
            keep, body_faces = preview_faces(body_vertices[0], all_faces, max_faces=max_body_faces)
            body_vertices = body_vertices[:, keep]
        panels.append(PreviewPanel(name, arrays[f"{prefix}global_jpos"], verts, arrays[f"{prefix}contacts"],
                                   body_vertices, body_faces))
    return panels, drawn_faces
