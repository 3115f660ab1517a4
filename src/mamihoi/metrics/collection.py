"""``HOIMetrics``: every column of the paper's tables from one ``update(prediction, target)`` per batch."""

from __future__ import annotations

from typing import Any

from torch import Tensor
from torchmetrics import MetricCollection

from mamihoi.format.batch import HOIMotion
from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.metrics._inputs import ContactDefinition, ObjectGeometry
from mamihoi.metrics.condition import ConditionMatching
from mamihoi.metrics.contact import ContactAveraging, HandDistanceDefinition, HandObjectInteraction
from mamihoi.metrics.feet import FootHeightDefinition, FootQuality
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

    ``update(prediction, target, objects=None, body_vertices=None)`` takes decoded
    :class:`~mamihoi.format.batch.HOIMotion` batches (same frame, same mask) and the prediction's body vertices
    ``[B, T, N, 3]`` (required by ``dhand_definition="reference"``, ignored otherwise); ``compute()`` returns the
    columns of :data:`COLUMNS` in that order, in the paper's units (cm for positions, heights, sliding and
    penetration), in the dtype of the prediction's joints.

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
        floor_height: the floor's z in metres when known (FS and Hfeet measured from it), or ``None``: FS from
            the floor estimated per sequence (the released code's DBSCAN over static toe heights), Hfeet from
            the ground plane z = 0.
        floor_quantile: ``None`` (the DBSCAN floor) or a quantile of the static toe heights as the floor.
        foot_height_definition: ``"paper"`` (mean toe height above the ground plane) or ``"reference"`` (the
            released code's estimated floor height), see :class:`FootQuality`.
        dhand_definition: ``"hand"`` (closest hand point) or ``"reference"`` (the MaMi-HOI release's minimum
            over all body vertices, sequences with a value > 0; ``update`` then needs ``body_vertices``), see
            :class:`HandObjectInteraction`.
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
        floor_quantile: float | None = None,
        foot_height_definition: FootHeightDefinition = "paper",
        dhand_definition: HandDistanceDefinition = "hand",
        waypoint_frames: tuple[int, ...] = WAYPOINT_FRAMES,
        prefix: str | None = None,
        postfix: str | None = None,
        **metric_kwargs: Any,
    ) -> None:
        members = {
            "condition": ConditionMatching(waypoint_frames=waypoint_frames, **metric_kwargs),
            "feet": FootQuality(
                floor_height=floor_height, floor_quantile=floor_quantile,
                foot_height_definition=foot_height_definition, **metric_kwargs,
            ),
            "interaction": HandObjectInteraction(
                objects,
                contact_definition=contact_definition,
                contact_threshold=contact_threshold,
                contact_averaging=contact_averaging,
                nearest_backend=nearest_backend,
                dhand_definition=dhand_definition,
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
        averaging, mean penetration over hand points with the released rotation bug, estimated (DBSCAN) floor,
        Hfeet as that floor's height, D_hand as the minimum over all body vertices.

        ``update`` needs ``body_vertices`` ``[B, T, N, 3]`` (the prediction's body vertices, metres) and raises a
        ``ValueError`` without them: the release measures D_hand on the whole body, and no other points stand in
        for it. Without body vertices, ask for the hand definition explicitly,
        ``reference_protocol(objects, dhand_definition="hand")`` (the closer middle-finger joint, as the CHOIS
        release computes it); ``kwargs`` override any option."""
        options: dict[str, Any] = {
            "contact_definition": "reference",
            "contact_averaging": "sequence",
            "penetration_reduction": "reference",
            "released_rotation_bug": True,
            "floor_height": None,
            "floor_quantile": None,
            "foot_height_definition": "reference",
            "dhand_definition": "reference",
        }
        options.update(kwargs)
        return cls(objects, **options)

    def update(
        self,
        prediction: HOIMotion,
        target: HOIMotion,
        objects: ObjectGeometry | None = None,
        body_vertices: Tensor | None = None,
    ) -> None:
        """Add one decoded batch: predictions, their ground truth, optionally this batch's object geometry, and
        the prediction's body vertices ``[B, T, N, 3]`` (required by ``dhand_definition="reference"``)."""
        super().update(prediction, target, **_optional(objects=objects, body_vertices=body_vertices))

    def forward(
        self,
        prediction: HOIMotion,
        target: HOIMotion,
        objects: ObjectGeometry | None = None,
        body_vertices: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Update with one batch and return that batch's values (columns in :data:`COLUMNS` order)."""
        kwargs = _optional(objects=objects, body_vertices=body_vertices)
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


def _optional(**kwargs: Any) -> dict[str, Any]:
    """The keyword arguments that are not None (members whose ``update`` lacks one never receive it)."""
    return {k: v for k, v in kwargs.items() if v is not None}
