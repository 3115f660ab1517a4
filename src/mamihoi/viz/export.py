"""Export of sampled motion: one ``.npz`` per sequence, per-frame PLY meshes, all written atomically.

Everything is converted back from the canonical window frame to the world frame of the dataset
(``world = canon_rot^T (p - canon_trans)``), metres, z up, 30 fps. Keys of the ``.npz`` (T = valid frames):

==================== ================ ============================================================================
key                  shape            meaning
==================== ================ ============================================================================
``seq_name``         str              sequence name (``sub{N}_{object}_{idx}``); with ``global_jpos`` what the
                                      CHOIS / T2M text-motion evaluator reads
``text``             str              the sentence the sample was conditioned on
``object_name``      str              object
``global_jpos``      [T, 24, 3]       sampled joint positions, world frame
``joint_rot``        [T, 22, 3, 3]    sampled global joint rotations, world frame
``root_orient``      [T, 3]           sampled root orientation, axis-angle (radians), world frame
``pose_body``        [T, 63]          sampled local rotations of joints 1-21, axis-angle (SMPL(-X) body pose order)
``obj_com``          [T, 3]           sampled object centre (rest vertex mean), world frame
``obj_rot``          [T, 3, 3]        sampled object rotation, rest -> world
``obj_scale``        []               object scale s (a vertex is ``obj_com + obj_rot @ (s (v - m))``)
``contacts``         [T, 4]           sampled contact channels (left hand, right hand, left foot, right foot)
``gt_*``             as above         the ground truth of the same window (``gt_global_jpos``, ``gt_joint_rot``,
                                      ``gt_root_orient``, ``gt_pose_body``, ``gt_obj_com``, ``gt_obj_rot``,
                                      ``gt_contacts``)
``waypoint_frames``  [K]              frames where the object COM is given (frame 0, the xy waypoints, the last)
``waypoints``        [K, 3]           the given COM, world frame; z is NaN where only x, y are given
``rest_offsets``     [24, 3]          the subject's joint offsets from their parents
``canon_rot``        [3, 3]           world -> canonical rotation of the window
``canon_trans``      [3]              world -> canonical translation
``window_start``     []               first frame of the window in the sequence
``fps``              []               frames per second (30)
``sampler``          str              JSON of the sampler settings (sampler, steps, guidance...) and the seed
==================== ================ ============================================================================
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch import Tensor

from mamihoi._exports import lazy_exports
from mamihoi._io import atomic_folder, atomic_write
from mamihoi.body.rotations import matrix_to_axis_angle
from mamihoi.body.skeleton import global_to_local
from mamihoi.format.batch import HOIMotion
from mamihoi.format.representation import OBJ_COM
from mamihoi.format.canonical import from_canonical, rotations_from_canonical

__all__ = ["NPZ_KEYS", "FPS", "motion_to_world", "sequence_arrays", "write_npz", "object_vertices",
           "write_ply_sequence", "write_folder", "sequence_file_stem"]

T = TypeVar("T")

# the old temp-file helper: ImportError naming its replacement
__getattr__, _ = lazy_exports(__name__, {}, {"atomic_path": "mamihoi._io.temporary_sibling (mamihoi._io.atomic_write "
                                               "writes, renames and cleans up in one call)"})

FPS = 30
NPZ_KEYS: tuple[str, ...] = (
    "seq_name", "text", "object_name", "global_jpos", "joint_rot", "root_orient", "pose_body", "obj_com", "obj_rot",
    "obj_scale", "contacts", "gt_global_jpos", "gt_joint_rot", "gt_root_orient", "gt_pose_body", "gt_obj_com",
    "gt_obj_rot", "gt_contacts", "waypoint_frames", "waypoints", "rest_offsets", "canon_rot", "canon_trans",
    "window_start", "fps", "sampler",
)


def motion_to_world(motion: HOIMotion, canon_rot: Tensor, canon_trans: Tensor) -> dict[str, Tensor]:
    """World-frame arrays of a canonical :class:`HOIMotion` (all frames, padded ones included).

    Args:
        motion: decoded motion ``[B, T, ...]`` in the canonical window frame.
        canon_rot: ``[B, 3, 3]`` and canon_trans ``[B, 3]``: world -> canonical transform of each window.

    Returns:
        ``global_jpos [B,T,24,3]``, ``joint_rot [B,T,22,3,3]``, ``root_orient [B,T,3]``, ``pose_body [B,T,63]``,
        ``obj_com [B,T,3]``, ``obj_rot [B,T,3,3]``, ``contacts [B,T,4]``.
    """
    batch, frames = motion.joints.shape[:2]
    rot = canon_rot.to(motion.joints.dtype)
    trans = canon_trans.to(motion.joints.dtype)
    joints = from_canonical(motion.joints, rot, trans)
    joint_rot = rotations_from_canonical(motion.joint_rot, rot)
    local = global_to_local(joint_rot)
    axis_angle = matrix_to_axis_angle(local)  # [B,T,22,3]
    return {
        "global_jpos": joints,
        "joint_rot": joint_rot,
        "root_orient": axis_angle[:, :, 0],
        "pose_body": axis_angle[:, :, 1:].reshape(batch, frames, 63),
        "obj_com": from_canonical(motion.object_com, rot, trans),
        "obj_rot": rotations_from_canonical(motion.object_rot, rot),
        "contacts": motion.contacts,
    }


def _waypoints(waypoints: Tensor, waypoint_mask: Tensor, canon_rot: Tensor,
               canon_trans: Tensor) -> tuple[Tensor, Tensor]:
    """Given object COM of one window (``[T, 220]`` condition and mask, metres): frames ``[K]`` and world points
    ``[K, 3]`` (z NaN where not given)."""
    given = waypoint_mask[:, OBJ_COM]  # [T, 3]
    frames = torch.nonzero(given[:, :2].all(dim=-1)).flatten()
    points = waypoints[frames, OBJ_COM].clone()
    has_z = given[frames, 2]
    world = from_canonical(points[None], canon_rot[None], canon_trans[None])[0]
    # canon_rot is a rotation about z, so x, y do not depend on the (unknown) z
    world[:, 2] = torch.where(has_z, world[:, 2], torch.full_like(world[:, 2], float("nan")))
    return frames, world


def sequence_file_stem(seq_name: str, window_start: int) -> str:
    """``{seq_name}`` for a window at the start of its sequence, else ``{seq_name}_from{start}``."""
    return seq_name if window_start == 0 else f"{seq_name}_from{window_start}"


def sequence_arrays(output: Mapping[str, Any], index: int) -> dict[str, np.ndarray]:
    """The ``.npz`` arrays (see the module docstring) of sample ``index`` of a ``predict_step`` output."""
    meta = output["batch"]
    length = int(meta["lengths"][index])
    canon_rot, canon_trans = meta["canon_rot"][index:index + 1], meta["canon_trans"][index:index + 1]
    arrays: dict[str, Any] = {}
    for prefix, motion in (("", output["prediction"]), ("gt_", output["target"])):
        world = motion_to_world(_select(motion, index), canon_rot, canon_trans)
        for key, value in world.items():
            arrays[prefix + key] = value[0, :length]
    frames, waypoints = _waypoints(meta["waypoints"][index, :length], meta["waypoint_mask"][index, :length],
                                   canon_rot[0], canon_trans[0])
    arrays.update({
        "waypoint_frames": frames, "waypoints": waypoints, "rest_offsets": meta["rest_offsets"][index],
        "canon_rot": canon_rot[0], "canon_trans": canon_trans[0], "window_start": meta["window_start"][index],
        "obj_scale": meta["object_scale"][index],
    })
    out = {k: v.detach().cpu().numpy() if isinstance(v, Tensor) else v for k, v in arrays.items()}
    out.update({
        "seq_name": np.array(meta["seq_name"][index]), "text": np.array(meta["text"][index]),
        "object_name": np.array(meta["object_name"][index]), "fps": np.array(FPS),
        "sampler": np.array(json.dumps({**output.get("sampler", {}), "seed": output.get("seed")}, default=str)),
    })
    for key in ("global_jpos", "joint_rot", "obj_com", "obj_rot", "gt_global_jpos", "gt_obj_com", "waypoints"):
        out[key] = out[key].astype(np.float32)
    return {key: out[key] for key in NPZ_KEYS}


def _select(motion: HOIMotion, index: int) -> HOIMotion:
    changes = {f.name: getattr(motion, f.name)[index:index + 1] for f in fields(motion)
               if isinstance(getattr(motion, f.name), Tensor)}
    return replace(motion, **changes)


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], *, compressed: bool = True) -> Path:
    """Write ``arrays`` to ``path`` atomically: a complete file or none (a temp file, then ``os.replace``)."""
    return atomic_write(path, lambda f: (np.savez_compressed if compressed else np.savez)(f, **arrays))


def object_vertices(rest_vertices: Tensor | np.ndarray, obj_com: np.ndarray, obj_rot: np.ndarray,
                    scale: float) -> np.ndarray:
    """Posed object vertices ``[T, V, 3]``: ``obj_com_t + obj_rot_t @ (s (v - m))``, m = rest vertex mean."""
    rest = np.asarray(rest_vertices, dtype=np.float64)
    local = float(scale) * (rest - rest.mean(axis=0))
    return (np.einsum("tij,vj->tvi", obj_rot, local) + obj_com[:, None, :]).astype(np.float32)


def write_ply_sequence(folder: str | Path, vertices: np.ndarray, faces: np.ndarray, *, every: int = 1,
                       prefix: str = "frame") -> Path:
    """Per-frame meshes ``{folder}/{prefix}_{t:04d}.ply`` of ``vertices [T, V, 3]`` and ``faces [F, 3]``.

    The folder appears complete or not at all: frames are written into a temporary sibling folder that is
    renamed at the end (an existing folder of the same name is replaced).
    """
    import trimesh

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    folder = Path(folder)
    faces = np.asarray(faces)
    with atomic_folder(folder) as staging:
        for t in range(0, vertices.shape[0], every):
            mesh = trimesh.Trimesh(vertices=vertices[t], faces=faces, process=False)
            mesh.export(staging / f"{prefix}_{t:04d}.ply", file_type="ply")
    return folder
