"""Ground-truth difference metric class (paper Appendix B.5): MPJPE, Troot, Tobj (cm) and Oobj."""

from __future__ import annotations

from typing import ClassVar

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics._base import SequenceMeanMetric
from mamihoi.metrics._inputs import check_motion_pair, check_values
from mamihoi.metrics.functional.reconstruction import mpjpe, rotation_error, translation_error


class GroundTruthDifference(SequenceMeanMetric):
    """Per-sequence mean errors against the paired ground truth, averaged over sequences. Lower is better.

    Outputs: ``MPJPE_cm`` (root-relative, all 24 joints), ``Troot_cm`` (root joint), ``Tobj_cm`` (object COM),
    ``Oobj`` (``||R_pred R_gt^T - I||_F`` of the object rotation, dimensionless).
    """

    output_names: ClassVar[tuple[str, ...]] = ("MPJPE_cm", "Troot_cm", "Tobj_cm", "Oobj")
    output_units: ClassVar[tuple[float, ...]] = (100.0, 100.0, 100.0, 1.0)
    higher_is_better: ClassVar[bool] = False
    higher_is_better_by_key: ClassVar[dict[str, bool]] = dict.fromkeys(output_names, False)
    body_points: ClassVar[dict[str, str]] = {
        "MPJPE_cm": "24 joints, root-relative",
        "Troot_cm": "root joint 0",
        "Tobj_cm": "object centre of mass",
        "Oobj": "object rotation",
    }

    def update(self, prediction: HOIMotion, target: HOIMotion) -> None:
        """Add a batch of decoded predictions and their ground truth."""
        check_motion_pair(prediction, target)
        fields = ("joints", "object_com", "object_rot")
        check_values(prediction, fields)
        check_values(target, fields, owner="target")
        mask, pred, gt = prediction.mask, prediction, target
        self._accumulate(
            {
                "MPJPE_cm": mpjpe(pred.joints, gt.joints, mask, validate_args=False),
                "Troot_cm": translation_error(pred.joints[:, :, 0], gt.joints[:, :, 0], mask, validate_args=False),
                "Tobj_cm": translation_error(pred.object_com, gt.object_com, mask, validate_args=False),
                "Oobj": rotation_error(pred.object_rot, gt.object_rot, mask, validate_args=False),
            },
            like=pred.joints,
        )
