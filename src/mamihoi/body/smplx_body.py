"""SMPL-X body meshes through the ``smplx`` package, with hand and foot vertex sets from the skinning weights.

Model files are licensed and never shipped: register at https://smpl-x.is.tue.mpg.de, download "SMPL-X",
and lay the files out as ``<model_folder>/smplx/SMPLX_NEUTRAL.npz`` (and ``SMPLX_MALE.npz``,
``SMPLX_FEMALE.npz``). Poses follow the dataset records: ``root_orient [..., 3]`` and ``pose_body [..., 63]``
axis-angle in SMPL-X's own (y-up) rest frame, ``trans [..., 3]`` the SMPL-X translation (the root joint sits at
``trans + J_0(betas)``), hands flat (``flat_hand_mean=True``, no PCA).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from mamihoi.body import skeleton as S
from mamihoi.body.rotations import matrix_to_axis_angle

__all__ = ["SMPLXBody", "SMPLX_JOINTS24", "SMPLX_LEFT_WRIST", "SMPLX_RIGHT_WRIST", "smplx_model_file"]

SMPLX_LEFT_WRIST, SMPLX_RIGHT_WRIST = 20, 21
SMPLX_LEFT_ANKLE, SMPLX_RIGHT_ANKLE = 7, 8
# SMPL-X joints of the 24-joint skeleton: the 22 body joints, left_middle1 (28) and right_middle1 (43).
SMPLX_JOINTS24: tuple[int, ...] = (*range(22), 28, 43)
_DOWNLOAD = "https://smpl-x.is.tue.mpg.de (free registration; SMPL-X model licence, non-commercial research)"


def smplx_model_file(model_folder: str | os.PathLike, gender: str = "neutral", ext: str = "npz") -> Path:
    """The file ``smplx.create`` reads: ``<model_folder>/smplx/SMPLX_<GENDER>.<ext>``."""
    return Path(model_folder) / "smplx" / f"SMPLX_{gender.upper()}.{ext}"


def _subtree(parents: list[int], root: int) -> set[int]:
    members = {root}
    for j, p in enumerate(parents):  # parents precede children in SMPL-X's kinematic tree
        if p in members:
            members.add(j)
    return members


class SMPLXBody(nn.Module):
    """SMPL-X meshes for batches of any leading shape.

    Args:
        model_folder: folder holding ``smplx/SMPLX_<GENDER>.npz``.
        gender: ``"neutral"``, ``"male"`` or ``"female"``.
        batch_size: bodies per ``smplx`` call (smplx fixes it at creation); inputs are chunked and padded to it.
        num_betas: shape coefficients used (the model may offer fewer: then at most as many as it has).
        ext: model file extension, ``"npz"`` or ``"pkl"``.
    """

    def __init__(
        self,
        model_folder: str | os.PathLike,
        gender: str = "neutral",
        *,
        batch_size: int = 64,
        num_betas: int = 16,
        ext: str = "npz",
    ) -> None:
        super().__init__()
        if gender not in ("neutral", "male", "female"):
            raise ValueError(f"gender: expected 'neutral', 'male' or 'female', got {gender!r}")
        path = smplx_model_file(model_folder, gender, ext)
        if not path.is_file():
            raise FileNotFoundError(
                f"SMPL-X model file not found: expected {path} (layout <model_folder>/smplx/SMPLX_NEUTRAL.npz, "
                f"SMPLX_MALE.npz, SMPLX_FEMALE.npz). Download the SMPL-X model from {_DOWNLOAD}."
            )
        import smplx

        self.model = smplx.create(
            str(model_folder), model_type="smplx", gender=gender, ext=ext, use_pca=False,
            flat_hand_mean=True, batch_size=batch_size, num_betas=num_betas,
        )
        self.model.requires_grad_(False)
        self.batch_size = batch_size
        self.gender = gender
        parents = self.model.parents.tolist()
        dominant = self.model.lbs_weights.argmax(dim=1)

        def vertex_ids(root: int) -> torch.Tensor:
            joints = torch.tensor(sorted(_subtree(parents, root)))
            return torch.nonzero(torch.isin(dominant, joints)).flatten()

        self.left_hand_ids = vertex_ids(SMPLX_LEFT_WRIST)
        self.right_hand_ids = vertex_ids(SMPLX_RIGHT_WRIST)
        self.left_foot_ids = vertex_ids(SMPLX_LEFT_ANKLE)
        self.right_foot_ids = vertex_ids(SMPLX_RIGHT_ANKLE)
        for name in ("left_hand_ids", "right_hand_ids", "left_foot_ids", "right_foot_ids"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"{path}: no vertex is dominated by the {name[:-4].replace('_', ' ')} joints; "
                                 "the skinning weights do not look like SMPL-X's")

    @property
    def num_betas(self) -> int:
        return self.model.num_betas

    @property
    def faces(self) -> torch.Tensor:
        """``[F, 3]`` long triangle indices."""
        return self.model.faces_tensor.long()

    def _run(self, root_orient, pose_body, trans, betas) -> tuple[torch.Tensor, torch.Tensor]:
        lead = root_orient.shape[:-1]
        for name, x, size in (("root_orient", root_orient, 3), ("pose_body", pose_body, 63), ("trans", trans, 3)):
            if x.shape != (*lead, size):
                raise ValueError(f"{name}: expected shape {[*lead, size]}, got {list(x.shape)}")
        if betas is None:
            betas = root_orient.new_zeros(*lead, self.num_betas)
        betas = betas.expand(*lead, betas.shape[-1])
        if betas.shape[-1] > self.num_betas:
            raise ValueError(f"betas: this SMPL-X model uses {self.num_betas} shape coefficients, got "
                             f"{betas.shape[-1]} (build SMPLXBody with num_betas={betas.shape[-1]} if the model "
                             "file has them)")
        betas = torch.nn.functional.pad(betas, (0, self.num_betas - betas.shape[-1]))
        dtype = self.model.v_template.dtype
        flat = [t.reshape(-1, t.shape[-1]).to(dtype) for t in (root_orient, pose_body, trans, betas)]
        n = flat[0].shape[0]
        verts, joints = [], []
        zeros = {k: flat[0].new_zeros(self.batch_size, d) for k, d in (
            ("jaw_pose", 3), ("leye_pose", 3), ("reye_pose", 3), ("left_hand_pose", 45), ("right_hand_pose", 45),
            ("expression", self.model.num_expression_coeffs))}
        for start in range(0, n, self.batch_size):
            chunk = [t[start:start + self.batch_size] for t in flat]
            size = chunk[0].shape[0]
            chunk = [torch.nn.functional.pad(t, (0, 0, 0, self.batch_size - size)) for t in chunk]
            out = self.model(global_orient=chunk[0], body_pose=chunk[1], transl=chunk[2], betas=chunk[3], **zeros)
            verts.append(out.vertices[:size])
            joints.append(out.joints[:size, : len(self.model.parents)])
        v, j = torch.cat(verts), torch.cat(joints)
        return v.reshape(*lead, *v.shape[1:]), j.reshape(*lead, *j.shape[1:])

    def forward(
        self, root_orient: torch.Tensor, pose_body: torch.Tensor, trans: torch.Tensor,
        betas: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Mesh vertices ``[..., V, 3]`` metres from ``root_orient [..., 3]``, ``pose_body [..., 63]``,
        ``trans [..., 3]`` and ``betas [..., <= num_betas]`` (broadcast; zeros when None)."""
        return self._run(root_orient, pose_body, trans, betas)[0]

    def vertices_and_joints(self, root_orient, pose_body, trans, betas=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(vertices [..., V, 3], joints24 [..., 24, 3])``; joints24 are SMPL-X joints :data:`SMPLX_JOINTS24`."""
        v, j = self._run(root_orient, pose_body, trans, betas)
        return v, j[..., list(SMPLX_JOINTS24), :]

    def rest_joints(self, betas: torch.Tensor | None = None) -> torch.Tensor:
        """All SMPL-X joints at zero pose and translation, ``[..., J, 3]`` (``J_0`` is the root)."""
        lead = () if betas is None else betas.shape[:-1]
        z = self.model.v_template.new_zeros(*lead, 3)
        return self._run(z, z.new_zeros(*lead, 63), z, betas)[1]

    def pose_from_global(
        self, joint_rot: torch.Tensor, root_position: torch.Tensor, betas: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Invert decoding: global rotations ``[..., 22, 3, 3]`` (relative to SMPL-X's rest frame, as in the real
        records) and root joint positions ``[..., 3]`` -> ``(root_orient, pose_body, trans)``."""
        aa = matrix_to_axis_angle(S.global_to_local(joint_rot))
        root = self.rest_joints(betas)[..., 0, :].to(root_position)
        return aa[..., 0, :], aa[..., 1:, :].flatten(-2), root_position - root

    @staticmethod
    def _pair(points: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        # Equal counts per side: the smaller set is padded by cycling its own vertices (duplicates leave
        # nearest-distance and contact tests unchanged).
        p = max(len(left), len(right))
        ids = [ids.repeat((p + len(ids) - 1) // len(ids))[:p] for ids in (left, right)]
        return torch.stack([points[..., ids[0].to(points.device), :], points[..., ids[1].to(points.device), :]],
                           dim=-3)

    def hand_points(self, root_orient, pose_body, trans, betas=None) -> torch.Tensor:
        """Hand vertices ``[..., 2, P, 3]`` (left, right): vertices whose dominant skinning weight is the wrist or
        a finger joint of that side."""
        return self._pair(self.forward(root_orient, pose_body, trans, betas), self.left_hand_ids,
                          self.right_hand_ids)

    def foot_points(self, root_orient, pose_body, trans, betas=None) -> torch.Tensor:
        """Foot vertices ``[..., 2, P, 3]`` (left, right): dominant weight on the ankle or foot joint."""
        return self._pair(self.forward(root_orient, pose_body, trans, betas), self.left_foot_ids,
                          self.right_foot_ids)
