"""Every motion metric class through the shared harness (tests/metrics/harness.py): reference, functional form,
batch split, padding, dtypes, reset, forward, and 2-process DDP (these cases and the perceptual ones of
tests/metrics/perceptual_cases.py in one spawn).

References: :func:`mamihoi.metrics._testing.reference_metrics` (per-frame loops over posed object vertices,
numpy / scipy, no library code). Its "released" options re-derive DON738110198/MaMi-HOI
``train/trainer_control_GAPA_chois.py``, ``compute_hand_penetration_metric`` (world points mapped with
``R (p - c)``, mean of ``|min(sdf, 0)|`` over all hand points and frames) and the released contact (joints
22 / 23 within 5 cm, ``t2m_eval/evaluation_metrics.py``, ``compute_metrics``). Functional forms: the same values
composed from :mod:`mamihoi.metrics.functional` and :func:`mamihoi.metrics.hand_signed_distance`.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from mamihoi.format.batch import HOIMotion
from mamihoi.data.objects import ObjectLibrary
from mamihoi.metrics import (
    COLUMNS,
    ConditionMatching,
    FootQuality,
    GroundTruthDifference,
    HandObjectInteraction,
    HandPenetration,
    HOIMetrics,
    hand_signed_distance,
)
from mamihoi.metrics import functional as F
from mamihoi.metrics._testing import box_library, random_motion_pair, reference_metrics
from tests.metrics import harness, perceptual_cases
from tests.metrics.harness import MetricCase

LENGTHS = [100, 61, 25, 90]
CHUNKS = ([3], [0, 2], [1])  # uneven, out of order
DDP_ROWS = ([0, 1, 2], [3])  # uneven on purpose


def _mean(value, unit: float = 1.0) -> float:
    """The mean over sequences of a ``[B]`` value or over the valid ones of a ``MaskedValue``, times ``unit``."""
    if isinstance(value, F.MaskedValue):
        return unit * float(value.value[value.valid].double().mean()) if value.valid.any() else 0.0
    return unit * float(value.double().mean())


def condition_functional(p: HOIMotion, t: HOIMotion, _objects) -> dict[str, float]:
    start, end = F.object_start_end_error(p.object_com, t.object_com, p.mask)
    txy = F.waypoint_xy_error(p.object_com, t.object_com, p.mask)
    return {"Ts_cm": _mean(start, 100), "Te_cm": _mean(end, 100), "Txy_cm": _mean(txy, 100)}


def feet_functional(p: HOIMotion, _t, _objects, floor_height=None, floor_quantile=None,
                    foot_height_definition="paper") -> dict[str, float]:
    estimated = F.estimate_floor_height(p.joints, p.mask, quantile=floor_quantile)
    ground = 0.0 if floor_height is None else floor_height
    floor = estimated if floor_height is None else ground
    hfeet = estimated - ground if foot_height_definition == "reference" else F.foot_height(p.joints, p.mask, ground)
    return {"Hfeet_cm": _mean(hfeet, 100), "FS_cm": _mean(F.foot_sliding(p.joints, p.mask, floor), 100)}


def interaction_functional(p: HOIMotion, t: HOIMotion, objects: ObjectLibrary, contact_definition="paper",
                           contact_averaging="sequence") -> dict[str, float]:
    threshold = F.PAPER_CONTACT_THRESHOLD if contact_definition == "paper" else F.REFERENCE_CONTACT_THRESHOLD
    vertices, vertex_mask = objects.padded_vertices(p.object_index)

    def distance(m: HOIMotion) -> torch.Tensor:
        points = m.hand_points if contact_definition == "paper" else m.joints[:, :, [22, 23], None, :]
        return F.hand_object_distance(points, m.object_com, m.object_rot, m.object_scale, vertices.to(points),
                                      m.mask, vertex_mask=vertex_mask)

    pd, gd = distance(p), distance(t)
    pred_contact, gt_contact = F.contact_frames(pd, p.mask, threshold), F.contact_frames(gd, p.mask, threshold)
    counts = F.contact_counts(pred_contact, gt_contact, p.mask)
    if contact_averaging == "frame":
        total = {k: v.sum() for k, v in counts.items()}
        prf = F.precision_recall_f1(total["tp"], total["fp"], total["fn"])
        pct = float(total["pred"]) / int(p.mask.sum())
    else:
        prf = F.precision_recall_f1(counts["tp"], counts["fp"], counts["fn"])
        pct = _mean(F.contact_percentage(pred_contact, p.mask))
    return {"Cprec": _mean(prf.precision), "Crec": _mean(prf.recall), "CF1": _mean(prf.f1), "Cpct": pct,
            "Dhand_cm": _mean(F.hand_distance_on_contact(pd, gt_contact, p.mask), 100),
            "TSR": _mean(F.task_success(p.object_com, t.object_com, pd, p.mask))}


def penetration_functional(p: HOIMotion, _t, objects: ObjectLibrary, reduction="paper",
                           released_rotation_bug=False) -> dict[str, float]:
    points = p.hand_points.flatten(2, 3)
    sdf = hand_signed_distance(points, p, objects, released_rotation_bug=released_rotation_bug)
    return {"Phand_cm": _mean(F.hand_penetration(sdf, p.mask, reduction=reduction), 100)}


def reconstruction_functional(p: HOIMotion, t: HOIMotion, _objects) -> dict[str, float]:
    m = p.mask
    return {"MPJPE_cm": _mean(F.mpjpe(p.joints, t.joints, m), 100),
            "Troot_cm": _mean(F.translation_error(p.joints[:, :, 0], t.joints[:, :, 0], m), 100),
            "Tobj_cm": _mean(F.translation_error(p.object_com, t.object_com, m), 100),
            "Oobj": _mean(F.rotation_error(p.object_rot, t.object_rot, m))}


def suite_functional(p: HOIMotion, t: HOIMotion, objects: ObjectLibrary, **options) -> dict[str, float]:
    """HOIMetrics is its members: the union of their functional forms, in COLUMNS order."""
    feet = {k: options[k] for k in ("floor_height", "floor_quantile", "foot_height_definition") if k in options}
    contact = {k: options[k] for k in ("contact_definition", "contact_averaging") if k in options}
    penetration = {"reduction": options.get("penetration_reduction", "paper"),
                   "released_rotation_bug": options.get("released_rotation_bug", False)}
    out = {**condition_functional(p, t, objects), **feet_functional(p, t, objects, **feet),
           **interaction_functional(p, t, objects, **contact), **penetration_functional(p, t, objects, **penetration),
           **reconstruction_functional(p, t, objects)}
    return {k: out[k] for k in COLUMNS}


def slow_reference(p: HOIMotion, t: HOIMotion, objects: ObjectLibrary, **options) -> dict[str, float]:
    return reference_metrics(p, t, objects, **options)


def _case(case_id: str, build, functional, reference_options: dict, **kwargs) -> MetricCase:
    return MetricCase(case_id, build, functional, partial(slow_reference, **reference_options), **kwargs)


RELEASED = {"contact_definition": "reference", "penetration_reduction": "reference", "released_rotation_bug": True}
HALF = (torch.float16, torch.bfloat16)
CASES = [
    _case("condition", lambda o: ConditionMatching(), condition_functional, {}, low_precision=HALF),
    _case("feet", lambda o: FootQuality(), feet_functional, {}),
    _case("feet-given-floor", lambda o: FootQuality(floor_height=0.01),
          partial(feet_functional, floor_height=0.01), {"floor_height": 0.01}),
    _case("feet-quantile-floor", lambda o: FootQuality(floor_quantile=0.1),
          partial(feet_functional, floor_quantile=0.1), {"floor_quantile": 0.1}),
    _case("feet-released-height", lambda o: FootQuality(foot_height_definition="reference"),
          partial(feet_functional, foot_height_definition="reference"), {"foot_height_definition": "reference"}),
    _case("interaction", lambda o: HandObjectInteraction(o), interaction_functional, {}),
    _case("interaction-released", lambda o: HandObjectInteraction(o, contact_definition="reference"),
          partial(interaction_functional, contact_definition="reference"), {"contact_definition": "reference"}),
    # frame-pooled contact: counts pooled over all frames before the ratios, against the slow loops' own counts
    _case("interaction-frame-pooled", lambda o: HandObjectInteraction(o, contact_averaging="frame"),
          partial(interaction_functional, contact_averaging="frame"), {"contact_averaging": "frame"}),
    _case("penetration", lambda o: HandPenetration(o), penetration_functional, {}),
    _case("penetration-released", lambda o: HandPenetration(o, reduction="reference", released_rotation_bug=True),
          partial(penetration_functional, reduction="reference", released_rotation_bug=True), RELEASED),
    _case("reconstruction", lambda o: GroundTruthDifference(), reconstruction_functional, {}, low_precision=HALF),
    _case("suite", lambda o: HOIMetrics(o), suite_functional, {}),
    _case("suite-released", lambda o: HOIMetrics(o, **RELEASED), partial(suite_functional, **RELEASED), RELEASED),
    _case("suite-frame-pooled", lambda o: HOIMetrics(o, contact_averaging="frame"),
          partial(suite_functional, contact_averaging="frame"), {"contact_averaging": "frame"}),
]


def make_pair(objects: ObjectLibrary) -> tuple[HOIMotion, HOIMotion]:
    return random_motion_pair(objects, LENGTHS, 100, seed=3)


@pytest.fixture(scope="module")
def pair(boxes):
    return make_pair(boxes)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_matches_reference_and_functional(case: MetricCase, boxes, pair) -> None:
    got = harness.check_reference(case, pair, boxes)
    nontrivial = {"Cprec", "Crec", "TSR"} & set(got)  # the data is not trivial: neither 0 nor 1
    assert all(0.0 < got[k] < 1.0 for k in nontrivial), got
    assert all(got[k] > 0.0 for k in {"Phand_cm", "FS_cm", "Dhand_cm"} & set(got)), got


def test_the_data_has_real_floor_estimates(pair) -> None:
    """Every prediction has static toe phases: each floor is a DBSCAN estimate, not the 0 fallback."""
    floors = F.estimate_floor_height(pair[0].joints, pair[0].mask)
    assert bool((floors != 0).all()) and len(set(floors.tolist())) == len(LENGTHS)


def test_frame_pooling_differs_from_sequence_averaging(boxes, pair) -> None:
    """The pooled case would pass its reference check by accident if pooling were a no-op on this data."""
    by = {c.id: harness.computed(c, boxes, [pair]) for c in CASES if c.id.startswith("interaction")}
    assert abs(by["interaction"]["Cprec"] - by["interaction-frame-pooled"]["Cprec"]) > 1e-3


@pytest.mark.parametrize("case", CASES, ids=str)
def test_batch_split(case: MetricCase, boxes, pair) -> None:
    harness.check_batch_split(case, pair, boxes, CHUNKS)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_padding(case: MetricCase, boxes, pair) -> None:
    harness.check_padding(case, pair, boxes)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_dtypes(case: MetricCase, boxes, pair) -> None:
    harness.check_dtypes(case, pair, boxes)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_reset(case: MetricCase, boxes, pair) -> None:
    harness.check_reset(case, pair, boxes)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_forward(case: MetricCase, boxes, pair) -> None:
    harness.check_forward(case, pair, boxes)


def _ddp_worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        objects = box_library(names=("box_small", "box_large"))
        result = harness.ddp_values(CASES, make_pair(objects), objects, DDP_ROWS[rank])
        result.update(perceptual_cases.ddp_values(perceptual_cases.make_features(), perceptual_cases.DDP_ROWS[rank]))
        torch.save(result, Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_available(), reason="torch.distributed is not available")
def test_two_process_ddp_equals_one_process(boxes, pair, tmp_path: Path, run_ddp_workers) -> None:
    """Two gloo processes holding different rows reduce, on every rank, to the one-process values of all rows
    (for the perceptual metrics in gathered order: rank 0's rows, then rank 1's); one rank alone gives other
    numbers for every case, so the reduction really happened."""
    run_ddp_workers(_ddp_worker)
    features, feature_rows = perceptual_cases.make_features(), perceptual_cases.DDP_ROWS
    single = {**harness.ddp_values(CASES, pair, boxes, DDP_ROWS[0] + DDP_ROWS[1]),
              **perceptual_cases.ddp_values(features, feature_rows[0] + feature_rows[1])}
    alone = {**harness.ddp_values(CASES, pair, boxes, DDP_ROWS[0]),
             **perceptual_cases.ddp_values(features, feature_rows[0])}
    assert len(single) == len(CASES) + len(perceptual_cases.CASES)
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        assert list(got) == list(single)
        for case_id, expected in single.items():
            harness.assert_same(got[case_id], expected, rel=1e-9, abs_=1e-12, what=f"{case_id} rank {rank}")
    assert all(alone[case_id] != single[case_id] for case_id in single)
