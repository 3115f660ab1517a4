"""Training objective: x0-prediction L1 on valid frames plus the contact, FK and object-point auxiliary losses.

With x0 the normalised clean motion ``batch["motion"]`` [B,T,220], t ~ U{0..999}, eps ~ N(0, I) and
``x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) eps``, the denoiser predicts ``x0_hat = f(x_t, t, c)``.
Every term is a mean absolute error over the valid frames V = {(b, t): mask[b, t]} only:

- ``simple``     = mean over V x 220 channels of |x0_hat - x0|                        (normalised units)
- ``contact``    = mean over V x 4 of |x0_hat[216:220] - x0[216:220]|                 (labels)
- ``fk``         = sum over the joint groups G (hands 20-23, feet 7, 8, 10, 11) of the mean over V x G x 3 of
  |FK(x0_hat)_j - J_j| (metres): hand mean + foot mean, as the release (DON738110198/MaMi-HOI
  manip/model/transformer_control_GAPA_motion_cond_diffusion.py, ``p_losses``: ``fk_hand_loss + fk_foot_loss``);
  FK(x0_hat): the 22 predicted 6D global rotations -> matrices (Gram-Schmidt) -> local rotations ->
  forward kinematics with the batch's ``rest_offsets``, rooted at the predicted (denormalised) root joint;
  J: the target's denormalised joint positions.
- ``object_points`` = mean over V x P x 3 of |c_hat + R_hat v_p - (c + R v_p)| (metres), v_p the batch's
  ``object_points`` [B,P,3] (object local frame), R_hat = R_rel_hat @ obj_rot_ref with R_rel_hat the raw
  (not orthonormalised) 9 predicted rotation channels, c_hat the denormalised predicted COM.

``total = simple + contact_weight * contact + fk_weight * fk + object_points_weight * object_points``
(defaults 1 / 0.5 / 1 as the release's training script). A term whose weight is 0 is not computed.
The release averages over all T frames of a window with padded frames multiplied by 0; ours over the valid
frames. The two agree on full windows (the release trains on full windows only).
Classifier-free guidance training drops condition groups per sample (see :mod:`mamihoi.diffusion.conditions`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import torch
from torch import Tensor, nn

from mamihoi.body.rotations import rot6d_to_matrix
from mamihoi.body.skeleton import FOOT_JOINTS, HAND_JOINTS, NUM_JOINTS, NUM_ROT_JOINTS
from mamihoi.body.skeleton import forward_kinematics, global_to_local
from mamihoi.format.representation import CONTACTS, FEATURE_DIM, JOINT_POS, JOINT_ROT6D, OBJ_COM, OBJ_ROT
from mamihoi.diffusion._renamed import renamed_keywords
from mamihoi.diffusion.conditions import CONDITION_GROUPS, conditions_from_batch, drop_conditions, sample_dropout
from mamihoi.diffusion.schedule import NUM_TRAIN_TIMESTEPS, add_noise, make_train_scheduler

Denoiser = Callable[[Tensor, Tensor, Mapping[str, Tensor]], Tensor]
#: normalised [B,T,220] -> metric [B,T,220] (``Representation.denormalise``)
Denormalise = Callable[[Tensor], Tensor]
FK_JOINTS: tuple[int, ...] = HAND_JOINTS + FOOT_JOINTS
#: the FK term's joint groups: one mean per group, summed (the release's hand + foot)
FK_JOINT_GROUPS: tuple[tuple[int, ...], ...] = (tuple(HAND_JOINTS), tuple(FOOT_JOINTS))


@dataclass(frozen=True)
class ObjectiveOptions:
    """The loss weights, condition dropout and schedule length of :class:`DiffusionObjective`, declared once
    (``HOIDiffusionModule(objective=...)``, ``model.objective`` in a config).

    Attributes:
        contact_weight: weight of the contact-label L1. 1 as the release's training script; 0 disables it.
        fk_weight: weight of the FK joint L1 (metres). The hand mean + foot mean; 0.5 as the release.
        object_points_weight: weight of the object-point L1 (metres). 1 as the release.
        text_dropout: text dropout probability per training sample. For classifier-free guidance.
        geometry_dropout: the same for the BPS geometry.
        waypoint_dropout: the same for the waypoints. Both ``waypoints`` and ``waypoint_mask``.
        num_train_timesteps: diffusion steps T of the cosine schedule.
    """

    contact_weight: float = 1.0
    fk_weight: float = 0.5
    object_points_weight: float = 1.0
    text_dropout: float = 0.0
    geometry_dropout: float = 0.0
    waypoint_dropout: float = 0.0
    num_train_timesteps: int = NUM_TRAIN_TIMESTEPS

    def __post_init__(self) -> None:
        for name in ("contact_weight", "fk_weight", "object_points_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("text_dropout", "geometry_dropout", "waypoint_dropout"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.num_train_timesteps < 1:
            raise ValueError(f"num_train_timesteps must be >= 1, got {self.num_train_timesteps}")


@dataclass
class DiffusionLoss:
    """Result of :class:`DiffusionObjective`.

    Attributes:
        total: scalar weighted total (what to backpropagate).
        terms: named unweighted terms (``simple`` always; ``contact``, ``fk``, ``object_points`` when their
            weight is non-zero), each a scalar.
        x0_hat: ``[B, T, 220]`` the denoiser's prediction. timesteps: ``[B]`` the diffusion steps used.
    """

    total: Tensor
    terms: dict[str, Tensor] = field(default_factory=dict)
    x0_hat: Tensor | None = None
    timesteps: Tensor | None = None


def valid_frames(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Indices (batch, frame) of the valid frames of ``mask`` [B, T] bool, each [N]."""
    b, t = torch.nonzero(mask, as_tuple=True)
    return b, t


