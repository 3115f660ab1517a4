"""Still frame strips of an interaction: a few frames side by side, each a 3D matplotlib view of the skeleton,
the object (a shaded mesh, or a point cloud without faces) and a floor grid. Headless (Agg canvas).

Bones of the body's left side are blue, the right side red, the spine grey. Every panel uses the same camera and
the same size of view (centred on that frame, equal scale on x, y, z, zoomed to fill the panel), with a 0.5 m
floor grid, so panels compare directly. The title is wrapped to the strip's width; a legend keys the colours.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mamihoi.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

__all__ = ["render_frame_strip", "posed_object_vertices"]

_COLOURS = {"left": (0.12, 0.35, 0.85), "right": (0.85, 0.2, 0.15), "centre": (0.35, 0.35, 0.35)}
_OBJECT_COLOUR = (0.95, 0.65, 0.25)


def _as_numpy(x, name: str) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected an array or tensor, got {type(x).__name__}") from exc


def posed_object_vertices(rest_vertices, obj_rot, obj_trans, obj_scale=1.0) -> np.ndarray:
    """World vertices of the dataset convention ``v_t = s_t R_t v + t_t``.

    Args:
        rest_vertices: ``[V, 3]``; obj_rot: ``[T, 3, 3]``; obj_trans: ``[T, 3]`` or ``[T, 3, 1]``;
            obj_scale: scalar or ``[T]``.

    Returns:
        ``[T, V, 3]``.
    """
    v = _as_numpy(rest_vertices, "rest_vertices")
    rot = _as_numpy(obj_rot, "obj_rot")
    trans = _as_numpy(obj_trans, "obj_trans")
    if trans.ndim == 3 and trans.shape[-1] == 1:
        trans = trans[..., 0]
    if v.ndim != 2 or v.shape[1] != 3 or rot.ndim != 3 or rot.shape[1:] != (3, 3) or trans.shape != (len(rot), 3):
        raise ValueError(f"posed_object_vertices: expected rest_vertices [V, 3], obj_rot [T, 3, 3], obj_trans [T, 3]; "
                         f"got {list(v.shape)}, {list(rot.shape)}, {list(trans.shape)}")
    scale = np.broadcast_to(_as_numpy(obj_scale, "obj_scale"), (len(rot),))
    return scale[:, None, None] * np.einsum("tij,vj->tvi", rot, v) + trans[:, None, :]


def _shaded(triangles: np.ndarray) -> np.ndarray:
    """Lambert-shaded RGB per triangle ``[F, 3, 3] -> [F, 3]`` (light from above and the camera side)."""
    normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.4, -0.5, 0.77])
    intensity = 0.45 + 0.55 * np.abs(normal @ (light / np.linalg.norm(light)))
    return np.clip(intensity[:, None] * np.asarray(_OBJECT_COLOUR)[None], 0.0, 1.0)


def _side(joint: int) -> str:
    name = JOINT_NAMES[joint]
    return "left" if name.startswith("left") else "right" if name.startswith("right") else "centre"


def _pick_frames(frames: int | Sequence[int], total: int) -> list[int]:
    if isinstance(frames, (int, np.integer)):
        if frames < 1:
            raise ValueError(f"render_frame_strip: frames must be >= 1, got {frames}")
        return sorted({int(round(x)) for x in np.linspace(0, total - 1, int(frames))})
    chosen = [int(f) for f in frames]
    bad = [f for f in chosen if not -total <= f < total]
    if not chosen or bad:
        raise ValueError(f"render_frame_strip: frame indices {bad or chosen} outside a {total}-frame motion")
    return [f % total for f in chosen]


def render_frame_strip(
    joints,
    object_vertices=None,
    *,
    object_faces=None,
    frames: int | Sequence[int] = 4,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    elev: float = 18.0,
    azim: float = -60.0,
    panel_size: float = 3.2,
    dpi: int = 100,
    max_object_points: int = 1500,
):
    """Draw selected frames of a motion side by side.

    Args:
        joints: ``[T, 24, 3]`` joint positions, metres, z up (array or tensor).
        object_vertices: ``[T, V, 3]`` world object vertices (see :func:`posed_object_vertices`), or None.
        object_faces: ``[F, 3]`` triangle indices into the vertices: draws a shaded mesh; without it the
            object is a point cloud of at most ``max_object_points`` vertices.
        frames: how many evenly spaced frames to show, or the list of frame indices.
        path: when given, the PNG is written there (parent folders created).
        title: figure title. elev, azim: camera angles in degrees. panel_size: inches per panel. dpi: resolution.

    Returns:
        the matplotlib ``Figure`` (not attached to pyplot; close it or let it be collected).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    joints = _as_numpy(joints, "joints")
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"render_frame_strip: joints must be [T, {NUM_JOINTS}, 3], got {list(joints.shape)}")
    total = joints.shape[0]
    verts = None
    if object_vertices is not None:
        verts = _as_numpy(object_vertices, "object_vertices")
        if verts.ndim != 3 or verts.shape[0] != total or verts.shape[2] != 3:
            raise ValueError(f"render_frame_strip: object_vertices must be [{total}, V, 3], got {list(verts.shape)}")
    faces = None
    if object_faces is not None:
        if verts is None:
            raise ValueError("render_frame_strip: object_faces given without object_vertices")
        faces = np.asarray(_as_numpy(object_faces, "object_faces"), dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= verts.shape[1]:
            raise ValueError(f"render_frame_strip: object_faces must be [F, 3] indices below {verts.shape[1]}")
    shown = _pick_frames(frames, total)

    # One cube size for all panels (the largest per-frame extent), centred on each frame's content: the body
    # and the part of the object within 1.5 m of the root (a far object is drawn but may leave the view).
    centres, halves = [], []
    for frame in shown:
        pts = joints[frame]
        if verts is not None:
            near = np.linalg.norm(verts[frame, :, :2] - joints[frame, 0, :2], axis=-1) < 1.5
            pts = np.concatenate([pts, verts[frame][near]])
        lo, hi = pts.min(0), pts.max(0)
        centres.append((lo + hi) / 2.0)
        halves.append(max(float((hi - lo)[:2].max()) / 2.0, float(hi[2]) / 2.0))
    half = max(max(halves), 0.9) + 0.1

    from mamihoi.viz.layout import fit_view, legend_handles, title_width, wrap_title

    width = panel_size * len(shown)
    heading = wrap_title(title, title_width(width - 0.2, 10.0)) if title else ""
    head = (heading.count("\n") + 1) * 10.0 * 1.3 / 72 + 0.1 if heading else 0.0
    handles = legend_handles(objects=verts is not None, waypoints=False, contacts=False)
    foot = 0.3
    height = panel_size + head + foot
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    if heading:
        fig.text(0.5, 1 - 0.05 / height, heading, ha="center", va="top", fontsize=10)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    bones = [(j, PARENTS[j]) for j in range(1, NUM_JOINTS)]
    colours = [_COLOURS[_side(j)] for j, _ in bones]
    for i, frame in enumerate(shown):
        ax = fig.add_axes((i / len(shown), foot / height, 1 / len(shown), panel_size / height), projection="3d")
        centre = centres[i]
        x_lim, y_lim = (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)
        ticks = np.arange(np.ceil(x_lim[0] / 0.5), np.floor(x_lim[1] / 0.5) + 1) * 0.5  # 0.5 m floor grid
        floor = [((x, y_lim[0], 0.0), (x, y_lim[1], 0.0)) for x in ticks]
        ticks = np.arange(np.ceil(y_lim[0] / 0.5), np.floor(y_lim[1] / 0.5) + 1) * 0.5
        floor += [((x_lim[0], y, 0.0), (x_lim[1], y, 0.0)) for y in ticks]
        ax.add_collection3d(Line3DCollection(floor, colors=(0.75, 0.75, 0.75), linewidths=0.5))
        if verts is not None:
            if faces is not None:
                triangles = verts[frame][faces]
                mesh = Poly3DCollection(triangles, facecolors=_shaded(triangles), linewidths=0.0, alpha=0.9)
                ax.add_collection3d(mesh)
            else:
                step = max(1, verts.shape[1] // max_object_points)
                cloud = verts[frame, ::step]
                ax.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], s=1.0, c=[_OBJECT_COLOUR], depthshade=False)
        segments = [(joints[frame, j], joints[frame, p]) for j, p in bones]
        ax.add_collection3d(Line3DCollection(segments, colors=colours, linewidths=2.2))
        ax.scatter(*joints[frame].T, s=5, c="k", depthshade=False)
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
        fit_view(ax, np.array([x_lim[0], y_lim[0], 0.0]), np.array([x_lim[1], y_lim[1], 2.0 * half]))
        ax.text2D(0.5, 0.99, f"frame {frame}", transform=ax.transAxes, ha="center", va="top", fontsize=9)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig
