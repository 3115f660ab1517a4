"""Foot quality metric class (paper Appendix B.3): foot height Hfeet and foot sliding FS, in centimetres."""

from __future__ import annotations

from typing import Any, ClassVar

from mamihoi.data.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import check_motion_pair, check_values
from mamihoi.metrics.functional.feet import FLOOR_QUANTILE, estimate_floor_height, foot_height, foot_sliding


class FootQuality(SequenceMeanMetric):
    """Hfeet and FS of the predicted motion (the target is not used), averaged over sequences.

    - ``FS_cm``: ankles 7/8 (8 cm threshold) and toes 10/11 (4 cm), height-weighted horizontal sliding summed
      over frame pairs below the threshold, divided by the number of frames, mean of the four joints
      (x100: cm per frame; the released code multiplies by 1000 instead, so its FS is 10x ours).
    - ``Hfeet_cm``: mean height of the toes 10/11 above the floor.

    Args:
        floor_height: the floor's z in metres, or ``None`` to estimate it per sequence from static toe heights
            (:func:`~mamihoi.metrics.functional.feet.estimate_floor_height`, as the reference code does).
        floor_quantile: quantile of the static toe heights taken as the floor when estimating.
        **kwargs: torchmetrics ``Metric`` options.
    """

    output_names: ClassVar[tuple[str, ...]] = ("Hfeet_cm", "FS_cm")
    output_units: ClassVar[tuple[float, ...]] = (100.0, 100.0)
    higher_is_better: ClassVar[bool] = False
    higher_is_better_by_key: ClassVar[dict[str, bool]] = dict.fromkeys(output_names, False)
    body_points: ClassVar[dict[str, str]] = {
        "Hfeet_cm": "toe joints 10/11",
        "FS_cm": "ankle joints 7/8 (H = 8 cm), toe joints 10/11 (H = 4 cm)",
    }

    def __init__(
        self, *, floor_height: float | None = None, floor_quantile: float = FLOOR_QUANTILE, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        if not 0.0 <= floor_quantile <= 1.0:
            raise ValueError(f"floor_quantile: expected a value in [0, 1], got {floor_quantile}")
        self.floor_height = floor_height
        self.floor_quantile = floor_quantile

    def update(self, prediction: HOIMotion, target: HOIMotion | None = None) -> None:
        """Add a batch of decoded predictions (``target`` is accepted for a uniform signature and ignored)."""
        check_motion_pair(prediction, target)
        check_values(prediction, ("joints",))
        joints, mask = prediction.joints, prediction.mask
        if self.floor_height is None:
            floor = estimate_floor_height(joints, mask, quantile=self.floor_quantile, validate_args=False)
        else:
            floor = float(self.floor_height)
        self._accumulate(
            {
                "Hfeet_cm": foot_height(joints, mask, floor, validate_args=False),
                "FS_cm": foot_sliding(joints, mask, floor, validate_args=False),
            }
        )