def simple_l1(x0_hat: Tensor, x0: Tensor, mask: Tensor) -> Tensor:
    """Mean |x0_hat - x0| over valid frames and all channels. ``x0_hat``, ``x0``: [B,T,D]; ``mask``: [B,T]."""
    return (x0_hat[mask] - x0[mask]).abs().mean()


def contact_l1(x0_hat: Tensor, x0: Tensor, mask: Tensor) -> Tensor:
    """Mean |.| over valid frames of the 4 contact channels (216:220)."""
    return (x0_hat[mask][:, CONTACTS] - x0[mask][:, CONTACTS]).abs().mean()


def fk_joints(x_metric: Tensor, rest_offsets: Tensor) -> Tensor:
    """Joint positions by forward kinematics from a denormalised frame's 6D rotations and root position.

    Args:
        x_metric: ``[N, 220]`` denormalised frames. rest_offsets: ``[N, 24, 3]`` metres.

    Returns:
        ``[N, 24, 3]`` joints, metres; rooted at the frame's own root joint position (channels 12:15).
    """
    n = x_metric.shape[0]
    global_rot = rot6d_to_matrix(x_metric[:, JOINT_ROT6D].reshape(n, NUM_ROT_JOINTS, 6))
    root = x_metric[:, JOINT_POS].reshape(n, NUM_JOINTS, 3)[:, 0]
    return forward_kinematics(global_to_local(global_rot), rest_offsets, root)[1]


def fk_l1(
    x0_hat_metric: Tensor,
    x0_metric: Tensor,
    rest_offsets: Tensor,
    mask: Tensor,
    *,
    joints: Sequence[int] | None = None,
    groups: Sequence[Sequence[int]] = FK_JOINT_GROUPS,
) -> Tensor:
    """FK joint L1 in metres over valid frames: the sum over ``groups`` of each group's mean (module docstring).

    ``x0_hat_metric``, ``x0_metric``: [B,T,220] denormalised; ``rest_offsets``: [B,24,3]; ``mask``: [B,T].
    ``joints`` (one group, its mean) replaces ``groups`` when given.
    """
    b, _ = valid_frames(mask)
    pred = fk_joints(x0_hat_metric[mask], rest_offsets[b])
    target = x0_metric[mask][:, JOINT_POS].reshape(-1, NUM_JOINTS, 3)
    error = (pred - target).abs()  # [N, 24, 3]
    chosen = [list(joints)] if joints is not None else [list(group) for group in groups]
    return torch.stack([error[:, index].mean() for index in chosen]).sum()


def object_points_world(x_metric: Tensor, object_points: Tensor, obj_rot_ref: Tensor) -> Tensor:
    """Object surface points moved by a frame's object pose: ``c + (R_rel @ R_ref) v``.

    Args:
        x_metric: ``[N, 220]`` denormalised frames. object_points: ``[N, P, 3]`` local frame, metres.
        obj_rot_ref: ``[N, 3, 3]`` reference rotation (rest -> canonical) of each frame's window.

    Returns:
        ``[N, P, 3]`` canonical-frame points, metres.
    """
    rot = x_metric[:, OBJ_ROT].reshape(-1, 3, 3) @ obj_rot_ref
    return torch.einsum("nij,npj->npi", rot, object_points) + x_metric[:, None, OBJ_COM]


