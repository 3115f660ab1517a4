"""Where the body stands at frame 0 when the user gives no start: behind the object, facing along its path.

A person about to move an object along a path walks up to its far side from the path and faces the way it must
go: :func:`default_start` puts the body on the line of the path's first leg (the object's frame-0 centre to the
first waypoint at least ``MIN_LEG`` away, or the end), behind the object: ``START_DISTANCE`` beyond the object's
footprint on that side, facing along the leg. A model then sees the motion it was trained on most, an object
moved ahead of the body, whatever the path's direction in the world. When the object does not move (no
waypoint farther than ``MIN_LEG``), the body stands on the object's rest +y side, facing it.
"""

from __future__ import annotations

import math

import numpy as np

from mamihoi.pipeline.inputs import Pose

__all__ = ["default_start", "START_DISTANCE", "MIN_LEG", "RULES"]

START_DISTANCE = 0.35  # metres between the object's footprint and a default start position
MIN_LEG = 0.05  # metres: a waypoint closer than this to the object's start does not give the path a direction

#: ``inputs.json["start_rule"]``: how the start was chosen
RULES = {
    "given": "given",
    "given_position": "given position, heading facing the object",
    "path": "default: behind the object on the line of the path's first leg, facing along it",
    "still": "default: the object stays; on its rest +y side, facing it",
}


def default_start(vertices: np.ndarray, object_com: np.ndarray, object_rot: np.ndarray,
                  path_xy: np.ndarray) -> tuple[Pose, str]:
    """The body's frame-0 pose for an object and its path, and the key of :data:`RULES` that chose it.

    Args:
        vertices: ``[V, 3]`` the object's frame-0 (posed) vertices, metres, world frame.
        object_com: ``[3]`` the object's frame-0 centre. object_rot: ``[3, 3]`` its rest -> world rotation.
        path_xy: ``[K, 2]`` where the object's centre must be, in frame order (the waypoints, then the end).

    Returns:
        ``(Pose(x, y, yaw), rule)``: ``yaw`` in degrees counter-clockwise from +x, the direction the body faces.
    """
    centre = np.asarray(object_com, np.float64)[:2]
    footprint = np.asarray(vertices, np.float64)[:, :2] - centre
    legs = np.asarray(path_xy, np.float64).reshape(-1, 2) - centre
    far = np.flatnonzero(np.linalg.norm(legs, axis=1) >= MIN_LEG)
    if len(far):
        direction = legs[far[0]] / np.linalg.norm(legs[far[0]])
        rule = "path"
    else:  # facing the object from its rest +y side, i.e. facing its rest -y
        direction = -np.asarray(object_rot, np.float64)[:2, 1]
        direction = direction / np.linalg.norm(direction)
        rule = "still"
    behind = float(np.max(footprint @ -direction))  # the footprint's extent on the far side from the path
    xy = centre - (behind + START_DISTANCE) * direction
    return Pose(float(xy[0]), float(xy[1]), math.degrees(math.atan2(direction[1], direction[0]))), rule
