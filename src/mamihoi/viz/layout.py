"""Layout shared by the previews and frame strips: framing the action, titles that fit, contact markers, the
colour legend and small GIFs.

- :func:`frame_limits`: axis limits from the bounding box of everything drawn (all frames), with a margin and the
  floor included; :func:`fit_view` then sets an equal-aspect orthographic box zoomed until its projection fills
  the panel.
- :func:`wrap_title`: a title wrapped to a width (in characters, see :func:`title_width`), at most ``max_lines``
  lines, the last shortened with "…" when the text is longer.
- :func:`contact_frames`: which frames a hand or foot marker shows as in contact.
- :func:`write_gif`: one shared adaptive palette for all frames (no dithering) so unchanged pixels stay equal
  from frame to frame and the GIF encoder stores only what changed.
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mamihoi._io import atomic_write
from mamihoi.body import skeleton as S

__all__ = ["frame_limits", "fit_view", "title_width", "wrap_title", "contact_frames", "legend_handles",
           "write_gif", "CONTACT_COLOUR", "FREE_COLOUR", "OBJECT_COLOUR", "SIDE_COLOURS", "CONTACT_JOINTS"]

OBJECT_COLOUR = (0.95, 0.65, 0.25)
SIDE_COLOURS = {"left": (0.12, 0.35, 0.85), "right": (0.85, 0.2, 0.15), "centre": (0.35, 0.35, 0.35)}
CONTACT_COLOUR = (0.1, 0.75, 0.2)
FREE_COLOUR = (0.55, 0.55, 0.55)
#: joints marked by the four contact channels: left / right middle finger, left / right toes (``left_foot``)
CONTACT_JOINTS = (S.LEFT_MIDDLE, S.RIGHT_MIDDLE, S.LEFT_FOOT, S.RIGHT_FOOT)
#: average glyph width of DejaVu Sans as a fraction of the font size, rounded up (so estimates err short)
_GLYPH_EM = 0.62


def frame_limits(*points: np.ndarray, margin: float = 0.1, min_extent: float = 0.6,
                 floor: float | None = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Axis limits ``(lo [3], hi [3])`` in metres containing every finite point of ``points`` (arrays
    ``[..., 3]``, e.g. joints ``[T, 24, 3]`` over all frames), widened by ``margin`` on every side, each axis at
    least ``min_extent`` long (centred), and reaching down to ``floor`` (None: not forced)."""
    finite = [p.reshape(-1, 3) for p in (np.asarray(q, dtype=np.float64) for q in points) if p.size]
    cloud = np.concatenate(finite) if finite else np.zeros((0, 3))
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    if not len(cloud):
        raise ValueError("frame_limits: no finite point to frame; pass the joints (or other points) to draw")
    lo, hi = cloud.min(axis=0) - margin, cloud.max(axis=0) + margin
    if floor is not None:
        lo[2] = min(lo[2], floor)
    grow = np.maximum(min_extent - (hi - lo), 0.0) / 2
    return lo - grow, hi + grow


