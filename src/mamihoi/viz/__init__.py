"""Visualisation: still frame strips (:mod:`mamihoi.viz.frames`), animated previews and exports.

Matplotlib is imported only when something is drawn.
"""

from mamihoi.viz.frames import posed_object_vertices, render_frame_strip

__all__ = ["render_frame_strip", "posed_object_vertices"]
