"""Plausibility scores of a synthesized sequence, in the spirit of the paper's metrics (numpy, exact SDF).

These are the generator's self-checks (its tests keep thresholds on them); the library's metrics package gives
the official numbers. Units: centimetres unless the key says otherwise.

* ``hand_surface_cm``: on frames where a hand's contact label is on, mean distance of its nearest palm-side
  proxy point to the object surface; ``middle_joint_cm``: same for the middle-finger joint.
* ``middle_joint_vertex_cm``: on those frames, the largest distance from a middle-finger joint to its nearest
  mesh vertex (the reference code calls a frame "in contact" below 5 cm).
* ``penetration_cm``: mean over frames of the summed depth of hand proxy points inside the object;
  ``max_penetration_cm``: the deepest single point.
* ``foot_sliding_cm``: REFERENCE.md's FS (ankles H = 8 cm, toes H = 4 cm, weight 2 - 2^(h/H)), per frame.
* ``foot_height_cm``: mean height of the lower foot joint above the floor (toe joint minus its standing height).
* ``object_min_z_cm``: lowest object vertex over the sequence. ``body_object_min_cm``: smallest distance of any
  non-hand, non-elbow joint or foot proxy point (heel, toe tip) to the object surface (negative: inside).
* ``max_joint_speed``: m/s; ``max_joint_accel``: m/s^2 (second differences).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from mamihoi.body import skeleton as S
from mamihoi.body.proxies import foot_proxy_points, hand_proxy_points
from mamihoi.synthetic.body import TOE_HEIGHT
from mamihoi.synthetic.labels import PALM_PROXIES, object_distance
from mamihoi.synthetic.objects import ObjectSpec

__all__ = ["foot_sliding", "sequence_quality"]

_PALM = list(PALM_PROXIES)
_HAND_JOINTS = set(S.HAND_JOINTS)


def foot_sliding(joints: np.ndarray) -> float:
    """FS in metres per frame: ankles (7, 8) with H = 0.08 m, toes (10, 11) with H = 0.04 m; for frames with
    height ``h < H`` the horizontal step to the next frame weighted by ``2 - 2^(h / H)``; averaged over joints."""
    values = []
    for joint, limit in ((S.LEFT_ANKLE, 0.08), (S.RIGHT_ANKLE, 0.08), (S.LEFT_FOOT, 0.04), (S.RIGHT_FOOT, 0.04)):
        p = joints[:, joint]
        h = p[:-1, 2]
        step = np.linalg.norm(p[1:, :2] - p[:-1, :2], axis=-1)
        weight = np.where(h < limit, 2.0 - 2.0 ** (h / limit), 0.0)
        values.append(float((weight * step).sum() / len(joints)))
    return float(np.mean(values))


def sequence_quality(spec: ObjectSpec, scale: float, joints: np.ndarray, global_rot: np.ndarray,
                     obj_trans: np.ndarray, obj_rot: np.ndarray, contacts: np.ndarray, *, fps: int = 30,
                     mesh_vertices: np.ndarray | None = None) -> dict[str, float]:
    """Scores of one sequence (see the module docstring). ``joints [T, 24, 3]``, ``global_rot [T, 24, 3, 3]``,
    ``obj_trans [T, 3]``, ``obj_rot [T, 3, 3]``, ``contacts [T, 4]``; ``mesh_vertices [V, 3]`` rest vertices
    (default: the spec's mesh)."""
    T = len(joints)
    hands = hand_proxy_points(torch.from_numpy(joints), torch.from_numpy(global_rot[:, :S.NUM_ROT_JOINTS])).numpy()
    hand_sdf = object_distance(spec, scale, obj_trans, obj_rot, hands)  # [T, 2, P]
    middle = joints[:, [S.LEFT_MIDDLE, S.RIGHT_MIDDLE]]
    middle_sdf = object_distance(spec, scale, obj_trans, obj_rot, middle)  # [T, 2]
    on = contacts[:, :2] > 0.5
    if mesh_vertices is None:
        mesh_vertices = spec.surface()[0]
    rest_middle = np.einsum("tji,thj->thi", obj_rot, middle - obj_trans[:, None]) / scale
    vertex_dist, _ = cKDTree(mesh_vertices).query(rest_middle.reshape(-1, 3))
    vertex_dist = vertex_dist.reshape(T, 2) * scale
    inside = np.clip(-hand_sdf, 0.0, None)
    body_ids = [j for j in range(S.NUM_JOINTS) if j not in _HAND_JOINTS and j not in (18, 19)]
    feet = foot_proxy_points(torch.from_numpy(joints), torch.from_numpy(global_rot[:, :S.NUM_ROT_JOINTS])).numpy()
    body_points = np.concatenate([joints[:, body_ids], feet.reshape(T, -1, 3)], axis=1)
    body_sdf = object_distance(spec, scale, obj_trans, obj_rot, body_points)
    world_vertices = scale * np.einsum("tij,vj->tvi", obj_rot, mesh_vertices) + obj_trans[:, None]
    lower_foot = np.minimum(joints[:, S.LEFT_FOOT, 2], joints[:, S.RIGHT_FOOT, 2]) - TOE_HEIGHT
    velocity = np.diff(joints, axis=0) * fps
    accel = np.diff(joints, n=2, axis=0) * fps * fps
    nan = float("nan")
    return {
        "hand_surface_cm": 100 * float(hand_sdf[:, :, _PALM].min(-1)[on].mean()) if on.any() else nan,
        "middle_joint_cm": 100 * float(middle_sdf[on].mean()) if on.any() else nan,
        "middle_joint_vertex_cm": 100 * float(vertex_dist[on].max()) if on.any() else nan,
        "penetration_cm": 100 * float(inside.sum(axis=(1, 2)).mean()),
        "max_penetration_cm": 100 * float(inside.max()),
        "foot_sliding_cm": 100 * foot_sliding(joints),
        "foot_height_cm": 100 * float(lower_foot.mean()),
        "object_min_z_cm": 100 * float(world_vertices[..., 2].min()),
        "body_object_min_cm": 100 * float(body_sdf.min()),
        "contact_fraction": float(on.any(axis=1).mean()),
        "max_joint_speed": float(np.linalg.norm(velocity, axis=-1).max()),
        "max_joint_accel": float(np.linalg.norm(accel, axis=-1).max()),
    }
