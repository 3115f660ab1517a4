"""Body: the 24-joint skeleton, rotation conversions, hand/foot proxy points and the optional SMPL-X body.

``mamihoi.body.smplx_body`` (which imports ``smplx``) is not imported here; import it explicitly.
"""

from mamihoi.body import proxies, rotations, skeleton
from mamihoi.body.skeleton import (
    DEFAULT_REST_OFFSETS,
    JOINT_NAMES,
    NUM_JOINTS,
    NUM_ROT_JOINTS,
    PARENTS,
    forward_kinematics,
    global_to_local,
)

__all__ = [
    "proxies",
    "rotations",
    "skeleton",
    "DEFAULT_REST_OFFSETS",
    "JOINT_NAMES",
    "NUM_JOINTS",
    "NUM_ROT_JOINTS",
    "PARENTS",
    "forward_kinematics",
    "global_to_local",
]
