"""The released reconstruction guidance, offered next to ours so that the paper's sampling can be reproduced.

Sources: DON738110198/MaMi-HOI train/trainer_control_GAPA_chois.py (``apply_different_guidance_loss``,
``apply_hand_object_interaction_guidance_loss``, ``apply_feet_floor_contact_guidance``) and
manip/model/transformer_control_GAPA_motion_cond_diffusion.py (``p_mean_variance_reconstruction_guidance``,
``p_sample_loop_guided``). At every sampling step with ``0 < t < 10``, on the predicted x0 (normalised):

    x0 <- clamp(x0 - s var_t dL/dx0, -1, 1),    s = 1000,   var_t = beta_t (1 - abar_{t-1}) / (1 - abar_t)
    L = 1e4 L_hoi + 3e5 L_feet
    L_feet = B mean_{b,t} (min(z_ltoe, z_rtoe) - 0.02)^2                                     (metres)
    L_hoi  = B (L_contact + L_consistency + 100 L_floor)
    L_contact     = mean_{b,t,h} relu(c_h d_h - 0.02),  d_h = min_p ||j_h - p||,  j_h the middle-finger joints
                    22/23, c_h = [predicted contact label of hand h > 0.95] (not differentiated)
    L_consistency = sum_h (1 - mean_{b,t,s} cos(u_h(t), u_h(s)) c_h(t) c_h(s)),  u_h = R^T (j_h - c), the
                    object rotation R and centre c not differentiated
    L_floor       = mean_{b,t,p} |min(z_p, 0)|  over the object points p

Joints come from forward kinematics of the predicted rotations from the predicted root joint (the release runs
SMPL-X on the same pose). Differences, on purpose: the object points are the batch's surface samples
(``object_points``; the release uses every mesh vertex, at most 30,000), and the means run over valid frames
(the release cuts the window to the first sequence's length). The update is in normalised units, as the release's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

from mamihoi.body.skeleton import LEFT_FOOT, LEFT_MIDDLE, RIGHT_FOOT, RIGHT_MIDDLE
from mamihoi.format.representation import CONTACTS, OBJ_COM, OBJ_ROT
from mamihoi.diffusion._renamed import renamed_keywords
from mamihoi.diffusion.objective import Denormalise, fk_joints, object_points_world
from mamihoi.diffusion.schedule import NUM_TRAIN_TIMESTEPS

__all__ = ["ReleaseReconstructionGuidance"]


def posterior_variance(num_train_timesteps: int = NUM_TRAIN_TIMESTEPS, s: float = 0.008) -> Tensor:
    """``[T]`` float64: beta_t (1 - abar_{t-1}) / (1 - abar_t) of the cosine schedule (0 at t = 0), computed in
    float64 as the release does (diffusers' scheduler tables are float32: 4 significant digits at t = 1)."""
    steps = torch.arange(num_train_timesteps + 1, dtype=torch.float64) / num_train_timesteps
    curve = torch.cos((steps + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - curve[1:] / curve[:-1]).clamp(0, 0.999)
    abar = torch.cumprod(1 - betas, dim=0)
    abar_prev = torch.cat([abar.new_ones(1), abar[:-1]])
    return betas * (1 - abar_prev) / (1 - abar)


class ReleaseReconstructionGuidance:
    """The release's guided x0 update (module docstring); ``guide(x0, t) -> x0'``, a no-op outside 0 < t < 10.

    :func:`mamihoi.diffusion.sample` passes the timestep to callables whose ``timestep_aware`` is True; use it
    with ``guidance_last_k >= 10`` (the default) and 1000-step DDPM, the release's sampler.

    Args:
        denormalise: normalised [B,T,220] -> metric [B,T,220] (``denormalize=``: its earlier name, deprecated).
        rest_offsets: ``[B,24,3]`` the subjects' joint offsets (metres), for FK.
        object_points: ``[B,P,3]`` object surface points in the object's local frame (metres).
        obj_rot_ref: ``[B,3,3]`` each window's reference rotation (object rotation = R_rel @ R_ref).
        mask: ``[B,T]`` bool valid frames (None = all valid).
        num_train_timesteps: T of the training schedule (for var_t).
        scale: the release's ``classifier_scale`` (1000). hoi_weight, feet_weight: 1e4 and 3e5.
        active: the timesteps where the update runs (default 1..9, the release's ``0 < i < 10``).
        clamp: clamp every channel of the result to [-1, 1], as the release.
    """

    timestep_aware = True

    @renamed_keywords("ReleaseReconstructionGuidance", denormalize="denormalise")
    def __init__(
        self,
        denormalise: Denormalise,
        rest_offsets: Tensor,
        object_points: Tensor,
        obj_rot_ref: Tensor,
        *,
        mask: Tensor | None = None,
        num_train_timesteps: int = NUM_TRAIN_TIMESTEPS,
        scale: float = 1e3,
        hoi_weight: float = 1e4,
        feet_weight: float = 3e5,
        active: range = range(1, 10),
        clamp: bool = True,
    ) -> None:
        batch = rest_offsets.shape[0]
        if rest_offsets.ndim != 3 or rest_offsets.shape[1:] != (24, 3):
            raise ValueError(f"rest_offsets must be [B,24,3], got {list(rest_offsets.shape)}")
        if object_points.ndim != 3 or object_points.shape[0] != batch or object_points.shape[-1] != 3:
            raise ValueError(f"object_points must be [{batch},P,3], got {list(object_points.shape)}")
        if obj_rot_ref.shape != (batch, 3, 3):
            raise ValueError(f"obj_rot_ref must be [{batch},3,3], got {list(obj_rot_ref.shape)}")
        if mask is not None and (mask.dtype != torch.bool or mask.ndim != 2 or mask.shape[0] != batch):
            raise ValueError(f"mask must be a [{batch},T] bool tensor, got {mask.dtype} {list(mask.shape)}")
        self.denormalise = denormalise
        self.rest_offsets, self.object_points = rest_offsets, object_points
        self.obj_rot_ref, self.mask = obj_rot_ref, mask
        self.variance = posterior_variance(num_train_timesteps)
        self.scale, self.hoi_weight, self.feet_weight = float(scale), float(hoi_weight), float(feet_weight)
        self.active, self.clamp = active, clamp

    @classmethod
    @renamed_keywords("ReleaseReconstructionGuidance.from_batch", denormalize="denormalise")
    def from_batch(cls, batch: Mapping[str, object], denormalise: Denormalise, **kwargs: object):
        """Build from an ``HOIBatch`` (``rest_offsets``, ``object_points``, ``obj_rot_ref``, ``mask``)."""
        missing = [k for k in ("rest_offsets", "object_points", "obj_rot_ref", "mask")
                   if not isinstance(batch.get(k), Tensor)]
        if missing:
            raise KeyError(f"ReleaseReconstructionGuidance needs batch tensors {missing}; "
                           f"the batch has {sorted(batch)}")
        return cls(denormalise, batch["rest_offsets"], batch["object_points"], batch["obj_rot_ref"],
                   mask=batch["mask"], **kwargs)  # type: ignore[arg-type]

    def loss(self, x0: Tensor) -> Tensor:
        """The release's guidance loss L of a normalised x0 [B,T,220] (a scalar)."""
        bsz, frames, _ = x0.shape
        valid = (torch.ones(bsz, frames, device=x0.device) if self.mask is None else
                 self.mask.to(x0.device).float()).to(x0.dtype)
        count = valid.sum().clamp_min(1.0)
        metric = self.denormalise(x0)
        flat = metric.reshape(bsz * frames, -1)
        joints = fk_joints(flat, self.rest_offsets.to(x0).repeat_interleave(frames, 0)).reshape(bsz, frames, 24, 3)
        points = object_points_world(flat, self.object_points.to(x0).repeat_interleave(frames, 0),
                                     self.obj_rot_ref.to(x0).repeat_interleave(frames, 0))
        points = points.reshape(bsz, frames, -1, 3)

        toes = joints[:, :, [LEFT_FOOT, RIGHT_FOOT], 2].min(dim=-1).values  # [B,T]
        loss_feet = ((toes - 0.02).square() * valid).sum() / count

        hands = joints[:, :, [LEFT_MIDDLE, RIGHT_MIDDLE]]  # [B,T,2,3]
        dist = torch.cdist(hands.reshape(bsz * frames, 2, 3), points.reshape(bsz * frames, -1, 3))
        dist = dist.min(dim=-1).values.reshape(bsz, frames, 2)
        contact = (x0[..., CONTACTS.start:CONTACTS.start + 2] > 0.95).detach().to(x0.dtype)  # [B,T,2]
        loss_contact = (torch.relu(dist * contact - 0.02) * valid[..., None]).sum() / (2 * count)

        rot = (metric[..., OBJ_ROT].reshape(bsz, frames, 3, 3) @ self.obj_rot_ref.to(x0)[:, None]).detach()
        local = torch.einsum("btji,bthj->bthi", rot, hands - metric[..., None, OBJ_COM].detach())  # R^T (j - c)
        unit = local / local.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        similarity = torch.einsum("bthi,bshi->bhts", unit, unit)  # [B,2,T,T]
        pair = (contact.transpose(1, 2)[..., :, None] * contact.transpose(1, 2)[..., None, :])
        pair_valid = valid[:, None, :, None] * valid[:, None, None, :]
        per_hand = (similarity * pair * pair_valid).sum(dim=(0, 2, 3)) / pair_valid.sum(dim=(0, 2, 3)).clamp_min(1)
        loss_consistency = (1 - per_hand).sum()

        loss_floor = (torch.relu(-points[..., 2]) * valid[..., None]).sum() / (count * points.shape[2])
        loss_hoi = bsz * (loss_contact + loss_consistency + 100 * loss_floor)
        return self.hoi_weight * loss_hoi + self.feet_weight * bsz * loss_feet

    def __call__(self, x0: Tensor, timestep: int) -> Tensor:
        """x0 [B,T,220] normalised, timestep t (int) -> the guided x0 (unchanged when t is not active)."""
        if int(timestep) not in self.active:
            return x0
        with torch.inference_mode(False), torch.enable_grad():
            for name in ("rest_offsets", "object_points", "obj_rot_ref", "mask"):
                value = getattr(self, name)
                if isinstance(value, Tensor) and value.is_inference():
                    setattr(self, name, value.clone())
            x = x0.detach().clone().requires_grad_(True)
            (grad,) = torch.autograd.grad(self.loss(x), x)
        step = self.scale * float(self.variance[int(timestep)])
        out = x0.detach() - step * grad.to(x0.dtype)
        return out.clamp(-1.0, 1.0) if self.clamp else out
