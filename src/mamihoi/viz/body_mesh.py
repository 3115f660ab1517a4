"""SMPL-X body meshes for the previews and the viewer, from the motions we export (global joint rotations and
joint positions), when an SMPL-X model folder is configured; the skeleton is drawn otherwise.

The exported files carry neither the subject's shape (betas) nor gender, so the mesh is the neutral model at its
mean shape, placed with its root joint on the motion's root joint (``trans = root - J_0``,
:meth:`mamihoi.body.smplx_body.SMPLXBody.pose_from_global`). Bone lengths of the mean shape differ from the
subject's, so hands and feet of the mesh can sit a few centimetres from the skeleton's.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

__all__ = ["smplx_mesh_frames", "BODY_MESH_COLOUR"]

#: colour of the sample's body mesh (RGB 0-1)
BODY_MESH_COLOUR = (0.62, 0.70, 0.86)


@functools.lru_cache(maxsize=2)
def _body(folder: str, gender: str):
    from mamihoi.body.smplx_body import SMPLXBody

    return SMPLXBody(folder, gender, batch_size=32)


def smplx_mesh_frames(
    joint_rot: np.ndarray, root: np.ndarray, model_folder: str | os.PathLike, *, gender: str = "neutral",
) -> tuple[np.ndarray, np.ndarray]:
    """SMPL-X vertices of every frame of a motion.

    Args:
        joint_rot: ``[T, 22, 3, 3]`` global joint rotations (relative to SMPL-X's rest frame, as exported).
        root: ``[T, 3]`` root joint positions, metres.
        model_folder: folder holding ``smplx/SMPLX_<GENDER>.npz`` (see :mod:`mamihoi.body.smplx_body`).
        gender: model file to use.

    Returns:
        ``(vertices [T, V, 3] float32 metres, faces [F, 3] int64)``.
    """
    import torch

    joint_rot = np.asarray(joint_rot, dtype=np.float32)
    root = np.asarray(root, dtype=np.float32)
    if joint_rot.ndim != 4 or joint_rot.shape[1:] != (22, 3, 3) or root.shape != (len(joint_rot), 3):
        raise ValueError(f"smplx_mesh_frames: expected joint_rot [T, 22, 3, 3] and root [T, 3], got "
                         f"{list(joint_rot.shape)} and {list(root.shape)}")
    body = _body(str(Path(model_folder).expanduser()), gender)
    with torch.no_grad():
        pose = body.pose_from_global(torch.from_numpy(joint_rot), torch.from_numpy(root))
        vertices = body(*pose)
    return vertices.float().numpy(), body.faces.numpy().astype(np.int64)
