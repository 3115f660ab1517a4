"""Foot quality metric class (paper Appendix B.3): foot height Hfeet and foot sliding FS, in centimetres."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import check_motion_pair, check_values
from mamihoi.metrics.functional.feet import estimate_floor_height, foot_height, foot_sliding

FootHeightDefinition = Literal["paper", "reference"]


class FootQuality(SequenceMeanMetric):
    """Hfeet and FS of the predicted motion (the target is not used), averaged over sequences.

    - ``FS_cm``: ankles 7/8 (8 cm threshold) and toes 10/11 (4 cm), height-weighted horizontal sliding summed
      over frame pairs below the threshold, divided by the number of frames, mean of the four joints
      (x100: cm per frame; the released code multiplies by 1000 instead, so its FS is 10x ours). Heights are
      measured from the floor: ``floor_height`` when given, else the floor estimated per sequence from static
      toe heights (:func:`~mamihoi.metrics.functional.feet.estimate_floor_height`: the released code's DBSCAN).
    - ``Hfeet_cm``, measured from the ground plane (``floor_height`` when given, else z = 0, the world floor):
      ``"paper"`` (default; Appendix B.3, "average height of the feet relative to the ground plane"): mean
      height of the toes 10/11 over the valid frames; ``"reference"``: the released code's only foot-height
      number, the estimated floor itself (the median height of the lowest cluster of static toe heights,
      reported as "floor height" and averaged over sequences). Both rise by 10 cm when the body floats 10 cm up.

    Args:
        floor_height: the floor's z in metres when known, or ``None`` (default): FS from the per-sequence
            estimated floor, Hfeet from z = 0.
        floor_quantile: ``None`` (default, the DBSCAN estimate) or a quantile of the static toe heights to use
            as the estimated floor instead (a simpler robust estimate; not the released code's).
        foot_height_definition: ``"paper"`` or ``"reference"`` (see above).
        **kwargs: torchmetrics ``Metric`` options.
    """

    output_names: ClassVar[tuple[str, ...]] = ("Hfeet_cm", "FS_cm")
    output_units: ClassVar[tuple[float, ...]] = (100.0, 100.0)
    higher_is_better: ClassVar[bool] = False
    higher_is_better_by_key: ClassVar[dict[str, bool]] = dict.fromkeys(output_names, False)

    def __init__(
        self,
        *,
        floor_height: float | None = None,
        floor_quantile: float | None = None,
        foot_height_definition: FootHeightDefinition = "paper",
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if floor_quantile is not None and not 0.0 <= floor_quantile <= 1.0:
            raise ValueError(f"floor_quantile: expected None or a value in [0, 1], got {floor_quantile}")
        if foot_height_definition not in ("paper", "reference"):
            raise ValueError(
                f"foot_height_definition: expected 'paper' or 'reference', got {foot_height_definition!r}"
            )
        self.floor_height = floor_height
        self.floor_quantile = floor_quantile
        self.foot_height_definition = foot_height_definition

    @property
    def body_points(self) -> dict[str, str]:
        """Which joints each output was computed from."""
        hfeet = "toe joints 10/11" if self.foot_height_definition == "paper" else "static toe joints 10/11 (floor)"
        return {"Hfeet_cm": hfeet, "FS_cm": "ankle joints 7/8 (H = 8 cm), toe joints 10/11 (H = 4 cm)"}

    def update(self, prediction: HOIMotion, target: HOIMotion | None = None) -> None:
        """Add a batch of decoded predictions (``target`` is accepted for a uniform signature and ignored)."""
        check_motion_pair(prediction, target)
        check_values(prediction, ("joints",))
        joints, mask = prediction.joints, prediction.mask
        ground = 0.0 if self.floor_height is None else float(self.floor_height)
        estimated = None
        if self.floor_height is None or self.foot_height_definition == "reference":
            estimated = estimate_floor_height(joints, mask, quantile=self.floor_quantile, validate_args=False)
        floor = estimated if self.floor_height is None else ground
        if self.foot_height_definition == "reference":
            hfeet = estimated - ground
        else:
            hfeet = foot_height(joints, mask, ground, validate_args=False)
        self._accumulate(
            {"Hfeet_cm": hfeet, "FS_cm": foot_sliding(joints, mask, floor, validate_args=False)}, like=joints
        )
