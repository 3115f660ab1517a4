"""HOIMetrics beyond the shared harness (test_metric_classes.py): the reference protocol's options, rigid-motion
invariance, proxy hand points, objects given to ``update``, nearest-vertex backends, the ground plane of Hfeet."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from mamihoi.body.proxies import hand_proxy_points
from mamihoi.metrics import COLUMNS, HOIMetrics
from mamihoi.metrics._testing import random_motion_pair, transform_scene
from tests.metrics.harness import assert_same
from tests.metrics.harness import values as _values

LENGTHS = [100, 61, 25, 90]


@pytest.fixture(scope="module")
def pair(boxes):
    return random_motion_pair(boxes, LENGTHS, 100, seed=3)


def _assert_same(a: dict[str, float], b: dict[str, float], *, rel: float = 1e-6, abs_: float = 1e-7) -> None:
    assert_same(a, b, rel=rel, abs_=abs_, what="HOIMetrics")


def test_reference_protocol_sets_the_released_options(boxes, pair) -> None:
    a = HOIMetrics.reference_protocol(boxes)
    b = HOIMetrics(boxes, contact_definition="reference", penetration_reduction="reference",
                   released_rotation_bug=True, foot_height_definition="reference", dhand_definition="reference")
    body = pair[0].hand_points.flatten(2, 3)  # some body points: the reference D_hand requires them
    a.update(*pair, body_vertices=body)
    b.update(*pair, body_vertices=body)
    _assert_same(_values(a), _values(b), rel=0, abs_=0)
    assert a.hand_points_source == "contact: joints 22/23 (middle fingers); penetration: smplx"





@pytest.mark.parametrize("floor_height", [None, 0.0])
def test_rotation_about_z_and_horizontal_shift_change_nothing(boxes, pair, floor_height) -> None:
    prediction, target = pair
    plain = HOIMetrics(boxes, floor_height=floor_height)
    plain.update(prediction, target)
    moved = HOIMetrics(boxes, floor_height=floor_height)
    moved.update(transform_scene(prediction, 2.1, (3.0, -1.5)), transform_scene(target, 2.1, (3.0, -1.5)))
    _assert_same(_values(plain), _values(moved), rel=1e-7, abs_=1e-9)


def test_proxy_hand_points_are_used_without_smplx_vertices(boxes, pair) -> None:
    prediction, target = (dataclasses.replace(m, hand_points=None, hand_points_source=None) for m in pair)
    implicit = HOIMetrics(boxes)
    implicit.update(prediction, target)
    assert implicit.hand_points_source == "proxy"
    assert implicit.body_points["CF1"] == "hand points: proxy"
    explicit = HOIMetrics(boxes)
    explicit.update(
        *(dataclasses.replace(m, hand_points=hand_proxy_points(m.joints, m.joint_rot), hand_points_source="proxy")
          for m in (prediction, target))
    )
    _assert_same(_values(implicit), _values(explicit), rel=0, abs_=0)
    assert explicit.hand_points_source == "proxy"


def test_objects_can_be_given_to_update_and_forward_returns_the_batch_value(boxes, pair) -> None:
    prediction, target = pair
    metric = HOIMetrics(prefix="test/")
    batch_value = metric(prediction, target, objects=boxes)
    assert list(batch_value) == [f"test/{k}" for k in COLUMNS]
    metric.update(prediction, target, objects=boxes)  # the same batch twice: the mean does not move
    total = metric.compute()
    for key in total:
        torch.testing.assert_close(total[key], batch_value[key])
    metric.reset()
    assert metric.hand_points_source is None


def test_nearest_vertex_backends_agree(boxes, pair) -> None:
    values = {}
    for backend in ("kdtree", "brute"):
        metric = HOIMetrics(boxes, nearest_backend=backend)
        metric.update(*pair)
        values[backend] = _values(metric)
    _assert_same(values["kdtree"], values["brute"], rel=1e-9, abs_=1e-12)


@pytest.mark.parametrize("definition", ["paper", "reference"])
def test_a_body_lifted_by_10_cm_scores_10_cm_higher_feet(boxes, pair, definition) -> None:
    """Hfeet is measured from the ground plane z = 0 (paper Appendix B.3), in both definitions; FS, measured
    from the floor estimated from the motion itself, does not move."""
    prediction, target = pair
    lift = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)
    lifted = dataclasses.replace(prediction, joints=prediction.joints + lift)
    values = []
    for motion in (prediction, lifted):
        metric = HOIMetrics(boxes, foot_height_definition=definition)["feet"]
        metric.update(motion)
        values.append({k: float(v) for k, v in metric.compute().items()})
    assert values[1]["Hfeet_cm"] - values[0]["Hfeet_cm"] == pytest.approx(10.0, rel=1e-9)
    assert values[1]["FS_cm"] == pytest.approx(values[0]["FS_cm"], rel=1e-9)
