"""``HOIMetrics.reference_protocol`` against the released evaluation formulas, re-derived here per sequence and
per frame (numpy / ``torch.cdist`` loops on posed object vertices, no library code):

- lijiaman/chois_release ``evaluation_metrics.py``: ``determine_floor_height_and_contacts`` (floor, the
  reference's foot-height number), ``compute_foot_sliding_for_smpl`` (FS, x1000), ``compute_metrics``
  (contact on joints 22 / 23 within 5 cm, per-sequence precision / recall / F1 with 0 for empty denominators,
  C%);
- DON738110198/MaMi-HOI ``t2m_eval/evaluation_metrics.py``, ``compute_metrics`` (D_hand: on ground-truth contact
  frames, the minimum over all body vertices of ``torch.cdist`` to the object's vertices, mean, x1000 mm) and
  ``train/trainer_control_GAPA_chois.py`` (the final D_hand averages the sequences whose value is > 0).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests._tolerance import assert_rounding_close
from mamihoi.metrics._testing import random_motion_pair, slow_floor

from mamihoi.metrics import HOIMetrics

LENGTHS = [100, 61, 25, 90, 100]
NO_CONTACT = 3  # this sequence's ground-truth fingers are far from the object: no D_hand, no recall


@pytest.fixture(scope="module")
def scene(boxes):
    prediction, target = random_motion_pair(boxes, LENGTHS, 100, seed=5)
    target.joints[NO_CONTACT, :, [22, 23]] += 5.0
    rng = np.random.default_rng(0)
    # "body vertices": the hand points plus 200 points spread around the body joints
    around = prediction.joints[:, :, rng.integers(0, 22, size=200)] + torch.from_numpy(
        rng.normal(scale=0.1, size=(len(LENGTHS), 100, 200, 3))
    )
    body = torch.cat([prediction.hand_points.flatten(2, 3), around], dim=2)
    return prediction, target, body


def _posed_vertices(library, motion, b: int, length: int) -> np.ndarray:
    verts = np.asarray(library.meshes[int(motion.object_index[b])].vertices, dtype=np.float64)
    rot = motion.object_rot[b, :length].numpy()
    com = motion.object_com[b, :length].numpy()
    s = float(motion.object_scale[b])
    return com[:, None, :] + s * np.einsum("tij,vj->tvi", rot, verts - verts.mean(0))  # [T, V, 3]


def _released_foot_sliding(jpos: np.ndarray, floor: float) -> float:
    jpos = jpos.copy()
    jpos[:, :, 2] -= floor
    out = []
    for joint, limit in ((7, 0.08), (10, 0.04), (8, 0.08), (11, 0.04)):
        pos = jpos[:, joint]
        disp = np.linalg.norm(pos[1:, :2] - pos[:-1, :2], axis=1)
        subset = pos[:-1, -1] < limit
        out.append(np.sum(np.abs(disp * (2 - 2 ** (pos[:-1, -1] / limit)))[subset]) / len(jpos) * 1000)
    return float(np.mean(out))


def _released_values(library, prediction, target, body) -> dict[str, float]:
    rows: dict[str, list[float]] = {k: [] for k in ("fs", "floor", "prec", "rec", "f1", "pct", "dhand")}
    for b, length in enumerate(LENGTHS):
        pj = prediction.joints[b, :length].numpy()
        gj = target.joints[b, :length].numpy()
        floor = slow_floor(pj)
        rows["floor"].append(floor)
        rows["fs"].append(_released_foot_sliding(pj, floor))
        pv = torch.from_numpy(_posed_vertices(library, prediction, b, length))
        gv = torch.from_numpy(_posed_vertices(library, target, b, length))

        def finger_min(joints: np.ndarray, verts: torch.Tensor, j: int) -> np.ndarray:
            return torch.sqrt(((torch.from_numpy(joints[:, j])[:, None] - verts) ** 2).sum(-1)).min(1)[0].numpy()

        gt_contact = (finger_min(gj, gv, 22) < 0.05) | (finger_min(gj, gv, 23) < 0.05)
        pred_contact = (finger_min(pj, pv, 22) < 0.05) | (finger_min(pj, pv, 23) < 0.05)
        tp = int((gt_contact & pred_contact).sum())
        fp = int((~gt_contact & pred_contact).sum())
        fn = int((gt_contact & ~pred_contact).sum())
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec = tp / (tp + fn) if tp + fn else 0.0
        rows["prec"].append(prec)
        rows["rec"].append(rec)
        rows["f1"].append(0.0 if prec == 0 and rec == 0 else 2 * prec * rec / (prec + rec))
        rows["pct"].append(pred_contact.sum() / length)
        total, frames = 0.0, 0
        for t in range(length):
            if gt_contact[t]:
                frames += 1
                total += float(torch.cdist(body[b, t], pv[t], p=2).min())
        rows["dhand"].append(total / frames * 1000.0 if frames else 0.0)
    positive = [v for v in rows["dhand"] if v > 0]
    return {
        "FS_mm": float(np.mean(rows["fs"])), "floor_m": float(np.mean(rows["floor"])),
        "Cprec": float(np.mean(rows["prec"])), "Crec": float(np.mean(rows["rec"])),
        "CF1": float(np.mean(rows["f1"])), "Cpct": float(np.mean(rows["pct"])),
        "Dhand_mm": sum(positive) / len(positive) if positive else 0.0,
        "dhand_rows": rows["dhand"],
    }


def test_reference_protocol_reproduces_the_released_formulas(boxes, scene) -> None:
    prediction, target, body = scene
    metric = HOIMetrics.reference_protocol(boxes)
    metric.update(prediction, target, body_vertices=body)
    got = {k: float(v) for k, v in metric.compute().items()}
    ref = _released_values(boxes, prediction, target, body)
    assert ref["dhand_rows"][NO_CONTACT] == 0.0 and sum(v > 0 for v in ref["dhand_rows"]) == len(LENGTHS) - 1
    assert 0.0 < ref["Cprec"] < 1.0 and 0.0 < ref["Crec"] < 1.0 and ref["floor_m"] != 0.0
    def f64(value: float) -> torch.Tensor:
        return torch.tensor(value, dtype=torch.float64)

    frames = int(prediction.mask.sum())  # FS: vectorised sums over 4 foot joints and all frames vs per sequence
    assert_rounding_close(f64(got["FS_cm"] * 10), f64(ref["FS_mm"]), n=4 * frames + 16)  # the release: FS x1000
    assert got["Hfeet_cm"] / 100 == pytest.approx(ref["floor_m"], rel=1e-12)
    for key in ("Cprec", "Crec", "CF1", "Cpct"):
        assert got[key] == pytest.approx(ref[key], rel=1e-12), key
    # the release reports mm. The library holds rest vertices in float32, this test in float64: a distance of a
    # few mm rounds relative to the coordinates it is the difference of (in mm); the pose and a 3-term norm
    assert_rounding_close(f64(got["Dhand_cm"] * 10), f64(ref["Dhand_mm"]), n=3 + 3 + 3,
                          dtype=torch.float32, scale=1000 * float(body.nan_to_num(0.0).abs().max()))
    assert metric.body_points["Dhand_cm"] == "minimum over all body vertices (body_vertices)"


def test_reference_dhand_differs_from_the_hand_definition(boxes, scene) -> None:
    """The default D_hand measures the closest hand point on the same frames; the release's whole-body
    minimum can only be smaller or equal (the body vertices include the hand points)."""
    prediction, target, body = scene
    released = HOIMetrics.reference_protocol(boxes)
    released.update(prediction, target, body_vertices=body)
    hands = HOIMetrics.reference_protocol(boxes, dhand_definition="hand")
    hands.update(prediction, target, body_vertices=body)  # ignored by the hand definition
    assert float(released.compute()["Dhand_cm"]) < float(hands.compute()["Dhand_cm"])


def test_reference_protocol_refuses_a_batch_without_body_vertices(boxes, scene) -> None:
    """No silent stand-in for the body: one line naming body_vertices and the explicit alternative; the refused
    batch leaves nothing behind (the next batch with body vertices gives a fresh metric's values)."""
    prediction, target, body = scene
    metric = HOIMetrics.reference_protocol(boxes)
    message = (r"^D_hand with dhand_definition='reference' \(as in HOIMetrics.reference_protocol\) needs "
               r"update\(\.\.\., body_vertices=\[B, T, N, 3\]\).*construct it with dhand_definition='hand'$")
    with pytest.raises(ValueError, match=message) as refused:
        metric.update(prediction, target)
    assert "\n" not in str(refused.value)
    assert metric.hand_points_source is None and metric.body_points["Dhand_cm"].endswith("not yet seen")
    metric.update(prediction, target, body_vertices=body)
    fresh = HOIMetrics.reference_protocol(boxes)
    fresh.update(prediction, target, body_vertices=body)
    assert {k: float(v) for k, v in metric.compute().items()} == {k: float(v) for k, v in fresh.compute().items()}


def test_the_hand_definition_is_the_explicit_path_without_body_vertices(boxes, scene) -> None:
    """reference_protocol(dhand_definition="hand") needs no body vertices: D_hand is the CHOIS release's
    contact_dist (lijiaman/chois_release evaluation_metrics.py compute_metrics), the closer middle-finger
    joint's distance to the predicted object on the ground-truth contact frames, averaged per sequence and then
    over the sequences that have such frames."""
    prediction, target, _ = scene
    metric = HOIMetrics.reference_protocol(boxes, dhand_definition="hand")
    metric.update(prediction, target)
    values = []
    for b, length in enumerate(LENGTHS):
        fingers = {m: motion.joints[b, :length, [22, 23]].numpy() for m, motion in (("p", prediction), ("t", target))}
        near = {m: np.linalg.norm(fingers[m][:, :, None] - verts[:, None], axis=-1).min(-1)  # [T, 2]
                for m, verts in (("p", _posed_vertices(boxes, prediction, b, length)),
                                 ("t", _posed_vertices(boxes, target, b, length)))}
        contact = (near["t"] < 0.05).any(1)
        if contact.any():
            values.append(near["p"][contact].min(1).mean())
    assert len(values) == len(LENGTHS) - 1  # the NO_CONTACT sequence is left out
    # float32 rest vertices: distances round relative to the coordinates (cm); the pose, a 3-term norm, the mean
    coordinates = 100 * float(prediction.joints.nan_to_num(0.0).abs().max())
    assert_rounding_close(metric.compute()["Dhand_cm"].double(), torch.tensor(100 * np.mean(values)),
                          n=3 + 3 + 3 + len(values), dtype=torch.float32, scale=coordinates)


def test_body_vertices_are_checked(boxes, scene) -> None:
    prediction, target, body = scene
    metric = HOIMetrics.reference_protocol(boxes)
    with pytest.raises(ValueError, match=r"body_vertices: expected shape \[5, 100, N, 3\]"):
        metric.update(prediction, target, body_vertices=body[:, :50])
    bad = body.clone()
    bad[0, 3, 7] = float("nan")
    with pytest.raises(ValueError, match="body_vertices: non-finite values on valid frame 3 of sequence 0"):
        metric.update(prediction, target, body_vertices=bad)


def test_reference_dhand_finds_its_own_contact_frames_under_the_paper_contact(boxes, scene) -> None:
    """With the paper's contact definition the release's D_hand still takes its frames from the ground-truth
    middle fingers within 5 cm, so it equals the reference protocol's value."""
    prediction, target, body = scene
    mixed = HOIMetrics(boxes, dhand_definition="reference")
    mixed.update(prediction, target, body_vertices=body)
    released = HOIMetrics.reference_protocol(boxes)
    released.update(prediction, target, body_vertices=body)
    assert float(mixed.compute()["Dhand_cm"]) == pytest.approx(float(released.compute()["Dhand_cm"]), rel=1e-12)
