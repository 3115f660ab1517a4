"""Reconstruction guidance: gradient steps on the predicted x0 that lower a differentiable physical cost.

Each guidance object is a callable ``x0 [B,T,220] (normalised) -> x0'`` for :func:`mamihoi.diffusion.sample`'s
``guidance=[...]`` (applied in the last ``guidance_last_k`` steps). With C(x0) its cost summed over the batch,
one call does ``num_iterations`` times ``x0 <- x0 - step_size * dC/dx0`` (gradient in the normalised space).
Costs are sums over valid frames (so a frame's gradient does not shrink with the sequence length) and decode
x0 with the given ``denormalise`` (``Representation.denormalise``; ``denormalize=``: its earlier name, deprecated);
heights are z, metres, floor at ``floor_height``. Contact indicators come from the predicted contact channels and
are not differentiated.

- :class:`HandObjectContactGuidance`: on frames whose predicted hand contact label > 0.5,
  ``C = sum d(hand joint, nearest object point)`` with object points ``c + R_rel R_ref v_p``.
- :class:`FeetOnFloorGuidance`: ``C = sum_all relu(floor - h) + sum_contact |h - floor|`` over the toe joints,
  h their height, "contact" = frames whose predicted foot contact label > 0.5.
- :class:`ObjectAboveFloorGuidance`: ``C = sum relu(floor - min_p z_p)`` over frames, z_p the object points' heights.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from mamihoi.body.skeleton import LEFT_FOOT, LEFT_MIDDLE, NUM_JOINTS, RIGHT_FOOT, RIGHT_MIDDLE
from mamihoi.format.representation import CONTACTS, JOINT_POS
from mamihoi.diffusion._renamed import renamed_keywords
from mamihoi.diffusion.objective import Denormalise, object_points_world
from mamihoi.diffusion.release_guidance import ReleaseReconstructionGuidance
from mamihoi.diffusion.schedule import NUM_TRAIN_TIMESTEPS

GuidanceName = Literal["hand_contact", "feet_on_floor", "object_above_floor"]
#: the reconstruction guidance :class:`GuidanceOptions` can name, in the order of :class:`GuidanceName`
GUIDANCE_NAMES: tuple[str, ...] = ("hand_contact", "feet_on_floor", "object_above_floor")

_LHAND, _RHAND, _LFOOT, _RFOOT = (CONTACTS.start + i for i in range(4))


def _batch_tensor(batch: Mapping[str, object], key: str) -> Tensor:
    if key not in batch or not isinstance(batch[key], Tensor):
        raise KeyError(f"batch[{key!r}] (a tensor) is required by this guidance; the batch has {sorted(batch)}")
    return batch[key]  # type: ignore[return-value]


@dataclass(frozen=True)
class GuidanceOptions:
    """What steers sampling in test and predict, declared once (``HOIDiffusionModule(guidance=...)``,
    ``model.guidance`` in a config). Validation samples are never guided.

    Attributes:
        names: reconstruction guidance to apply, in order. Any of ``"hand_contact"``, ``"feet_on_floor"``,
            ``"object_above_floor"``, in the sampler's last ``guidance_last_k`` steps; none by default.
        release: also the release's reconstruction guidance.
            :class:`~mamihoi.diffusion.ReleaseReconstructionGuidance`: its update, its 0 < t < 10 window and
            weights; with the 1000-step DDPM test sampler it reproduces the paper's sampling.
        step_size: gradient step on x0 (normalised units). Of the ``names`` guidance.
        iterations: gradient steps per guided sampling step.
        inpaint_conditions: also impose the waypoints by inpainting. At every step; by default they are only an
            input, as in the paper.
    """

    names: tuple[GuidanceName, ...] = ()
    release: bool = False
    step_size: float = 0.02
    iterations: int = 1
    inpaint_conditions: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        unknown = [name for name in self.names if name not in GUIDANCE_NAMES]
        if unknown:
            raise ValueError(f"guidance: unknown {unknown}; choose from {GUIDANCE_NAMES}")
        if self.step_size <= 0:
            raise ValueError(f"guidance step_size must be > 0, got {self.step_size}")
        if self.iterations < 1:
            raise ValueError(f"guidance iterations must be >= 1, got {self.iterations}")

    def build(self, batch: Mapping[str, object], denormalise: Denormalise, *,
              num_train_timesteps: int = NUM_TRAIN_TIMESTEPS) -> list:
        """The guidance callables for ``batch``: one per name, then the release's when ``release`` (empty: none)."""
        kinds = {"hand_contact": HandObjectContactGuidance, "feet_on_floor": FeetOnFloorGuidance,
                 "object_above_floor": ObjectAboveFloorGuidance}
        out: list = [kinds[name].from_batch(batch, denormalise, step_size=self.step_size,
                                            num_iterations=self.iterations) for name in self.names]
        if self.release:
            out.append(ReleaseReconstructionGuidance.from_batch(batch, denormalise,
                                                                num_train_timesteps=num_train_timesteps))
        return out


