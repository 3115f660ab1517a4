"""Data: batch types, object meshes and SDF grids, BPS, and (in sibling modules) readers, windows and the
datamodule. Import submodules explicitly (``from mamihoi.data.objects import ObjectLibrary``); only the
light batch types are re-exported here.
"""

from mamihoi.format.batch import HOIBatch, HOIMotion

__all__ = ["HOIBatch", "HOIMotion"]