def object_points_l1(
    x0_hat_metric: Tensor, x0_metric: Tensor, object_points: Tensor, obj_rot_ref: Tensor, mask: Tensor
) -> Tensor:
    """Object-point L1 in metres over valid frames. ``object_points``: [B,P,3]; ``obj_rot_ref``: [B,3,3]."""
    b, _ = valid_frames(mask)
    pred = object_points_world(x0_hat_metric[mask], object_points[b], obj_rot_ref[b])
    target = object_points_world(x0_metric[mask], object_points[b], obj_rot_ref[b])
    return (pred - target).abs().mean()


def _require(batch: Mapping[str, object], key: str, shape: tuple[int | None, ...], why: str) -> Tensor:
    if key not in batch:
        raise KeyError(f"batch[{key!r}] is required ({why}); the batch has {sorted(batch)}")
    value = batch[key]
    if not isinstance(value, Tensor):
        raise TypeError(f"batch[{key!r}] must be a tensor, got {type(value).__name__}")
    if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
        want = "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"batch[{key!r}] must have shape {want}, got {list(value.shape)}")
    return value


class DiffusionObjective(nn.Module):
    """The training loss of the denoiser (see the module docstring for the formulas).

    Args (defaults: :class:`ObjectiveOptions`'s; :meth:`from_options` builds it from one):
        num_train_timesteps: diffusion steps T of the cosine schedule.
        contact_weight: weight of the contact-label L1 (0 disables it).
        fk_weight: weight of the FK term, hand mean + foot mean of the joint L1 in metres (0 disables it).
        object_points_weight: weight of the object-point L1 in metres (0 disables it).
        fk_joint_indices: one joint group for the FK term, replacing ``fk_joint_groups``.
        fk_joint_groups: the FK term's groups, one mean each, summed (default hands 20-23, feet 7, 8, 10, 11).
        text_dropout: per-sample probability of dropping the text condition (classifier-free guidance).
        geometry_dropout: per-sample probability of dropping the BPS geometry.
        waypoint_dropout: per-sample probability of dropping the waypoints (``waypoints`` and ``waypoint_mask``).
    """

    def __init__(
        self,
        *,
        num_train_timesteps: int = ObjectiveOptions.num_train_timesteps,
        contact_weight: float = ObjectiveOptions.contact_weight,
        fk_weight: float = ObjectiveOptions.fk_weight,
        object_points_weight: float = ObjectiveOptions.object_points_weight,
        fk_joint_indices: Sequence[int] | None = None,
        fk_joint_groups: Sequence[Sequence[int]] = FK_JOINT_GROUPS,
        text_dropout: float = ObjectiveOptions.text_dropout,
        geometry_dropout: float = ObjectiveOptions.geometry_dropout,
        waypoint_dropout: float = ObjectiveOptions.waypoint_dropout,
    ) -> None:
        super().__init__()
        self.options = ObjectiveOptions(  # checks the ranges
            contact_weight=float(contact_weight), fk_weight=float(fk_weight),
            object_points_weight=float(object_points_weight), text_dropout=float(text_dropout),
            geometry_dropout=float(geometry_dropout), waypoint_dropout=float(waypoint_dropout),
            num_train_timesteps=int(num_train_timesteps))
        groups = [fk_joint_indices] if fk_joint_indices is not None else list(fk_joint_groups)
        for group in groups:
            if not group or any(not 0 <= j < NUM_JOINTS for j in group):
                raise ValueError(f"FK joint groups must be non-empty lists of joints in [0, 24), got {groups}")
        if not groups:
            raise ValueError("fk_joint_groups must hold at least one group")
        self.num_train_timesteps = self.options.num_train_timesteps
        self.scheduler = make_train_scheduler(self.num_train_timesteps)
        self.contact_weight = self.options.contact_weight
        self.fk_weight = self.options.fk_weight
        self.object_points_weight = self.options.object_points_weight
        self.fk_joint_groups = tuple(tuple(int(j) for j in group) for group in groups)
        self.fk_joint_indices = tuple(j for group in self.fk_joint_groups for j in group)
        self.dropout = {"text": self.options.text_dropout, "geometry": self.options.geometry_dropout,
                        "waypoints": self.options.waypoint_dropout}

    @classmethod
    def from_options(cls, options: ObjectiveOptions, **kwargs: object) -> DiffusionObjective:
        """The objective of ``options`` (``kwargs``: the FK joint groups, which no option group holds)."""
        return cls(**asdict(options), **kwargs)

    @property
    def cfg_groups(self) -> tuple[str, ...]:
        """Condition groups trained with non-zero dropout: what the unconditional branch drops at sampling."""
        return tuple(g for g in CONDITION_GROUPS if self.dropout[g] > 0)

    @property
    def needs_denormalise(self) -> bool:
        """Whether a term decodes to metres (FK or object points), so ``denormalise=`` is required."""
        return self.fk_weight > 0 or self.object_points_weight > 0

    @property
    def needs_denormalize(self) -> bool:
        """The earlier (US) name of :attr:`needs_denormalise` (``DeprecationWarning``)."""
        warnings.warn("DiffusionObjective.needs_denormalize is deprecated, use needs_denormalise",
                      DeprecationWarning, stacklevel=2)
        return self.needs_denormalise

    @renamed_keywords("DiffusionObjective", denormalize="denormalise")
    def forward(
        self,
        model: Denoiser,
        batch: Mapping[str, object],
        *,
        denormalise: Denormalise | None = None,
        timesteps: Tensor | None = None,
        noise: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> DiffusionLoss:
        """Loss of ``model`` on ``batch``.

        Args:
            model: the denoiser, ``model(x_t, timesteps, conditions) -> x0_hat``.
            batch: an ``HOIBatch`` (``motion``, ``mask`` and the conditions; ``rest_offsets`` for the FK term,
                ``object_points`` and ``obj_rot_ref`` for the object-point term).
            denormalise: normalised [B,T,220] -> metric [B,T,220] (``Representation.denormalise``); required
                when the FK or object-point weight is non-zero (``denormalize=``: its earlier name, deprecated).
            timesteps: ``[B]`` long; drawn uniformly from [0, T) when None.
            noise: ``[B, T, 220]``; standard normal when None.
            generator: random source for timesteps, noise and condition dropout.
        """
        x0 = _require(batch, "motion", (None, None, FEATURE_DIM), "the clean sample")
        bsz, frames, _ = x0.shape
        mask = _require(batch, "mask", (bsz, frames), "valid frames")
        if mask.dtype != torch.bool:
            raise TypeError(f"batch['mask'] must be bool, got {mask.dtype}")
        if not bool(mask.any()):
            raise ValueError("batch['mask'] has no valid frame: the loss is undefined")
        gen_device = generator.device if generator is not None else x0.device
        if timesteps is None:
            timesteps = torch.randint(0, self.num_train_timesteps, (bsz,), generator=generator, device=gen_device)
        elif (timesteps.shape != (bsz,) or timesteps.is_floating_point()
              or int(timesteps.min()) < 0 or int(timesteps.max()) >= self.num_train_timesteps):
            raise ValueError(
                f"timesteps must be an integer [B={bsz}] tensor in [0, {self.num_train_timesteps}), got {timesteps}"
            )
        timesteps = timesteps.to(device=x0.device, dtype=torch.long)
        if noise is None:
            noise = torch.randn(x0.shape, generator=generator, device=gen_device, dtype=x0.dtype).to(x0.device)
        x_t = add_noise(self.scheduler, x0, noise, timesteps)

        conditions = conditions_from_batch(batch)
        dropped = sample_dropout(bsz, self.dropout, device=x0.device, generator=generator)
        if dropped:
            conditions = drop_conditions(conditions, dropped)
        x0_hat = model(x_t, timesteps, conditions)
        if x0_hat.shape != x0.shape:
            raise ValueError(f"model output must have shape {list(x0.shape)}, got {list(x0_hat.shape)}")

        terms = {"simple": simple_l1(x0_hat, x0, mask)}
        total = terms["simple"]
        if self.contact_weight > 0:
            terms["contact"] = contact_l1(x0_hat, x0, mask)
            total = total + self.contact_weight * terms["contact"]
        if self.needs_denormalise:
            if denormalise is None:
                raise ValueError("denormalise= is required when fk_weight or object_points_weight is non-zero: "
                                 "pass Representation.denormalise")
            pred_metric, target_metric = denormalise(x0_hat), denormalise(x0)
            if self.fk_weight > 0:
                rest = _require(batch, "rest_offsets", (bsz, NUM_JOINTS, 3), "the FK loss")
                terms["fk"] = fk_l1(pred_metric, target_metric, rest, mask, groups=self.fk_joint_groups)
                total = total + self.fk_weight * terms["fk"]
            if self.object_points_weight > 0:
                points = _require(batch, "object_points", (bsz, None, 3), "the object-point loss")
                rot_ref = _require(batch, "obj_rot_ref", (bsz, 3, 3), "the object-point loss")
                terms["object_points"] = object_points_l1(pred_metric, target_metric, points, rot_ref, mask)
                total = total + self.object_points_weight * terms["object_points"]
        return DiffusionLoss(total=total, terms=terms, x0_hat=x0_hat, timesteps=timesteps)
