"""Adapters from the library's data types to the functional metrics: motion pairs, hand points, objects.

Object geometry may come from a :class:`mamihoi.data.objects.ObjectLibrary` or anything with the same two
batched methods (:class:`ObjectGeometry`), so the metrics can be fed analytic test objects too.
"""

from __future__ import annotations

from typing import Literal, Protocol, runtime_checkable

import torch
from torch import Tensor

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics.functional._checks import check_finite, check_mask, check_scale
from mamihoi.metrics.functional.contact import MIDDLE_FINGER_JOINTS

ContactDefinition = Literal["paper", "reference"]
JOINT_SOURCE = "joints 22/23 (middle fingers)"


@runtime_checkable
class ObjectGeometry(Protocol):
    """What the interaction metrics need from an object collection (``ObjectLibrary`` satisfies it)."""

    def padded_vertices(self, index: Tensor) -> tuple[Tensor, Tensor]:
        """``index [B]`` -> rest vertices ``[B, V, 3]`` (zero-padded), mask ``[B, V]`` bool."""
        ...

    def sdf(self, points_rest: Tensor, index: Tensor) -> Tensor:
        """Rest-frame points ``[B, N, 3]`` -> signed distance ``[B, N]`` (rest units, negative inside)."""
        ...


def check_motion_pair(prediction: HOIMotion, target: HOIMotion | None) -> None:
    """Both are :class:`HOIMotion` over the same batch: same batch size, frames, mask and objects; the mask is
    a non-empty prefix of every sequence. (Shapes and dtypes were checked when the motions were built.)"""
    if not isinstance(prediction, HOIMotion):
        raise TypeError(f"prediction: expected a HOIMotion, got {type(prediction).__name__}")
    check_mask(prediction.mask, prediction.batch_size, prediction.num_frames, name="prediction.mask")
    if target is None:
        return
    if not isinstance(target, HOIMotion):
        raise TypeError(f"target: expected a HOIMotion, got {type(target).__name__}")
    if prediction.joints.shape[:2] != target.joints.shape[:2]:
        raise ValueError(
            f"prediction and target must cover the same [B, T], got {list(prediction.joints.shape[:2])} and "
            f"{list(target.joints.shape[:2])}"
        )
    if not torch.equal(prediction.mask, target.mask):
        raise ValueError("prediction.mask and target.mask differ: both must mark the same valid frames")
    if not torch.equal(prediction.object_index, target.object_index):
        raise ValueError("prediction.object_index and target.object_index differ: both must use the same objects")


def check_values(motion: HOIMotion, fields: tuple[str, ...], *, owner: str = "prediction") -> None:
    """No NaN / inf on the valid frames of the given fields; positive finite scales if ``object_scale`` is named."""
    for name in fields:
        if name == "object_scale":
            check_scale(f"{owner}.object_scale", motion.object_scale, motion.batch_size)
        else:
            check_finite(f"{owner}.{name}", getattr(motion, name), motion.mask)


def resolve_objects(constructed: ObjectGeometry | None, given: ObjectGeometry | None) -> ObjectGeometry:
    """The object geometry passed to ``update`` or else the one given at construction."""
    objects = given if given is not None else constructed
    if objects is None:
        raise ValueError(
            "objects: this metric needs object geometry; pass an ObjectLibrary at construction "
            "(objects=...) or to update(prediction, target, objects=...)"
        )
    if not isinstance(objects, ObjectGeometry):
        raise TypeError(
            f"objects: expected an ObjectLibrary (or an object with padded_vertices() and sdf()), "
            f"got {type(objects).__name__}"
        )
    return objects


def hand_points(motion: HOIMotion, definition: ContactDefinition = "paper") -> tuple[Tensor, str]:
    """The hand points a definition uses, ``[B, T, 2, P, 3]``, and a description of their source.

    ``"reference"`` uses the middle-finger joints (P = 1). ``"paper"`` uses ``motion.hand_points`` when given
    (SMPL-X vertices or proxies, as ``motion.hand_points_source`` says), else the proxy points computed from
    the joints and rotations by ``mamihoi.body.proxies.hand_proxy_points``.
    """
    if definition == "reference":
        return motion.joints[:, :, list(MIDDLE_FINGER_JOINTS), None, :], JOINT_SOURCE
    if definition != "paper":
        raise ValueError(f"contact_definition: expected 'paper' or 'reference', got {definition!r}")
    if motion.hand_points is not None:
        return motion.hand_points, str(motion.hand_points_source)
    from mamihoi.body.proxies import hand_proxy_points

    return hand_proxy_points(motion.joints, motion.joint_rot), "proxy"


def paired_hand_points(
    prediction: HOIMotion, target: HOIMotion, definition: ContactDefinition
) -> tuple[Tensor, Tensor, str]:
    """Hand points of prediction and target; they must come from the same source."""
    pred_points, pred_source = hand_points(prediction, definition)
    target_points, target_source = hand_points(target, definition)
    if pred_source != target_source:
        raise ValueError(
            f"prediction and target hand points come from different sources ({pred_source!r} vs "
            f"{target_source!r}); give both SMPL-X hand vertices or neither"
        )
    return pred_points, target_points, pred_source


def centred_vertices(objects: ObjectGeometry, index: Tensor, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rest vertices minus their mean, their mask and the mean m, on ``like``'s device and dtype.

    Returns ``(vertices [B, V, 3], mask [B, V], mean [B, 3])``.
    """
    vertices, mask = objects.padded_vertices(index)
    vertices = vertices.to(device=like.device, dtype=like.dtype)
    mask = mask.to(device=like.device)
    if bool((mask.sum(dim=1) == 0).any()):
        raise ValueError("objects: an object in this batch has no vertices")
    weights = mask.to(vertices.dtype)[..., None]
    mean = (vertices * weights).sum(dim=1) / weights.sum(dim=1)
    return vertices - mean[:, None, :], mask, mean


def record_source(current: str | None, new: str) -> str:
    """Keep one body-point source per metric state; mixing sources across updates is an error."""
    if current is not None and current != new:
        raise ValueError(
            f"hand points changed source between updates ({current!r} then {new!r}); reset() the metric or "
            "feed batches of one kind"
        )
    return new
