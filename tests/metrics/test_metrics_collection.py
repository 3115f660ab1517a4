"""HOIMetrics against the slow per-frame reference, and its invariances (batching, padding, rigid motions)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from mamihoi.metrics._testing import pad, random_motion_pair, reference_metrics, select, transform_scene

from mamihoi.body.proxies import hand_proxy_points
from mamihoi.metrics import COLUMNS, HOIMetrics
from mamihoi.metrics.functional import estimate_floor_height

LENGTHS = [100, 61, 25, 90]


@pytest.fixture(scope="module")
def pair(boxes):
    return random_motion_pair(boxes, LENGTHS, 100, seed=3)


def _values(metric: HOIMetrics) -> dict[str, float]:
    return {k: float(v) for k, v in metric.compute().items()}


def _assert_same(a: dict[str, float], b: dict[str, float], *, rel: float = 1e-6, abs_: float = 1e-7) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=rel, abs=abs_), key


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"contact_definition": "reference", "penetration_reduction": "reference", "released_rotation_bug": True},
        {"floor_height": 0.01},
        {"foot_height_definition": "reference"},
        {"floor_quantile": 0.1},
    ],
    ids=["paper", "released", "given-floor", "released-foot-height", "quantile-floor"],
)
def test_matches_the_slow_per_frame_reference(boxes, pair, options) -> None:
    """Every column against per-frame loops on posed vertices. The "released" options re-derive the released
    P_hand (DON738110198/MaMi-HOI ``train/trainer_control_GAPA_chois.py``, ``compute_hand_penetration_metric``:
    world points mapped with ``R (p - c)``, mean of ``|min(sdf, 0)|`` over all hand points and frames) and the
    released contact (joints 22 / 23 within 5 cm, ``t2m_eval/evaluation_metrics.py``, ``compute_metrics``)."""
    prediction, target = pair
    metric = HOIMetrics(boxes, **options)
    metric.update(prediction, target)
    got = _values(metric)
    assert list(got) == list(COLUMNS)
    expected = reference_metrics(prediction, target, boxes, **options)
    _assert_same(got, {k: expected[k] for k in COLUMNS})
    for key in ("Cprec", "Crec", "TSR"):  # the data is not trivial
        assert 0.0 < got[key] < 1.0, key
    assert got["Phand_cm"] > 0.0 and got["FS_cm"] > 0.0 and got["Dhand_cm"] > 0.0
    # the predictions have static toe phases: every estimated floor is a real DBSCAN estimate, not the 0 fallback
    floors = estimate_floor_height(prediction.joints, prediction.mask)
    assert bool((floors != 0).all()) and len(set(floors.tolist())) == len(LENGTHS)


def test_reference_protocol_sets_the_released_options(boxes, pair) -> None:
    a = HOIMetrics.reference_protocol(boxes)
    b = HOIMetrics(boxes, contact_definition="reference", penetration_reduction="reference",
                   released_rotation_bug=True, foot_height_definition="reference", dhand_definition="reference")
    a.update(*pair)
    b.update(*pair)
    _assert_same(_values(a), _values(b), rel=0, abs_=0)
    assert a.hand_points_source == "contact: joints 22/23 (middle fingers); penetration: smplx"


def test_frame_pooled_contact(boxes, pair) -> None:
    prediction, target = pair
    pooled = HOIMetrics(boxes, contact_averaging="frame")
    pooled.update(prediction, target)
    got = _values(pooled)
    # pooling frames = weighting the per-sequence counts; recompute from one-sequence metrics
    tp = fp = fn = pred = frames = 0
    for b in range(len(LENGTHS)):
        single = HOIMetrics(boxes)["interaction"]
        single.update(select(prediction, [b]), select(target, [b]))
        p, r = float(single.compute()["Cprec"]), float(single.compute()["Crec"])
        s_tp, s_fp, s_fn, s_pred, s_frames = single.pooled.tolist()
        assert p == pytest.approx(s_tp / (s_tp + s_fp) if s_tp + s_fp else 0.0)
        assert r == pytest.approx(s_tp / (s_tp + s_fn) if s_tp + s_fn else 0.0)
        tp, fp, fn, pred, frames = tp + s_tp, fp + s_fp, fn + s_fn, pred + s_pred, frames + s_frames
    precision, recall = tp / (tp + fp), tp / (tp + fn)
    assert got["Cprec"] == pytest.approx(precision) and got["Crec"] == pytest.approx(recall)
    assert got["CF1"] == pytest.approx(2 * precision * recall / (precision + recall))
    assert got["Cpct"] == pytest.approx(pred / frames) and frames == sum(LENGTHS)


def test_batch_splits_and_update_order_do_not_change_values(boxes, pair) -> None:
    prediction, target = pair
    whole = HOIMetrics(boxes)
    whole.update(prediction, target)
    split = HOIMetrics(boxes)
    for rows in ([3], [0, 2], [1]):
        split.update(select(prediction, rows), select(target, rows))
    _assert_same(_values(whole), _values(split), rel=1e-9, abs_=1e-12)


def test_extra_padding_changes_nothing(boxes, pair) -> None:
    prediction, target = pair
    plain = HOIMetrics(boxes)
    plain.update(prediction, target)
    padded = HOIMetrics(boxes)
    padded.update(pad(prediction, 17, 1e3), pad(target, 17, -7.0))
    _assert_same(_values(plain), _values(padded), rel=1e-9, abs_=1e-12)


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


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_values_keep_the_input_dtype(boxes, pair, dtype) -> None:
    prediction, target = (
        dataclasses.replace(m, **{f: getattr(m, f).to(dtype) for f in ("joints", "joint_rot", "object_com",
                                                                        "object_rot", "object_scale", "hand_points")})
        for m in pair
    )
    metric = HOIMetrics(boxes)
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert all(v.dtype == torch.get_default_dtype() for v in metric.compute().values())  # before any update
    metric.update(prediction, target)
    assert {v.dtype for v in metric.compute().values()} == {dtype}
    assert {v.dtype for v in HOIMetrics(boxes, contact_averaging="frame")(prediction, target).values()} == {dtype}
