"""Contact labels from distances, with hysteresis (vectorised: no loop over frames).

Hands: distance from the nearest palm-side proxy point (palm centre, thumb and little-finger sides, knuckle
line of :func:`mamihoi.body.proxies.hand_proxy_points`) to the object's surface; contact starts below 5 mm and
ends above 15 mm. Feet: height of the toe joint above its standing height; contact starts below 5 mm and ends
above 10 mm. Columns: left hand, right hand, left foot, right foot.
"""

from __future__ import annotations

import numpy as np
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.proxies import HAND_PROXY_NAMES, hand_proxy_points
from mamihoi.synthetic.body import TOE_HEIGHT
from mamihoi.synthetic.objects import ObjectSpec

__all__ = ["hysteresis", "object_distance", "contact_labels", "HAND_ON", "HAND_OFF", "FOOT_ON", "FOOT_OFF",
           "PALM_PROXIES"]

HAND_ON, HAND_OFF = 0.005, 0.015
FOOT_ON, FOOT_OFF = 0.005, 0.01
PALM_PROXIES = tuple(HAND_PROXY_NAMES.index(n) for n in ("palm_centre", "palm_thumb_side", "palm_little_side",
                                                          "knuckles_palm"))


def hysteresis(distance: np.ndarray, on: float, off: float) -> np.ndarray:
    """Boolean state per frame: switches on when ``distance < on``, off when ``distance > off``, else keeps the
    last state (initially on iff ``distance`` is nearer ``on`` than ``off``). ``[T, ...]`` -> ``[T, ...]``."""
    if not on < off:
        raise ValueError(f"hysteresis: need on < off, got {on}, {off}")
    event = np.where(distance < on, 1, np.where(distance > off, -1, 0))
    event[0] = np.where(event[0] != 0, event[0], np.where(distance[0] < 0.5 * (on + off), 1, -1))
    frames = np.arange(len(distance)).reshape((-1,) + (1,) * (distance.ndim - 1))
    last = np.maximum.accumulate(np.where(event != 0, frames, 0), axis=0)
    return np.take_along_axis(event, last, axis=0) > 0


def object_distance(spec: ObjectSpec, scale: float, obj_trans: np.ndarray, obj_rot: np.ndarray,
                    points: np.ndarray) -> np.ndarray:
    """Signed distance (metres) of world ``points [T, ..., 3]`` to the object posed by ``obj_trans [T, 3]``,
    ``obj_rot [T, 3, 3]`` and ``scale``: ``s * sdf(R^T (p - t) / s)``."""
    lead = points.shape[1:-1]
    flat = points.reshape(len(points), -1, 3)
    rest = np.einsum("tji,tnj->tni", obj_rot, flat - obj_trans[:, None, :]) / scale
    return (scale * spec.sdf(rest)).reshape((len(points),) + lead)


def contact_labels(spec: ObjectSpec, scale: float, joints: np.ndarray, global_rot: np.ndarray,
                   obj_trans: np.ndarray, obj_rot: np.ndarray) -> np.ndarray:
    """``[T, 4]`` float32 labels (lhand, rhand, lfoot, rfoot) from ``joints [T, 24, 3]``, ``global_rot
    [T, 24, 3, 3]`` and the object pose."""
    hands = hand_proxy_points(torch.from_numpy(joints), torch.from_numpy(global_rot[:, :S.NUM_ROT_JOINTS])).numpy()
    palm = hands[:, :, list(PALM_PROXIES)]  # [T, 2, 4, 3]
    distance = object_distance(spec, scale, obj_trans, obj_rot, palm).min(axis=-1)
    hand_on = hysteresis(distance, HAND_ON, HAND_OFF)
    toe_clearance = joints[:, [S.LEFT_FOOT, S.RIGHT_FOOT], 2] - TOE_HEIGHT
    foot_on = hysteresis(toe_clearance, FOOT_ON, FOOT_OFF)
    return np.concatenate([hand_on, foot_on], axis=1).astype(np.float32)