def fit_view(axis, lo: np.ndarray, hi: np.ndarray, *, fill: float = 0.96) -> float:
    """Set ``axis`` (a 3D axes) to the limits ``lo..hi`` with equal scale on x, y, z (orthographic), then zoom
    so the projected box fills ``fill`` of the axes. Needs a canvas; returns the zoom used."""
    from mpl_toolkits.mplot3d import proj3d

    axis.set_proj_type("ortho")
    axis.set_xlim(lo[0], hi[0])
    axis.set_ylim(lo[1], hi[1])
    axis.set_zlim(lo[2], hi[2])
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1)
    zoom = 1.0
    for _ in range(2):  # the projection is close to, not exactly, linear in the zoom: refine once
        axis.set_box_aspect(tuple(hi - lo), zoom=zoom)
        axis.figure.canvas.draw()  # lays out the projection for the current size
        x, y, _ = proj3d.proj_transform(*corners, axis.get_proj())
        pixels = axis.transData.transform(np.stack([x, y], axis=1))
        box = axis.bbox
        # the view is centred on the box centre, so scaling about the axes centre keeps it centred
        centre = np.array([(box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2])
        reach = np.abs(pixels - centre).max(axis=0)
        zoom *= fill * float(min(box.width / 2 / max(reach[0], 1e-9), box.height / 2 / max(reach[1], 1e-9)))
    axis.set_box_aspect(tuple(hi - lo), zoom=zoom)
    return zoom


def title_width(width_inches: float, fontsize: float) -> int:
    """How many characters of a ``fontsize``-point title fit in ``width_inches`` (a safe estimate)."""
    return max(8, int(width_inches * 72.0 / (_GLYPH_EM * fontsize)))


def wrap_title(text: str, width: int, *, max_lines: int = 3) -> str:
    """``text`` wrapped to lines of at most ``width`` characters, at most ``max_lines`` lines; a longer text
    ends its last line with "…"."""
    if width < 2 or max_lines < 1:
        raise ValueError(f"wrap_title: width must be >= 2 and max_lines >= 1, got {width}, {max_lines}")
    lines = textwrap.wrap(" ".join(str(text).split()), width=width, break_long_words=True) or [""]
    if len(lines) > max_lines:
        last = " ".join(lines[max_lines - 1:])
        lines = lines[:max_lines - 1] + [last[:width - 1].rstrip() + "…"]
    return "\n".join(lines)


def contact_frames(contacts: np.ndarray | None, frames: int, *, threshold: float = 0.5) -> np.ndarray:
    """``[T, 4]`` bool: frames where each contact channel (left hand, right hand, left foot, right foot) exceeds
    ``threshold``; all False without contacts. ``frames`` is T (checked against ``contacts``)."""
    if contacts is None:
        return np.zeros((frames, 4), dtype=bool)
    contacts = np.asarray(contacts, dtype=np.float64)
    if contacts.shape != (frames, 4):
        raise ValueError(f"contact_frames: expected contacts [{frames}, 4] (left hand, right hand, left foot, "
                         f"right foot), got {list(contacts.shape)}")
    return np.nan_to_num(contacts, nan=0.0) > threshold


def legend_handles(*, objects: bool = True, waypoints: bool = True, contacts: bool = True) -> list:
    """Matplotlib handles of the colour and marker key: body sides, contact markers, object, waypoints."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=SIDE_COLOURS["left"], lw=2, label="left side"),
               Line2D([], [], color=SIDE_COLOURS["right"], lw=2, label="right side")]
    if contacts:
        handles += [Line2D([], [], color=CONTACT_COLOUR, marker="o", ls="", ms=6, label="hand / foot in contact"),
                    Line2D([], [], color=FREE_COLOUR, marker="o", ls="", ms=3, label="no contact")]
    if objects:
        handles.append(Patch(color=OBJECT_COLOUR, label="object"))
    if waypoints:
        handles += [Line2D([], [], color="k", marker="x", ls="", ms=6, label="given object xy (on floor)"),
                    Line2D([], [], color="k", marker="o", ls="", ms=4, mfc="none", label="given object xyz")]
    return handles


def write_gif(path: str | os.PathLike, images: Sequence[np.ndarray], *, fps: int, colours: int = 32,
              keep: Sequence[tuple[float, float, float]] = ()) -> Path:
    """Write RGB frames ``[H, W, 3]`` uint8 as a looping GIF at ``path`` (atomically) with one palette of at most
    ``colours`` colours built from a sample of the frames; the RGB colours ``keep`` (0-1) get palette entries
    even when they cover few pixels (e.g. the contact markers)."""
    from PIL import Image

    if not images:
        raise ValueError("write_gif: no frames")
    if not 2 <= colours <= 256:
        raise ValueError(f"write_gif: colours must be in [2, 256], got {colours}")
    sample = np.concatenate(list(images[:: max(1, len(images) // 8)]), axis=0)
    if keep:  # each kept colour as a band of 1/colours of the sample, so median cut gives it its own box
        rows = max(1, sample.shape[0] // colours)
        bands = [np.broadcast_to(np.round(np.asarray(c) * 255).astype(np.uint8), (rows, sample.shape[1], 3))
                 for c in keep]
        sample = np.concatenate([sample, *bands], axis=0)
    palette = Image.fromarray(sample).quantize(colors=colours, method=Image.Quantize.MEDIANCUT)
    frames = [Image.fromarray(np.ascontiguousarray(image)).quantize(palette=palette, dither=Image.Dither.NONE)
              for image in images]
    return atomic_write(path, lambda f: frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                                                        loop=0, duration=int(round(1000 / fps)), optimize=True))
