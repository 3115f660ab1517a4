"""One generation window as the model's batch: start pose, canonical frame, waypoint condition and BPS.

A :class:`WindowRequest` is one sample in the world frame: the frame-0 body (joints and global rotations) and
object (centre and rotation), the waypoints and the end position. :func:`window_batch` turns B of them into the
``HOIBatch`` the datamodule would give for a test window (canonical frame from the frame-0 body with the
datamodule's heading rule, condition and mask as :func:`mamihoi.data.windows.waypoint_mask` lays them out,
BPS at frame 0), so the module samples it exactly as it samples test windows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from mamihoi.body import DEFAULT_REST_OFFSETS
from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d
from mamihoi.body.skeleton import NUM_ROT_JOINTS, PELVIS, forward_kinematics
from mamihoi.format.batch import HOIBatch
from mamihoi.data.bps import RestFrameBPS
from mamihoi.data.objects import ObjectLibrary
from mamihoi.format.representation import FEATURE_DIM, Representation, pack_features
from mamihoi.data.windows import (
    canonical_transform, padding_mask, rotations_to_canonical, to_canonical, waypoint_mask,
)

__all__ = ["WindowRequest", "standing_pose", "window_batch", "TYPICAL_TRANS2JOINT", "ARMS_DOWN_DEGREES"]

#: ``trans - root joint`` of the SMPL(-X) template, z up (the synthetic subjects' mean); only where the
#: canonical frame puts the frame-0 root (``-trans2joint`` in x, y, as the release's canonicalisation)
TYPICAL_TRANS2JOINT = (0.0022, 0.0286, 0.2408)
ARMS_DOWN_DEGREES = 70.0  # shoulders lowered from the T-pose of the rest offsets
_TOE_HEIGHT = 0.02  # metres above the floor of the toe joints when standing (the rest offsets' design)
_REST_HEADING = -90.0  # degrees: the rest offsets face -y


@dataclass
class WindowRequest:
    """One sample of a window, world frame, metres.

    Attributes:
        text: the prompt. object_index: row of the call's :class:`ObjectLibrary`.
        joints0: ``[24, 3]`` frame-0 joints. joint_rot0: ``[22, 3, 3]`` frame-0 global joint rotations.
        object_com0: ``[3]`` frame-0 object centre (rest vertex mean, posed). object_rot0: ``[3, 3]`` rest -> world.
        waypoint_frames: ``[K]`` frames in ``1..num_frames - 2`` with a given object x, y (``waypoint_xy [K, 2]``).
        end_com: ``[3]`` the object centre at the last frame. num_frames: valid frames (<= the window).
        rest_offsets: ``[24, 3]`` the body's joint offsets.
    """

    text: str
    object_index: int
    joints0: np.ndarray
    joint_rot0: np.ndarray
    object_com0: np.ndarray
    object_rot0: np.ndarray
    waypoint_frames: np.ndarray
    waypoint_xy: np.ndarray
    end_com: np.ndarray
    num_frames: int
    rest_offsets: np.ndarray


def standing_pose(x: float, y: float, heading: float,
                  rest_offsets: torch.Tensor | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A person standing at ``(x, y)`` facing ``heading`` degrees (from +x), arms down, toes on the floor.

    Returns world ``joints [24, 3]`` and global rotations ``[22, 3, 3]`` (float64).
    """
    offsets = (DEFAULT_REST_OFFSETS if rest_offsets is None else rest_offsets).double()
    aa = torch.zeros(NUM_ROT_JOINTS, 3, dtype=torch.float64)
    aa[0, 2] = math.radians(heading - _REST_HEADING)
    arms = math.radians(ARMS_DOWN_DEGREES)
    aa[16, 1], aa[17, 1] = arms, -arms  # about the rest facing axis: left arm (+x) and right arm (-x) down
    local = axis_angle_to_matrix(aa)
    rot, joints = forward_kinematics(local, offsets, torch.zeros(3, dtype=torch.float64))
    joints = joints + torch.tensor([x, y, _TOE_HEIGHT - float(joints[:, 2].min())], dtype=torch.float64)
    return joints.numpy(), rot[:NUM_ROT_JOINTS].numpy()


