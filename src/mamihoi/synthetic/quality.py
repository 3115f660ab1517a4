"""How a synthesized sequence scores: graded by the library's metrics, plus the generator's own contracts.

The generated ground truth goes through the same functions that grade models (:mod:`mamihoi.metrics.functional`,
paper Appendix B), on the mesh the dataset writer saves (``spec.surface(MESH_MAX_EDGE)``):

* ``contact_precision``, ``contact_recall``, ``contact_f1``: the reference contact definition (a middle-finger
  joint within :data:`~mamihoi.metrics.functional.REFERENCE_CONTACT_THRESHOLD` = 5 cm of an object vertex;
  ``hand_object_distance``, ``contact_frames``) against the generator's hand contact labels (channel 0 or 1 on),
  ``contact_counts`` / ``precision_recall_f1``;
* ``contact_fraction``: C% of the hand labels (``contact_percentage``);
* ``dhand_cm``: D_hand, the closest hand proxy point's distance to the object vertices on labelled frames
  (``hand_distance_on_contact``);
* ``penetration_cm``: P_hand (Eq. 7, ``hand_penetration``, reduction ``"paper"``) of the hand proxy points, from the
  exact signed distance of the primitives (the metric class reads it from an SDF grid);
* ``foot_sliding_cm``: FS (``foot_sliding``) above the floor the metric estimates from static toes
  (``estimate_floor_height``, the released code's DBSCAN), ``floor_height_cm`` that floor, ``foot_height_cm`` Hfeet
  (``foot_height``, toes above z = 0).

What the metrics cannot express stays here, computed with the exact SDF of the primitives:

* ``hand_surface_cm``: on labelled frames, mean distance of the nearest palm-side proxy point to the *surface*.
  The metrics measure distances to mesh vertices, as the paper and the released code do; on a mesh with 3.5 cm
  edges a palm lying on a face is up to ~2.5 cm from every vertex, so only the SDF checks "on the surface";
* ``max_penetration_cm``: the deepest hand point (P_hand is a mean; one deep frame hides in it);
* ``body_object_min_cm``: smallest signed distance of any non-hand, non-elbow joint or foot proxy point (heel,
  toe tip) to the object (negative: inside); the metrics look at the hands only;
* ``object_min_z_cm``: lowest object vertex over the sequence (no metric checks the object against the floor);
* ``max_joint_speed`` (m/s), ``max_joint_accel`` (m/s^2): finite differences; no metric bounds them.

Centimetres unless the key says otherwise.
"""

from __future__ import annotations

import numpy as np
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.proxies import foot_proxy_points, hand_proxy_points
from mamihoi.metrics.functional import (
    REFERENCE_CONTACT_THRESHOLD,
    contact_counts,
    contact_frames,
    contact_percentage,
    estimate_floor_height,
    foot_height,
    foot_sliding as _library_foot_sliding,
    hand_distance_on_contact,
    hand_object_distance,
    hand_penetration,
    precision_recall_f1,
)
from mamihoi.metrics.functional.contact import MIDDLE_FINGER_JOINTS
from mamihoi.synthetic.labels import PALM_PROXIES, object_distance
from mamihoi.synthetic.objects import ObjectSpec

__all__ = ["foot_sliding", "sequence_quality", "LIBRARY_KEYS", "GENERATOR_KEYS"]

#: keys computed by mamihoi.metrics.functional (the code that grades models)
LIBRARY_KEYS = ("contact_precision", "contact_recall", "contact_f1", "contact_fraction", "dhand_cm",
                "penetration_cm", "foot_sliding_cm", "floor_height_cm", "foot_height_cm")
#: the generator's own checks, which no metric expresses (see the module docstring)
GENERATOR_KEYS = ("hand_surface_cm", "max_penetration_cm", "body_object_min_cm", "object_min_z_cm",
                  "max_joint_speed", "max_joint_accel")
_PALM = list(PALM_PROXIES)
_BODY_JOINTS = [j for j in range(S.NUM_JOINTS)
                if j not in S.HAND_JOINTS and j not in (S.LEFT_ELBOW, S.RIGHT_ELBOW)]


def foot_sliding(joints: np.ndarray, floor_height: float = 0.0) -> float:
    """FS in metres per frame of one sequence ``joints [T, 24, 3]`` above ``floor_height`` (metres):
    :func:`mamihoi.metrics.functional.foot_sliding` (ankles H = 8 cm, toes H = 4 cm)."""
    joints_t = torch.as_tensor(joints, dtype=torch.float64)[None]
    mask = torch.ones(joints_t.shape[:2], dtype=torch.bool)
    return float(_library_foot_sliding(joints_t, mask, floor_height)[0])


