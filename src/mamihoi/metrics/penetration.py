"""Hand penetration metric class (paper Appendix B.4, Eq. 7): P_hand in centimetres from object SDF grids."""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import (
    ObjectGeometry,
    centred_vertices,
    check_motion_pair,
    check_values,
    hand_points,
    record_source,
    resolve_objects,
)
from mamihoi.metrics.functional._checks import check_finite, check_scale, zero_padding
from mamihoi.metrics.functional.geometry import world_to_object
from mamihoi.metrics.functional.penetration import PenetrationReduction, hand_penetration


def hand_signed_distance(
    points: Tensor,
    motion: HOIMotion,
    objects: ObjectGeometry,
    *,
    released_rotation_bug: bool = False,
) -> Tensor:
    """Signed distance of world hand points to the motion's objects, metres: ``[B, T, N, 3] -> [B, T, N]``.

    Points go to the mesh frame with ``R^T (p - c) / s + m``, the SDF is queried there and scaled by s. Padded
    frames read 0. ``released_rotation_bug`` reproduces chois_release ``trainer_chois.py``
    (``compute_hand_penetration_metric``): it maps points into the release rest frame of the SDF files
    (``rest_object_geo``, see :mod:`mamihoi.data.sdf_grid`) with ``R_rel (p - c)`` instead of ``R_rel^T (p - c)``,
    where ``R_rel = R R_ref^T`` is the rotation relative to the object's reference pose
    (``objects.reference_rotations``, identity when the objects have none). In the mesh frame that is
    ``R_ref^T R_rel (p - c) / s + m``.
    """
    batch, frames, count, _ = points.shape
    mask = motion.mask
    check_scale("object_scale", motion.object_scale, batch)
    check_finite("hand_points", points, mask)
    _, _, mean = centred_vertices(objects, motion.object_index, points)
    rotation = zero_padding(motion.object_rot, mask)
    references = getattr(objects, "reference_rotations", None)
    if released_rotation_bug and references is not None:
        ref = references[motion.object_index.to(references.device)].to(rotation)[:, None]  # [B, 1, 3, 3]
        rotation = ref.transpose(-1, -2) @ rotation @ ref.transpose(-1, -2)  # so that R' (p - c) = R_ref^T R_rel (p - c)
    rest = world_to_object(
        zero_padding(points, mask),
        zero_padding(motion.object_com, mask),
        rotation,
        motion.object_scale.to(points),
        vertex_mean=mean,
        released_rotation_bug=released_rotation_bug,
    )
    max_len = int(mask.sum(dim=1).max())
    query = rest[:, :max_len].reshape(batch, max_len * count, 3)
    sdf = objects.sdf(query, motion.object_index).to(points).reshape(batch, max_len, count)
    out = points.new_zeros(batch, frames, count)
    out[:, :max_len] = sdf * motion.object_scale.to(points)[:, None, None]
    return torch.where(mask[:, :, None], out, torch.zeros_like(out))


class HandPenetration(SequenceMeanMetric):
    """P_hand: how deep the predicted hand points sit inside the object, averaged over sequences.

    Args:
        objects: object geometry with SDF grids (an ``ObjectLibrary``); may instead be passed to ``update``.
        reduction: ``"paper"`` (Eq. 7: per frame the *sum* over hand points of ``|min(sdf, 0)|``, mean over
            frames) or ``"reference"`` (the released code: mean over all hand points and frames).
        released_rotation_bug: map points to the rest frame with ``R (p - c)`` like the released code (wrong
            for any rotated object; only to match published numbers). Default: the correct ``R^T (p - c)``.
        **kwargs: torchmetrics ``Metric`` options.

    Hand points: ``prediction.hand_points`` when given (SMPL-X hand vertices), else proxy points
    (``mamihoi.body.proxies``); ``hand_points_source`` says which.
    """

    output_names: ClassVar[tuple[str, ...]] = ("Phand_cm",)
    output_units: ClassVar[tuple[float, ...]] = (100.0,)
    higher_is_better: ClassVar[bool] = False
    higher_is_better_by_key: ClassVar[dict[str, bool]] = {"Phand_cm": False}

    def __init__(
        self,
        objects: ObjectGeometry | None = None,
        *,
        reduction: PenetrationReduction = "paper",
        released_rotation_bug: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if reduction not in ("paper", "reference"):
            raise ValueError(f"reduction: expected 'paper' or 'reference', got {reduction!r}")
        self.objects = objects
        self.reduction = reduction
        self.released_rotation_bug = released_rotation_bug
        self.hand_points_source: str | None = None

    @property
    def body_points(self) -> dict[str, str]:
        """Which body points the output was computed from (after the first update)."""
        return {"Phand_cm": f"hand points: {self.hand_points_source or 'not yet seen'}"}

    def reset(self) -> None:
        super().reset()
        self.hand_points_source = None

    def update(
        self, prediction: HOIMotion, target: HOIMotion | None = None, objects: ObjectGeometry | None = None
    ) -> None:
        """Add a batch of decoded predictions (``target`` is accepted for a uniform signature and ignored)."""
        check_motion_pair(prediction, target)
        geometry = resolve_objects(self.objects, objects)
        check_values(prediction, ("object_com", "object_rot"))
        points, source = hand_points(prediction, "paper")
        self.hand_points_source = record_source(self.hand_points_source, source)
        batch, frames = points.shape[:2]
        flat = points.reshape(batch, frames, -1, 3)
        sdf = hand_signed_distance(flat, prediction, geometry, released_rotation_bug=self.released_rotation_bug)
        depth = hand_penetration(sdf, prediction.mask, reduction=self.reduction, validate_args=False)
        self._accumulate({"Phand_cm": depth}, like=prediction.joints)
