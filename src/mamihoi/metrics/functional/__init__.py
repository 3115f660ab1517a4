"""Pure tensor functions behind the metrics: batched, padded with ``[B, T]`` prefix masks, per-sequence outputs
in metres (the metric classes convert to the paper's units). Return types follow one rule, see
:mod:`mamihoi.metrics.functional._results`: a ``[B]`` tensor, a :class:`MaskedValue` ``(value, valid)`` where a
value can be undefined, or a named tuple (:class:`StartEnd`, :class:`PrecisionRecallF1`)."""

from mamihoi.metrics.functional._results import MaskedValue, PrecisionRecallF1, StartEnd
from mamihoi.metrics.functional.condition import WAYPOINT_FRAMES, object_start_end_error, waypoint_xy_error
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
from mamihoi.metrics.functional.feet import (
    dbscan_lowest_cluster_median,
    estimate_floor_height,
    foot_height,
    foot_sliding,
)
from mamihoi.metrics.functional.geometry import nearest_vertex_distance, world_to_object
from mamihoi.metrics.functional.penetration import hand_penetration
from mamihoi.metrics.functional.reconstruction import mpjpe, rotation_error, translation_error
from mamihoi.metrics.functional.task import hand_distance_on_contact, task_success, transport_frames

__all__ = [
    "MaskedValue",
    "StartEnd",
    "PrecisionRecallF1",
    "WAYPOINT_FRAMES",
    "MIDDLE_FINGER_JOINTS",
    "PAPER_CONTACT_THRESHOLD",
    "REFERENCE_CONTACT_THRESHOLD",
    "object_start_end_error",
    "waypoint_xy_error",
    "estimate_floor_height",
    "dbscan_lowest_cluster_median",
    "foot_sliding",
    "foot_height",
    "world_to_object",
    "nearest_vertex_distance",
    "hand_object_distance",
    "contact_frames",
    "contact_counts",
    "precision_recall_f1",
    "contact_percentage",
    "hand_penetration",
    "hand_distance_on_contact",
    "task_success",
    "transport_frames",
    "mpjpe",
    "translation_error",
    "rotation_error",
]
