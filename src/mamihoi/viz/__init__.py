"""Visualisation: still frame strips (:mod:`mamihoi.viz.frames`), animated previews and exports.

Matplotlib is imported only when something is drawn.
"""

from mamihoi.viz.frames import posed_object_vertices, render_frame_strip

__all__ = ["render_frame_strip", "posed_object_vertices"]
from mamihoi.viz.export import NPZ_KEYS, sequence_arrays, write_npz, write_ply_sequence  # noqa: E402
from mamihoi.viz.preview import PreviewPanel, render_preview  # noqa: E402

__all__ += ["NPZ_KEYS", "sequence_arrays", "write_npz", "write_ply_sequence", "PreviewPanel", "render_preview"]
