"""Visualisation: still frame strips, animated previews (GIF) and exports (npz, PLY).

Matplotlib is imported only when something is drawn.
"""

from mamihoi.viz.export import NPZ_KEYS, sequence_arrays, write_npz, write_ply_sequence
from mamihoi.viz.frames import posed_object_vertices, render_frame_strip
from mamihoi.viz.preview import PreviewPanel, render_preview

__all__ = ["NPZ_KEYS", "PreviewPanel", "posed_object_vertices", "render_frame_strip", "render_preview",
           "sequence_arrays", "write_npz", "write_ply_sequence"]
