"""The shared vocabulary every layer speaks, importing nothing of ours above :mod:`mamihoi.body`.

- :mod:`~mamihoi.format.representation`: the 220-d frame layout (paper Sec. 3.1; lijiaman/chois_release
  ``manip/data/cano_traj_dataset.py``), packing/unpacking, min-max normalisation statistics and the
  :class:`Representation` that normalises the 75 position-like features.
- :mod:`~mamihoi.format.batch`: :class:`HOIBatch` (what a data loader yields) and :class:`HOIMotion` (decoded motion).
- :mod:`~mamihoi.format.canonical`: the world -> canonical transform of a window and its application.
- :mod:`~mamihoi.format.bps_basis`: the fixed BPS basis points.
"""

from mamihoi.format.batch import HOIBatch, HOIMotion, batch_to, validate_batch
from mamihoi.format.bps_basis import BPS_NUM_POINTS, BPS_RADIUS, BPS_SEED, basis_points, load_basis
from mamihoi.format.canonical import (
    canonical_transform,
    from_canonical,
    rotations_from_canonical,
    rotations_to_canonical,
    to_canonical,
)
from mamihoi.format.representation import (
    CONTACTS,
    FEATURE_DIM,
    HUMAN,
    JOINT_POS,
    JOINT_ROT6D,
    NUM_NORMALISED,
    OBJ_COM,
    OBJ_ROT,
    OBJECT,
    MinMaxStats,
    Representation,
    pack_features,
    project_to_rotation,
    unpack_features,
)

__all__ = [
    "HOIBatch", "HOIMotion", "batch_to", "validate_batch",
    "BPS_NUM_POINTS", "BPS_RADIUS", "BPS_SEED", "basis_points", "load_basis",
    "canonical_transform", "from_canonical", "rotations_from_canonical", "rotations_to_canonical", "to_canonical",
    "CONTACTS", "FEATURE_DIM", "HUMAN", "JOINT_POS", "JOINT_ROT6D", "NUM_NORMALISED", "OBJ_COM", "OBJ_ROT", "OBJECT",
    "MinMaxStats", "Representation", "pack_features", "project_to_rotation", "unpack_features",
]
