"""Synthesized sequences: exact FK round trip and ground truth that scores like captured data."""

import numpy as np
import pytest
import torch

from mamihoi.body import forward_kinematics
from mamihoi.body.proxies import hand_proxy_points
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.synthetic import generate_sequences
from mamihoi.synthetic.body import TOE_HEIGHT
from mamihoi.synthetic.labels import FOOT_ON, PALM_PROXIES, object_distance
from mamihoi.synthetic.quality import GENERATOR_KEYS, LIBRARY_KEYS, foot_sliding, sequence_quality


@pytest.fixture(scope="module")
def sequences():
    # One carry, one push and one pull (fixed objects keep the fixture small and the coverage known).
    return (generate_sequences(2, seed=3, objects=("smallbox",))
            + generate_sequences(1, seed=4, objects=("largetable",))
            + generate_sequences(2, seed=5, objects=("woodchair", "whitechair")))


def test_actions_are_covered(sequences):
    actions = {s.action for s in sequences}
    assert "carry" in actions and actions & {"push", "pull"}
    for s in sequences:
        T = len(s.motion.joints)
        assert 4 * 30 <= T <= 12 * 30


def test_record_rotations_reproduce_the_joints(sequences):
    for s in sequences:
        r = s.record
        T = len(r["trans"])
        local = torch.cat([axis_angle_to_matrix(torch.from_numpy(r["root_orient"]).double())[:, None],
                           axis_angle_to_matrix(torch.from_numpy(r["pose_body"]).double().reshape(T, 21, 3))], dim=1)
        root = torch.from_numpy(r["trans"]).double() - torch.from_numpy(r["trans2joint"]).double()
        _, joints = forward_kinematics(local, torch.from_numpy(r["rest_offsets"]).double(), root)
        assert float((joints.numpy() - s.motion.joints).__abs__().max()) < 1e-3


def test_ik_targets_are_met(sequences):
    for s in sequences:
        for joint, target in s.motion.ik_targets.items():
            np.testing.assert_allclose(s.motion.joints[:, joint], target, atol=1e-6)


def test_palms_rest_on_the_surface_and_the_object_moves_with_them(sequences):
    for s in sequences:
        m, p = s.motion, s.plan
        hands = hand_proxy_points(torch.from_numpy(m.joints), torch.from_numpy(m.global_rot[:, :22])).numpy()
        palm = hands[:, :, list(PALM_PROXIES)]
        distance = object_distance(p.spec, p.scale, m.obj_trans, m.obj_rot, palm).min(-1)  # [T, 2]
        held = m.in_contact
        assert held.mean() > 0.2
        assert np.all(np.abs(distance[held]) < 0.004)  # palm skin within 4 mm of the surface, never inside
        # Rigid transport: each hand's palm centre is fixed in the object's frame while held.
        centre = hands[held][:, :, 2]
        local = np.einsum("tji,thj->thi", m.obj_rot[held], centre - m.obj_trans[held][:, None]) / p.scale
        assert np.abs(local - local[0]).max() < 1e-3
        # And the object does not move while it is not held.
        free = ~p.channels.attached
        moves = np.linalg.norm(np.diff(m.obj_trans, axis=0), axis=-1)
        assert moves[free[1:] & free[:-1]].max() < 1e-9
        assert moves.max() > 1e-3


def _quality(s, contacts=None):
    m = s.motion
    return sequence_quality(s.plan.spec, s.plan.scale, m.joints, m.global_rot, m.obj_trans, m.obj_rot,
                            s.contacts if contacts is None else contacts)


def test_ground_truth_scores_like_captured_data(sequences):
    """Graded by mamihoi.metrics.functional (paper Appendix B), plus the generator's own contracts."""
    for s in sequences:
        q = _quality(s)
        assert set(q) == set(LIBRARY_KEYS) | set(GENERATOR_KEYS)
        # the library's metrics on the ground truth
        assert q["contact_recall"] == 1.0  # every labelled frame: a middle finger within 5 cm of a vertex
        assert q["contact_precision"] > 0.9  # the hands come near only to grasp
        assert q["dhand_cm"] < 2.0 and q["penetration_cm"] < 0.01
        assert q["foot_sliding_cm"] < 0.1
        assert q["floor_height_cm"] == pytest.approx(100 * TOE_HEIGHT, abs=0.5)  # static toes stand on z = 0
        assert 100 * TOE_HEIGHT - 1e-6 < q["foot_height_cm"] < 100 * TOE_HEIGHT + 2.0  # no floating feet
        # what no metric expresses
        assert q["hand_surface_cm"] < 1.0 and q["max_penetration_cm"] < 0.1
        assert q["object_min_z_cm"] > -1e-4
        assert q["body_object_min_cm"] > 2.0
        assert q["max_joint_speed"] < 7.0 and q["max_joint_accel"] < 80.0


def test_contact_scores_compare_the_hands_with_the_labels(sequences):
    """Labels on everywhere: every frame the hands are near is labelled (precision 1) and C% of the labels is 1.
    With the true labels recall is 1, so near = labelled / precision and the all-on recall is near / T =
    C% / precision; the other scores do not depend on the labels."""
    s = sequences[0]
    contacts = s.contacts.copy()
    contacts[:, :2] = 1.0
    q, base = _quality(s, contacts), _quality(s)
    assert q["contact_precision"] == 1.0 and q["contact_fraction"] == 1.0 and base["contact_recall"] == 1.0
    assert q["contact_recall"] == pytest.approx(base["contact_fraction"] / base["contact_precision"], rel=1e-9)
    assert q["contact_recall"] < 1.0  # the approach frames are not near
    assert q["penetration_cm"] == base["penetration_cm"] and q["foot_sliding_cm"] == base["foot_sliding_cm"]


def test_foot_sliding_is_the_papers_formula(sequences):
    """FS (paper Appendix B.3) re-derived here: per foot joint (ankles H = 8 cm, toes H = 4 cm), the horizontal
    step to the next frame weighted by 2 - 2^(h/H) where h < H, summed and divided by T, then averaged."""
    joints = sequences[0].motion.joints
    expected = []
    for joint, limit in ((7, 0.08), (8, 0.08), (10, 0.04), (11, 0.04)):
        h = joints[:-1, joint, 2] - 0.01
        step = np.linalg.norm(joints[1:, joint, :2] - joints[:-1, joint, :2], axis=-1)
        expected.append(np.sum(np.where(h < limit, (2.0 - 2.0 ** (h / limit)) * step, 0.0)) / len(joints))
    assert foot_sliding(joints, floor_height=0.01) == pytest.approx(float(np.mean(expected)), rel=1e-12)


def test_feet_are_pinned_while_labelled_in_contact(sequences):
    for s in sequences:
        toes = s.motion.joints[:, [10, 11]]
        on = s.contacts[:, 2:] > 0.5
        step = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1)  # horizontal toe motion per frame
        both = on[1:] & on[:-1]
        low = toes[..., 2] < TOE_HEIGHT + FOOT_ON
        assert step[both & low[1:] & low[:-1]].max() < 1e-3  # a foot on the floor does not slide
        assert step[both].max() < 5e-3  # labels may lag a lift-off by a frame (hysteresis)
        assert on.mean() > 0.5


def test_contact_labels_follow_the_hands(sequences):
    for s in sequences:
        labelled = s.contacts[:, :2] > 0.5
        held = s.motion.in_contact
        assert np.all(labelled[held])  # held frames are labelled in contact
        assert labelled.any(axis=1).mean() < held.mean() + 0.1