def _stack(values: Sequence[np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(np.stack([np.asarray(v, np.float64) for v in values]))


def window_batch(
    requests: Sequence[WindowRequest],
    library: ObjectLibrary,
    bps_points: Sequence[np.ndarray],
    representation: Representation,
    text_embedding: torch.Tensor,
    *,
    window: int,
    basis: torch.Tensor,
    heading: str = "root_x",
    names: Sequence[str] | None = None,
) -> HOIBatch:
    """The ``HOIBatch`` of B requests (on the CPU, float32).

    Args:
        requests: the samples. library: their objects (``object_index`` rows). bps_points: the BPS targets of each
            library object, rest frame. representation: the model's normalisation. text_embedding: ``[B, D]``.
        window: the model's window length T. basis: ``[n, 3]`` BPS basis. heading: the datamodule's rule.
        names: ``seq_name`` of each sample (default ``sub0_{object}_{i:03d}``).
    """
    B = len(requests)
    lengths = torch.tensor([r.num_frames for r in requests], dtype=torch.long)
    if int(lengths.max()) > window or int(lengths.min()) < 2:
        raise ValueError(f"window_batch: num_frames must be in 2..{window}, got {lengths.tolist()}")
    joints0, rot0 = _stack([r.joints0 for r in requests]), _stack([r.joint_rot0 for r in requests])
    trans2joint = torch.tensor(TYPICAL_TRANS2JOINT, dtype=torch.float64).expand(B, 3)
    canon_rot, canon_trans = canonical_transform(joints0, matrix_to_rot6d(rot0[:, PELVIS]), trans2joint,
                                                 heading=heading)
    joints_c = to_canonical(joints0, canon_rot, canon_trans)
    rot_c = rotations_to_canonical(rot0, canon_rot)
    com_c = to_canonical(_stack([r.object_com0 for r in requests])[:, None], canon_rot, canon_trans)[:, 0]
    obj_rot_c = rotations_to_canonical(_stack([r.object_rot0 for r in requests])[:, None], canon_rot)[:, 0]
    eye = torch.eye(3, dtype=torch.float64).expand(B, 3, 3)
    raw = torch.zeros(B, window, FEATURE_DIM, dtype=torch.float64)
    raw[:, 0] = pack_features(com_c, eye, joints_c, rot_c, torch.zeros(B, 4, dtype=torch.float64))
    end_c = to_canonical(_stack([r.end_com for r in requests])[:, None], canon_rot, canon_trans)[:, 0]
    masks = []
    for b, r in enumerate(requests):
        frames = [int(f) for f in r.waypoint_frames]
        if frames:
            xy = np.concatenate([r.waypoint_xy, np.zeros((len(frames), 1))], axis=1)
            given = to_canonical(torch.from_numpy(xy)[None], canon_rot[b:b + 1], canon_trans[b:b + 1])[0]
            raw[b, frames, 0:2] = given[:, :2]  # canon_rot turns about z: x, y do not depend on z
        raw[b, r.num_frames - 1, 0:3] = end_c[b]
        masks.append(waypoint_mask(lengths[b:b + 1], window, frames))
    given = torch.cat(masks)
    waypoints = representation.normalise(raw.float()) * given
    index = torch.tensor([r.object_index for r in requests], dtype=torch.long)
    scale = torch.ones(B)
    bps = torch.empty(B, basis.shape[0], 3)
    for obj in torch.unique(index).tolist():  # one k-d tree per distinct object
        rows = torch.nonzero(index == obj).flatten()
        rest_mean = library.rest_means[obj].double()
        translation = com_c[rows] - obj_rot_c[rows] @ rest_mean
        bps[rows] = RestFrameBPS(bps_points[obj], workers=1).posed(basis, obj_rot_c[rows], translation, com_c[rows])
    object_names = [library.names[i] for i in index.tolist()]
    return {
        "motion": torch.zeros(B, window, FEATURE_DIM), "waypoints": waypoints, "waypoint_mask": given,
        "mask": padding_mask(lengths, window), "lengths": lengths, "bps": bps, "bps_centre": com_c.float(),
        "text_embedding": text_embedding.float(), "rest_offsets": _stack([r.rest_offsets for r in requests]).float(),
        "object_index": index, "object_scale": scale, "object_points": library.object_points(index, scale),
        "obj_rot_ref": obj_rot_c.float(), "ref_frame": torch.zeros(B, dtype=torch.long),
        "canon_rot": canon_rot.float(), "canon_trans": canon_trans.float(),
        "window_start": torch.zeros(B, dtype=torch.long),
        "seq_name": list(names) if names is not None else [f"sub0_{n}_{i:03d}" for i, n in enumerate(object_names)],
        "text": [r.text for r in requests], "object_name": object_names,
    }
