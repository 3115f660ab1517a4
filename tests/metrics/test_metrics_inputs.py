"""Bad inputs fail early with messages that name what is wrong."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from mamihoi.metrics._testing import random_motion_pair

from mamihoi.metrics import FootQuality, HandObjectInteraction, HandPenetration, HOIMetrics


@pytest.fixture(scope="module")
def pair(boxes):
    return random_motion_pair(boxes, [30, 20], 30, seed=5, points_per_hand=2)


def test_prediction_and_target_must_match(boxes, pair) -> None:
    prediction, target = pair
    metric = HOIMetrics(boxes)
    with pytest.raises(TypeError, match="prediction: expected a HOIMotion, got dict"):
        metric.update({"joints": prediction.joints}, target)
    shorter = dataclasses.replace(target, mask=target.mask.clone())
    shorter.mask[0, 29] = False
    with pytest.raises(ValueError, match="mask and target.mask differ"):
        metric.update(prediction, shorter)
    other = dataclasses.replace(target, object_index=1 - target.object_index)
    with pytest.raises(ValueError, match="object_index differ"):
        metric.update(prediction, other)


def test_nan_on_a_valid_frame_is_an_error_but_nan_padding_is_not(boxes, pair) -> None:
    prediction, target = pair
    assert torch.isnan(prediction.joints[1, 25]).all()  # padding of sequence 1 is NaN and accepted
    HOIMetrics(boxes).update(prediction, target)
    broken = dataclasses.replace(prediction, joints=prediction.joints.clone())
    broken.joints[1, 4, 7, 2] = float("nan")
    with pytest.raises(ValueError, match="joints: non-finite values on valid frame 4 of sequence 1"):
        FootQuality().update(broken, target)
    broken = dataclasses.replace(prediction, hand_points=prediction.hand_points.clone())
    broken.hand_points[0, 2, 1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="hand_points: non-finite values on valid frame 2 of sequence 0"):
        HandPenetration(boxes).update(broken, target)


def test_masks_must_be_non_empty_prefixes(boxes, pair) -> None:
    prediction, target = pair
    holes = prediction.mask.clone()
    holes[0, 10] = False
    with pytest.raises(ValueError, match="prefix"):
        FootQuality().update(dataclasses.replace(prediction, mask=holes), None)
    empty = prediction.mask.clone()
    empty[1] = False
    with pytest.raises(ValueError, match=r"sequences \[1\] have none"):
        FootQuality().update(dataclasses.replace(prediction, mask=empty), None)


def test_object_geometry_is_required_and_checked(boxes, pair) -> None:
    with pytest.raises(ValueError, match="objects: this metric needs object geometry"):
        HandObjectInteraction().update(*pair)
    with pytest.raises(TypeError, match="objects: expected an ObjectLibrary"):
        HandPenetration(objects="box.obj").update(*pair)  # type: ignore[arg-type]
    scale = dataclasses.replace(pair[0], object_scale=-pair[0].object_scale)
    with pytest.raises(ValueError, match="object_scale: object scales must be finite and > 0"):
        HandPenetration(boxes).update(scale)


def test_hand_point_sources_must_agree(boxes, pair) -> None:
    prediction, target = pair
    proxy_target = dataclasses.replace(target, hand_points=None, hand_points_source=None)
    with pytest.raises(ValueError, match="different sources"):
        HandObjectInteraction(boxes).update(prediction, proxy_target)
    metric = HandPenetration(boxes)
    metric.update(prediction)
    with pytest.raises(ValueError, match="changed source between updates"):
        metric.update(dataclasses.replace(prediction, hand_points=None, hand_points_source=None))


@pytest.mark.parametrize(
    ("factory", "message"),
    [
        (lambda: HOIMetrics(contact_definition="vertices"), "contact_definition"),
        (lambda: HOIMetrics(contact_averaging="batch"), "contact_averaging"),
        (lambda: HOIMetrics(penetration_reduction="max"), "reduction"),
        (lambda: HOIMetrics(contact_threshold=-1.0), "contact_threshold"),
        (lambda: HOIMetrics(floor_quantile=2.0), "floor_quantile"),
    ],
)
def test_bad_options_are_rejected(factory, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        factory()
