"""Condition matching metric class (paper Appendix B.2): Ts, Te, Txy in centimetres."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import check_motion_pair, check_values
from mamihoi.metrics.functional.condition import WAYPOINT_FRAMES, object_start_end_error, waypoint_xy_error


class ConditionMatching(SequenceMeanMetric):
    """Object start / end COM error and mean xy error at the waypoint frames, averaged over sequences.

    Outputs: ``Ts_cm`` (first frame), ``Te_cm`` (last valid frame), ``Txy_cm`` (frames 29/59/89 inside the
    valid length; sequences shorter than 30 frames are left out of it). Lower is better.

    Args:
        waypoint_frames: the frame indices of the xy waypoints.
        **kwargs: torchmetrics ``Metric`` options (``sync_on_compute``, ...).
    """

    output_names: ClassVar[tuple[str, ...]] = ("Ts_cm", "Te_cm", "Txy_cm")
    output_units: ClassVar[tuple[float, ...]] = (100.0, 100.0, 100.0)
    higher_is_better: ClassVar[bool] = False
    higher_is_better_by_key: ClassVar[dict[str, bool]] = dict.fromkeys(output_names, False)
    body_points: ClassVar[dict[str, str]] = dict.fromkeys(output_names, "object centre of mass")

    def __init__(self, *, waypoint_frames: Sequence[int] = WAYPOINT_FRAMES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.waypoint_frames = tuple(int(f) for f in waypoint_frames)

    def update(self, prediction: HOIMotion, target: HOIMotion) -> None:
        """Add a batch of decoded predictions and their ground truth (same frame, same mask)."""
        check_motion_pair(prediction, target)
        check_values(prediction, ("object_com",))
        check_values(target, ("object_com",), owner="target")
        pred, gt, mask = prediction.object_com, target.object_com, prediction.mask
        start, end = object_start_end_error(pred, gt, mask, validate_args=False)
        txy = waypoint_xy_error(pred, gt, mask, frames=self.waypoint_frames, validate_args=False)
        self._accumulate({"Ts_cm": start, "Te_cm": end, "Txy_cm": txy}, like=prediction.joints)
