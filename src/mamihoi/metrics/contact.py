"""Hand-object interaction metric class: contact precision / recall / F1 / C%, D_hand and TSR."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import torch
from torch import Tensor

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import (
    ContactDefinition,
    ObjectGeometry,
    check_motion_pair,
    check_values,
    paired_hand_points,
    record_source,
    resolve_objects,
)
from mamihoi.metrics.functional._checks import check_finite
from mamihoi.metrics.functional.contact import (
    MIDDLE_FINGER_JOINTS,
    PAPER_CONTACT_THRESHOLD,
    REFERENCE_CONTACT_THRESHOLD,
    contact_counts,
    contact_frames,
    contact_percentage,
    hand_object_distance,
    precision_recall_f1,
)
from mamihoi.metrics.functional.geometry import DEFAULT_CHUNK_ELEMENTS, NearestBackend
from mamihoi.metrics.functional.task import (
    FPS,
    HAND_RADIUS,
    TARGET_RADIUS,
    TRANSPORT_SPEED,
    hand_distance_on_contact,
    task_success,
)

ContactAveraging = Literal["sequence", "frame"]
HandDistanceDefinition = Literal["hand", "reference"]
_POOLED = ("tp", "fp", "fn", "pred", "frames")


class HandObjectInteraction(SequenceMeanMetric):
    """Contact quality of the prediction against the ground truth's contact frames, plus D_hand and TSR.

    A frame is a contact frame when a hand point is closer than ``contact_threshold`` to an object vertex
    (distances in the object's rest frame, scaled by s). Predicted contact uses the predicted hands and object
    pose, ground-truth contact the target's, with the same definition.

    Outputs: ``Cprec``, ``Crec``, ``CF1`` (per-sequence precision / recall / F1, each 0 where its denominator
    is 0), ``Cpct`` (fraction of frames with predicted contact), ``Dhand_cm`` (mean closest-hand distance on
    ground-truth contact frames; sequences without any are left out) and ``TSR`` (heuristic task success, see
    :mod:`mamihoi.metrics.functional.task`).

    D_hand has two definitions (``dhand_definition``):

    - ``"hand"`` (default): on the ground-truth contact frames of ``contact_definition``, the distance of the
      closest *hand* point (the contact definition's points) to the object's vertices, per sequence, averaged
      over sequences that have such frames. It measures what its name says: the hands.
    - ``"reference"``: the MaMi-HOI release (DON738110198/MaMi-HOI ``t2m_eval/evaluation_metrics.py``,
      ``compute_metrics``): on the frames where a ground-truth middle-finger joint (22 / 23) is within 5 cm of
      the ground-truth object's vertices, the minimum over *all* predicted body vertices (``body_vertices``
      given to ``update``, e.g. the 10,475 SMPL-X vertices) of the distance to the nearest predicted object
      vertex; averaged over the sequences whose value is > 0 (``train/trainer_control_GAPA_chois.py``). The
      release reports mm; ``Dhand_cm`` x 10 compares with it. ``update`` refuses a batch without
      ``body_vertices``: no other points stand in for the body. The whole-body minimum is the weaker measure:
      any body part touching the object (a belly against a carried box) scores 0 while the hands float. (The
      CHOIS release, lijiaman/chois_release ``evaluation_metrics.py`` ``compute_metrics``, computes its
      ``contact_dist`` from the middle-finger joints 22/23 instead, the closer hand per ground-truth contact
      frame, and does not return it: ``"hand"`` with ``contact_definition="reference"`` is that value.)

    Args:
        objects: object geometry (an ``ObjectLibrary``); may instead be passed to ``update``.
        contact_definition: ``"paper"`` (hand points: SMPL-X vertices when the motion has them, else proxy
            points; 4 mm) or ``"reference"`` (middle-finger joints 22/23; 5 cm).
        contact_threshold: override the definition's threshold, metres.
        contact_averaging: ``"sequence"`` (the reference: scores per sequence, then averaged) or ``"frame"``
            (frames of all sequences pooled before the ratios).
        tsr_target_radius, tsr_hand_radius: TSR thresholds, metres.
        tsr_transport_speed: ground-truth object speed (m/s) above which a frame counts as transport.
        fps: frame rate used with ``tsr_transport_speed``.
        nearest_backend: exact nearest-vertex search: ``"auto"`` (k-d tree on the CPU, batched matrix
            multiplies on GPUs), ``"kdtree"`` or ``"brute"``.
        chunk_elements: pairwise distances held in memory at once (brute force).
        dhand_definition: ``"hand"`` or ``"reference"`` (see above).
        **kwargs: torchmetrics ``Metric`` options.
    """

    output_names: ClassVar[tuple[str, ...]] = ("Cprec", "Crec", "CF1", "Cpct", "Dhand_cm", "TSR")
    output_units: ClassVar[tuple[float, ...]] = (1.0, 1.0, 1.0, 1.0, 100.0, 1.0)
    higher_is_better_by_key: ClassVar[dict[str, bool | None]] = {
        "Cprec": True, "Crec": True, "CF1": True, "Cpct": None, "Dhand_cm": False, "TSR": True,
    }

    def __init__(
        self,
        objects: ObjectGeometry | None = None,
        *,
        contact_definition: ContactDefinition = "paper",
        contact_threshold: float | None = None,
        contact_averaging: ContactAveraging = "sequence",
        tsr_target_radius: float = TARGET_RADIUS,
        tsr_hand_radius: float = HAND_RADIUS,
        tsr_transport_speed: float = TRANSPORT_SPEED,
        fps: float = FPS,
        nearest_backend: NearestBackend = "auto",
        chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
        dhand_definition: HandDistanceDefinition = "hand",
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if dhand_definition not in ("hand", "reference"):
            raise ValueError(f"dhand_definition: expected 'hand' or 'reference', got {dhand_definition!r}")
        self.dhand_definition = dhand_definition
        self.dhand_source: str | None = None
        if contact_definition not in ("paper", "reference"):
            raise ValueError(f"contact_definition: expected 'paper' or 'reference', got {contact_definition!r}")
        if contact_averaging not in ("sequence", "frame"):
            raise ValueError(f"contact_averaging: expected 'sequence' or 'frame', got {contact_averaging!r}")
        default = PAPER_CONTACT_THRESHOLD if contact_definition == "paper" else REFERENCE_CONTACT_THRESHOLD
        self.contact_threshold = float(default if contact_threshold is None else contact_threshold)
        if self.contact_threshold <= 0:
            raise ValueError(f"contact_threshold: expected > 0 metres, got {contact_threshold}")
        self.objects = objects
        self.contact_definition = contact_definition
        self.contact_averaging = contact_averaging
        self.tsr_options = {
            "target_radius": tsr_target_radius, "hand_radius": tsr_hand_radius,
            "transport_speed": tsr_transport_speed, "fps": fps,
        }
        if nearest_backend not in ("auto", "kdtree", "brute"):
            raise ValueError(f"nearest_backend: expected 'auto', 'kdtree' or 'brute', got {nearest_backend!r}")
        self.nearest_backend = nearest_backend
        self.chunk_elements = chunk_elements
        self.hand_points_source: str | None = None
        self.add_state("pooled", torch.zeros(len(_POOLED), dtype=torch.float64), dist_reduce_fx="sum")

    @property
    def body_points(self) -> dict[str, str]:
        """Which body points each output was computed from (after the first update)."""
        points = f"hand points: {self.hand_points_source or 'not yet seen'}"
        dhand = points
        if self.dhand_definition == "reference":
            dhand = f"minimum over {self.dhand_source or 'body points not yet seen'}"
        return {"Cprec": points, "Crec": points, "CF1": points, "Cpct": points, "Dhand_cm": dhand,
                "TSR": f"object centre of mass; {points}"}

    def reset(self) -> None:
        super().reset()
        self.hand_points_source = None
        self.dhand_source = None

    def update(
        self,
        prediction: HOIMotion,
        target: HOIMotion,
        objects: ObjectGeometry | None = None,
        body_vertices: Tensor | None = None,
    ) -> None:
        """Add a batch of decoded predictions and their ground truth.

        Args:
            prediction, target: :class:`HOIMotion` over the same batch (same mask and objects).
            objects: object geometry for this batch, overriding the one given at construction.
            body_vertices: ``[B, T, N, 3]`` the prediction's body vertices, metres (required by
                ``dhand_definition="reference"``, ignored otherwise).
        """
        check_motion_pair(prediction, target)
        if self.dhand_definition == "reference" and body_vertices is None:
            raise ValueError(
                "D_hand with dhand_definition='reference' (as in HOIMetrics.reference_protocol) needs "
                "update(..., body_vertices=[B, T, N, 3]), the prediction's body vertices in metres (e.g. the 10,475 "
                "SMPL-X vertices); without body vertices construct it with dhand_definition='hand'"
            )
        geometry = resolve_objects(self.objects, objects)
        fields = ("joints", "object_com", "object_rot", "object_scale")
        check_values(prediction, fields)
        check_values(target, fields, owner="target")
        pred_points, target_points, source = paired_hand_points(prediction, target, self.contact_definition)
        check_finite("prediction hand points", pred_points, prediction.mask)
        check_finite("target hand points", target_points, prediction.mask)
        self.hand_points_source = record_source(self.hand_points_source, source)
        vertices, vertex_mask = geometry.padded_vertices(prediction.object_index)
        vertex_mask = vertex_mask.to(pred_points.device)
        mask = prediction.mask

        def distances(motion: HOIMotion, points: Tensor, max_distance: float | None) -> Tensor:
            return hand_object_distance(
                points, motion.object_com, motion.object_rot, motion.object_scale, vertices.to(points),
                mask, vertex_mask=vertex_mask, object_index=prediction.object_index, max_distance=max_distance,
                backend=self.nearest_backend, chunk_elements=self.chunk_elements, validate_args=False,
            )

        pred_distance = distances(prediction, pred_points, None)  # exact: D_hand and TSR use the values
        target_distance = distances(target, target_points, self.contact_threshold)  # only "in contact?"
        pred_contact = contact_frames(pred_distance, mask, self.contact_threshold)
        target_contact = contact_frames(target_distance, mask, self.contact_threshold)
        counts = contact_counts(pred_contact, target_contact, mask)
        precision, recall, f1 = precision_recall_f1(counts["tp"], counts["fp"], counts["fn"])
        if self.dhand_definition == "hand":
            dhand = hand_distance_on_contact(pred_distance, target_contact, mask)
        else:
            if self.contact_definition != "reference" or self.contact_threshold != REFERENCE_CONTACT_THRESHOLD:
                fingers = target.joints[:, :, list(MIDDLE_FINGER_JOINTS), None, :]
                finger_distance = distances(target, fingers, REFERENCE_CONTACT_THRESHOLD)
                target_contact = contact_frames(finger_distance, mask, REFERENCE_CONTACT_THRESHOLD)
            body, body_source = self._body_points(prediction, body_vertices)
            self.dhand_source = record_source(self.dhand_source, body_source)
            body_distance = distances(prediction, body[:, :, None], None)  # [B, T, 1]
            dhand = hand_distance_on_contact(body_distance, target_contact, mask, drop_zero=True)
        self._accumulate(
            {
                "Cprec": precision,
                "Crec": recall,
                "CF1": f1,
                "Cpct": contact_percentage(pred_contact, mask),
                "Dhand_cm": dhand,
                "TSR": task_success(
                    prediction.object_com, target.object_com, pred_distance, mask, **self.tsr_options
                ),
            },
            like=prediction.joints,
        )
        self.pooled += torch.stack([counts[k].sum() for k in _POOLED]).to(self.pooled)

    @staticmethod
    def _body_points(prediction: HOIMotion, body_vertices: Tensor) -> tuple[Tensor, str]:
        """The points of the reference D_hand, ``[B, T, N, 3]`` (checked), and their description."""
        if not isinstance(body_vertices, Tensor) or not body_vertices.is_floating_point():
            raise TypeError("body_vertices: expected a floating-point torch.Tensor [B, T, N, 3]")
        want = (prediction.batch_size, prediction.num_frames)
        if body_vertices.dim() != 4 or tuple(body_vertices.shape[:2]) != want or body_vertices.shape[-1] != 3:
            raise ValueError(f"body_vertices: expected shape [{want[0]}, {want[1]}, N, 3], got "
                             f"{list(body_vertices.shape)}")
        check_finite("body_vertices", body_vertices, prediction.mask)
        return body_vertices, "all body vertices (body_vertices)"

    def compute(self) -> dict[str, Tensor]:
        result = super().compute()
        if self.contact_averaging == "frame":
            tp, fp, fn, pred, frames = self.pooled
            precision, recall, f1 = precision_recall_f1(tp, fp, fn)
            pct = pred / frames.clamp(min=1)
            dtype = result["Cprec"].dtype
            result.update(
                Cprec=precision.to(dtype), Crec=recall.to(dtype), CF1=f1.to(dtype), Cpct=pct.to(dtype)
            )
        return result