def sequence_quality(spec: ObjectSpec, scale: float, joints: np.ndarray, global_rot: np.ndarray,
                     obj_trans: np.ndarray, obj_rot: np.ndarray, contacts: np.ndarray, *, fps: int = 30,
                     mesh_vertices: np.ndarray | None = None) -> dict[str, float]:
    """Scores of one sequence (see the module docstring). ``joints [T, 24, 3]``, ``global_rot [T, 24, 3, 3]``,
    ``obj_trans [T, 3]`` and ``obj_rot [T, 3, 3]`` (a rest vertex v is at ``s R v + t``), ``contacts [T, 4]``;
    ``mesh_vertices [V, 3]`` rest vertices (default: the mesh the dataset writer saves)."""
    T = len(joints)
    if mesh_vertices is None:
        mesh_vertices = spec.surface()[0]
    joints_t = torch.from_numpy(np.asarray(joints, np.float64))
    rot_t = torch.from_numpy(np.asarray(global_rot[:, :S.NUM_ROT_JOINTS], np.float64))
    hands = hand_proxy_points(joints_t, rot_t)  # [T, 2, P, 3]
    hand_sdf = object_distance(spec, scale, obj_trans, obj_rot, hands.numpy())  # [T, 2, P], exact

    # the library's view: batch of one sequence, all frames valid
    mask = torch.ones(1, T, dtype=torch.bool)
    vertices = torch.from_numpy(np.asarray(mesh_vertices, np.float64))[None]
    rot = torch.from_numpy(np.asarray(obj_rot, np.float64))[None]
    centre = obj_trans + scale * np.einsum("tij,j->ti", obj_rot, np.mean(mesh_vertices, axis=0))  # s R m + t
    com = torch.from_numpy(np.asarray(centre, np.float64))[None]
    scale_t = torch.tensor([float(scale)], dtype=torch.float64)
    labels = torch.from_numpy(np.asarray(contacts[:, :2]) > 0.5).any(dim=-1)[None]  # [1, T]
    middle = joints_t[None, :, list(MIDDLE_FINGER_JOINTS), None]  # [1, T, 2, 1, 3]
    near = contact_frames(hand_object_distance(middle, com, rot, scale_t, vertices, mask), mask,
                          REFERENCE_CONTACT_THRESHOLD)
    counts = contact_counts(near, labels, mask)
    scores = precision_recall_f1(counts["tp"], counts["fp"], counts["fn"])
    hand_distance = hand_object_distance(hands[None], com, rot, scale_t, vertices, mask)  # [1, T, 2]
    dhand = hand_distance_on_contact(hand_distance, labels, mask)
    floor = estimate_floor_height(joints_t[None], mask)

    on = contacts[:, :2] > 0.5  # [T, 2] per hand
    inside = np.clip(-hand_sdf, 0.0, None)
    feet = foot_proxy_points(joints_t, rot_t).numpy()
    body_points = np.concatenate([joints[:, _BODY_JOINTS], feet.reshape(T, -1, 3)], axis=1)
    body_sdf = object_distance(spec, scale, obj_trans, obj_rot, body_points)
    world_vertices = scale * np.einsum("tij,vj->tvi", obj_rot, mesh_vertices) + obj_trans[:, None]
    velocity = np.diff(joints, axis=0) * fps
    accel = np.diff(joints, n=2, axis=0) * fps * fps
    nan = float("nan")
    return {
        "contact_precision": float(scores.precision[0]),
        "contact_recall": float(scores.recall[0]),
        "contact_f1": float(scores.f1[0]),
        "contact_fraction": float(contact_percentage(labels, mask)[0]),
        "dhand_cm": 100 * float(dhand.value[0]) if bool(dhand.valid[0]) else nan,
        "penetration_cm": 100 * float(hand_penetration(torch.from_numpy(hand_sdf).reshape(1, T, -1), mask)[0]),
        "foot_sliding_cm": 100 * float(_library_foot_sliding(joints_t[None], mask, floor)[0]),
        "floor_height_cm": 100 * float(floor[0]),
        "foot_height_cm": 100 * float(foot_height(joints_t[None], mask, 0.0)[0]),
        "hand_surface_cm": 100 * float(hand_sdf[:, :, _PALM].min(-1)[on].mean()) if on.any() else nan,
        "max_penetration_cm": 100 * float(inside.max()),
        "body_object_min_cm": 100 * float(body_sdf.min()),
        "object_min_z_cm": 100 * float(world_vertices[..., 2].min()),
        "max_joint_speed": float(np.linalg.norm(velocity, axis=-1).max()),
        "max_joint_accel": float(np.linalg.norm(accel, axis=-1).max()),
    }
