"""``HOIMetrics``: every column of the paper's tables from one ``update(prediction, target)`` per batch."""

from __future__ import annotations

from typing import Any

from torch import Tensor
from torchmetrics import MetricCollection

from mamihoi.data.batch import HOIMotion
from mamihoi.metrics._inputs import ContactDefinition, ObjectGeometry
from mamihoi.metrics.condition import ConditionMatching
from mamihoi.metrics.contact import ContactAveraging, HandObjectInteraction
from mamihoi.metrics.feet import FootQuality
from mamihoi.metrics.functional.feet import FLOOR_QUANTILE
from mamihoi.metrics.functional.geometry import NearestBackend
from mamihoi.metrics.functional.penetration import PenetrationReduction
from mamihoi.metrics.penetration import HandPenetration
from mamihoi.metrics.reconstruction import GroundTruthDifference

COLUMNS: tuple[str, ...] = (
    "Ts_cm", "Te_cm", "Txy_cm", "Hfeet_cm", "FS_cm", "Cprec", "Crec", "CF1", "Cpct", "Phand_cm", "Dhand_cm",
    "TSR", "MPJPE_cm", "Troot_cm", "Tobj_cm", "Oobj",
)


class HOIMetrics(MetricCollection):
    """The paper's metric suite as one torchmetrics collection (DDP-synchronised, padding-safe).

    ``update(prediction, target, objects=None)`` takes decoded :class:`~mamihoi.data.batch.HOIMotion` batches
    (same frame, same mask); ``compute()`` returns the columns of :data:`COLUMNS` in that order, in the paper's
    units (cm for positions, heights, sliding and penetration).

    Args:
        objects: object geometry (an ``ObjectLibrary``) used by the contact and penetration metrics; may instead
            be passed to ``update``.
        contact_definition: ``"paper"`` (hand points within 4 mm) or ``"reference"`` (joints 22/23 within 5 cm).
        contact_threshold: override the definition's contact threshold, metres.
        contact_averaging: ``"sequence"`` (default, the reference) or ``"frame"`` (pooled frames).
        nearest_backend: exact nearest-vertex search for contact: ``"auto"`` (k-d tree on the CPU, batched
            matrix multiplies on GPUs), ``"kdtree"`` or ``"brute"``.
        penetration_reduction: ``"paper"`` (sum over hand points per frame) or ``"reference"`` (mean).
        released_rotation_bug: reproduce the released code's ``R (p - c)`` world-to-rest mapping in P_hand.
        floor_height: floor z in metres for Hfeet / FS, or ``None`` to estimate it per sequence.
        floor_quantile: quantile of static toe heights used as the estimated floor.
        waypoint_frames: frames of the xy waypoints (Txy).
        prefix, postfix: added to every output key (e.g. ``prefix="test/"``).
        **metric_kwargs: torchmetrics ``Metric`` options passed to every member (``sync_on_compute``, ...).
    """

    def __init__(
        self,
        objects: ObjectGeometry | None = None,
        *,
        contact_definition: ContactDefinition = "paper",
        contact_threshold: float | None = None,
        contact_averaging: ContactAveraging = "sequence",
        nearest_backend: NearestBackend = "auto",
        penetration_reduction: PenetrationReduction = "paper",
        released_rotation_bug: bool = False,
        floor_height: float | None = None,
        floor_quantile: float = FLOOR_QUANTILE,
        waypoint_frames: tuple[int, ...] = (29, 59, 89),
        prefix: str | None = None,
        postfix: str | None = None,
        **metric_kwargs: Any,
    ) -> None:
        members = {
            "condition": ConditionMatching(waypoint_frames=waypoint_frames, **metric_kwargs),
            "feet": FootQuality(floor_height=floor_height, floor_quantile=floor_quantile, **metric_kwargs),
            "interaction": HandObjectInteraction(
                objects,
                contact_definition=contact_definition,
                contact_threshold=contact_threshold,
                contact_averaging=contact_averaging,
                nearest_backend=nearest_backend,
                **metric_kwargs,
            ),
            "penetration": HandPenetration(
                objects, reduction=penetration_reduction, released_rotation_bug=released_rotation_bug,
                **metric_kwargs,
            ),
            "reconstruction": GroundTruthDifference(**metric_kwargs),
        }
        super().__init__(members, prefix=prefix, postfix=postfix, compute_groups=False)

    @classmethod
    def reference_protocol(cls, objects: ObjectGeometry | None = None, **kwargs: Any) -> HOIMetrics:
        """The released code's protocol, to match published numbers: joint contact (22/23, 5 cm), per-sequence
        averaging, mean penetration over hand points with the released rotation bug, estimated floor."""
        options: dict[str, Any] = {
            "contact_definition": "reference",
            "contact_averaging": "sequence",
            "penetration_reduction": "reference",
            "released_rotation_bug": True,
            "floor_height": None,
        }
        options.update(kwargs)
        return cls(objects, **options)

    def update(self, prediction: HOIMotion, target: HOIMotion, objects: ObjectGeometry | None = None) -> None:
        """Add one decoded batch: predictions, their ground truth, optionally this batch's object geometry."""
        kwargs = {} if objects is None else {"objects": objects}
        super().update(prediction, target, **kwargs)

    def forward(
        self, prediction: HOIMotion, target: HOIMotion, objects: ObjectGeometry | None = None
    ) -> dict[str, Tensor]:
        """Update with one batch and return that batch's values (columns in :data:`COLUMNS` order)."""
        kwargs = {} if objects is None else {"objects": objects}
        return self._in_column_order(super().forward(prediction, target, **kwargs))

    def compute(self) -> dict[str, Tensor]:
        """All columns, in :data:`COLUMNS` order (with prefix / postfix applied)."""
        return self._in_column_order(super().compute())

    def _in_column_order(self, result: dict[str, Tensor]) -> dict[str, Tensor]:
        order = {self._set_name(name): i for i, name in enumerate(COLUMNS)}
        return dict(sorted(result.items(), key=lambda item: order.get(item[0], len(order))))

    @property
    def hand_points_source(self) -> str | None:
        """Which hand points the contact and penetration values used (None before the first update)."""
        contact = self["interaction"].hand_points_source
        penetration = self["penetration"].hand_points_source
        if contact is None and penetration is None:
            return None
        if contact == penetration:
            return contact
        return f"contact: {contact}; penetration: {penetration}"

    @property
    def body_points(self) -> dict[str, str]:
        """For every output key, the body points (joints, hand points, object) it was computed from."""
        points: dict[str, str] = {}
        for _, metric in self.items(keep_base=True):
            points.update(metric.body_points)
        return {self._set_name(k): points[k] for k in COLUMNS if k in points}