class ReconstructionGuidance:
    """Base class: subclasses define :meth:`cost` (``[B]`` per-sequence cost of a normalised x0).

    Args:
        denormalise: normalised [B,T,220] -> metric [B,T,220].
        step_size: gradient step on x0 (normalised units per unit of cost gradient).
        num_iterations: gradient steps per call.
        mask: ``[B,T]`` bool valid frames (None = all frames valid).
    """

    @renamed_keywords("ReconstructionGuidance", denormalize="denormalise")
    def __init__(
        self,
        denormalise: Denormalise,
        *,
        step_size: float = GuidanceOptions.step_size,
        num_iterations: int = GuidanceOptions.iterations,
        mask: Tensor | None = None,
    ) -> None:
        if step_size <= 0:
            raise ValueError(f"step_size must be > 0, got {step_size}")
        if num_iterations < 1:
            raise ValueError(f"num_iterations must be >= 1, got {num_iterations}")
        if mask is not None and (mask.dtype != torch.bool or mask.ndim != 2):
            raise ValueError(f"mask must be a [B,T] bool tensor, got {mask.dtype} {list(mask.shape)}")
        self.denormalise = denormalise
        self.step_size = float(step_size)
        self.num_iterations = int(num_iterations)
        self.mask = mask

    def valid(self, x0: Tensor) -> Tensor:
        """``[B,T]`` float weights of the valid frames."""
        if self.mask is None:
            return torch.ones(x0.shape[:2], dtype=x0.dtype, device=x0.device)
        if self.mask.shape != x0.shape[:2]:
            raise ValueError(f"guidance mask is {list(self.mask.shape)}, x0 is {list(x0.shape)}")
        return self.mask.to(device=x0.device, dtype=x0.dtype)

    def cost(self, x0: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _leave_inference_mode(self) -> None:
        """Replace stored inference-mode tensors (e.g. a batch moved under Lightning's ``inference_mode``) by
        normal copies, which autograd may save for backward."""
        for name, value in vars(self).items():
            if isinstance(value, Tensor) and value.is_inference():
                setattr(self, name, value.clone())

    def __call__(self, x0: Tensor) -> Tensor:
        with torch.inference_mode(False), torch.enable_grad():
            self._leave_inference_mode()
            x = x0.detach().clone()  # a normal tensor even when x0 was made under inference_mode
            for _ in range(self.num_iterations):
                x = x.clone().requires_grad_(True)
                (grad,) = torch.autograd.grad(self.cost(x).sum(), x)
                x = (x - self.step_size * grad).detach()
        return x


def _joints(x_metric: Tensor) -> Tensor:
    return x_metric[..., JOINT_POS].reshape(*x_metric.shape[:-1], NUM_JOINTS, 3)


class _ObjectGuidance(ReconstructionGuidance):
    def __init__(
        self,
        denormalise: Denormalise,
        object_points: Tensor,
        obj_rot_ref: Tensor,
        **kwargs: object,
    ) -> None:
        super().__init__(denormalise, **kwargs)  # type: ignore[arg-type]
        if object_points.ndim != 3 or object_points.shape[-1] != 3:
            raise ValueError(f"object_points must be [B,P,3], got {list(object_points.shape)}")
        if obj_rot_ref.shape != (object_points.shape[0], 3, 3):
            raise ValueError(f"obj_rot_ref must be [{object_points.shape[0]},3,3], got {list(obj_rot_ref.shape)}")
        self.object_points = object_points
        self.obj_rot_ref = obj_rot_ref

    def points(self, x_metric: Tensor) -> Tensor:
        """``[B,T,P,3]`` object points of every frame, metres."""
        bsz, frames, _ = x_metric.shape
        flat = x_metric.reshape(bsz * frames, -1)
        pts = self.object_points.to(x_metric).repeat_interleave(frames, dim=0)
        rot = self.obj_rot_ref.to(x_metric).repeat_interleave(frames, dim=0)
        return object_points_world(flat, pts, rot).reshape(bsz, frames, -1, 3)

    @classmethod
    @renamed_keywords("ReconstructionGuidance.from_batch", denormalize="denormalise")
    def from_batch(cls, batch: Mapping[str, object], denormalise: Denormalise, **kwargs: object):
        """Build from an ``HOIBatch`` (``object_points``, ``obj_rot_ref``, ``mask``)."""
        return cls(denormalise, _batch_tensor(batch, "object_points"), _batch_tensor(batch, "obj_rot_ref"),
                   mask=_batch_tensor(batch, "mask"), **kwargs)


class HandObjectContactGuidance(_ObjectGuidance):
    """Pull hand joints onto the object on predicted contact frames.

    ``C_b = sum_t valid * sum_{h in (left, right)} [contact_h > threshold] * min_p ||j_h - p||`` (metres),
    j_h = ``hand_joints[h]`` (default the middle-finger joints 22, 23). The gradient moves both the hand and
    the object. Args as :class:`ReconstructionGuidance`, plus ``object_points [B,P,3]`` (object local frame),
    ``obj_rot_ref [B,3,3]``, ``contact_threshold``.
    """

    @renamed_keywords("HandObjectContactGuidance", denormalize="denormalise")
    def __init__(
        self,
        denormalise: Denormalise,
        object_points: Tensor,
        obj_rot_ref: Tensor,
        *,
        hand_joints: Sequence[int] = (LEFT_MIDDLE, RIGHT_MIDDLE),
        contact_threshold: float = 0.5,
        **kwargs: object,
    ) -> None:
        super().__init__(denormalise, object_points, obj_rot_ref, **kwargs)
        if len(hand_joints) != 2:
            raise ValueError(f"hand_joints must be (left, right), got {hand_joints}")
        self.hand_joints = tuple(hand_joints)
        self.contact_threshold = float(contact_threshold)

    def cost(self, x0: Tensor) -> Tensor:
        x_metric = self.denormalise(x0)
        hands = _joints(x_metric)[:, :, list(self.hand_joints)]  # [B,T,2,3]
        pts = self.points(x_metric)  # [B,T,P,3]
        sq = (hands[:, :, :, None, :] - pts[:, :, None, :, :]).square().sum(-1)  # [B,T,2,P]
        dist = (sq.min(dim=-1).values + 1e-12).sqrt()  # [B,T,2]; eps keeps the gradient finite at 0
        contact = (x0[..., [_LHAND, _RHAND]].detach() > self.contact_threshold).to(x0.dtype)
        return (dist * contact * self.valid(x0)[..., None]).sum(dim=(1, 2))


class FeetOnFloorGuidance(ReconstructionGuidance):
    """Keep feet out of the floor always, and on it on predicted foot-contact frames.

    ``C_b = sum_t valid * sum_f (relu(floor - h_f) + [contact_f > threshold] |h_f - floor|)`` (metres), h_f the
    height of ``foot_joints[f]`` (default the toe joints 10, 11; contact channels 218, 219).
    """

    @renamed_keywords("FeetOnFloorGuidance", denormalize="denormalise")
    def __init__(
        self,
        denormalise: Denormalise,
        *,
        floor_height: float = 0.0,
        foot_joints: Sequence[int] = (LEFT_FOOT, RIGHT_FOOT),
        contact_threshold: float = 0.5,
        **kwargs: object,
    ) -> None:
        super().__init__(denormalise, **kwargs)  # type: ignore[arg-type]
        if len(foot_joints) != 2:
            raise ValueError(f"foot_joints must be (left, right), got {foot_joints}")
        self.floor_height = float(floor_height)
        self.foot_joints = tuple(foot_joints)
        self.contact_threshold = float(contact_threshold)

    def cost(self, x0: Tensor) -> Tensor:
        heights = _joints(self.denormalise(x0))[:, :, list(self.foot_joints), 2]  # [B,T,2]
        contact = (x0[..., [_LFOOT, _RFOOT]].detach() > self.contact_threshold).to(x0.dtype)
        per_foot = torch.relu(self.floor_height - heights) + contact * (heights - self.floor_height).abs()
        return (per_foot * self.valid(x0)[..., None]).sum(dim=(1, 2))

    @classmethod
    @renamed_keywords("FeetOnFloorGuidance.from_batch", denormalize="denormalise")
    def from_batch(cls, batch: Mapping[str, object], denormalise: Denormalise, **kwargs: object):
        """Build from an ``HOIBatch`` (uses its ``mask``)."""
        return cls(denormalise, mask=_batch_tensor(batch, "mask"), **kwargs)


class ObjectAboveFloorGuidance(_ObjectGuidance):
    """Lift the object out of the floor: ``C_b = sum_t valid * relu(floor - min_p z_p)`` (metres)."""

    @renamed_keywords("ObjectAboveFloorGuidance", denormalize="denormalise")
    def __init__(
        self,
        denormalise: Denormalise,
        object_points: Tensor,
        obj_rot_ref: Tensor,
        *,
        floor_height: float = 0.0,
        **kwargs: object,
    ) -> None:
        super().__init__(denormalise, object_points, obj_rot_ref, **kwargs)
        self.floor_height = float(floor_height)

    def cost(self, x0: Tensor) -> Tensor:
        lowest = self.points(self.denormalise(x0))[..., 2].min(dim=-1).values  # [B,T]
        return (torch.relu(self.floor_height - lowest) * self.valid(x0)).sum(dim=1)
