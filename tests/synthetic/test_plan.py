"""Transport sampling: bearings all around the body in the stated proportions, and plans that walk them."""

import numpy as np
import pytest

from mamihoi.synthetic import get_object, make_subject
from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.gait import forward_of_heading, left_of_heading
from mamihoi.synthetic.labels import contact_labels
from mamihoi.synthetic.motion import synthesize_motion
from mamihoi.synthetic.plan import (
    FORWARD_BEARING, PUSH_PULL_SPREAD, STEPPING_LENGTH, TRANSPORT_LENGTH, Transport, plan_sequence, sample_transport,
)
from mamihoi.synthetic.quality import sequence_quality


def _bearings(action, n=4000, **kwargs):
    rng = np.random.default_rng(0)
    return [sample_transport(action, rng, **kwargs) for _ in range(n)]


def test_carry_bearings_are_uniform_and_the_gait_follows_bearing_and_length():
    """A carry's bearing is uniform around the body (each quadrant a quarter, +-3 points over 4000 draws); ahead it
    walks forward, to the side or behind it steps (sideways / backwards) up to STEPPING_LENGTH and turns beyond."""
    draws = _bearings("carry")
    b = np.array([t.bearing for t in draws])
    length = np.array([t.length for t in draws])
    assert b.min() >= -np.pi and b.max() <= np.pi
    assert length.min() >= TRANSPORT_LENGTH["carry"][0] and length.max() <= TRANSPORT_LENGTH["carry"][1]
    quadrant = np.round(b / (np.pi / 2)).astype(int) % 4  # 0 ahead, 1 left, 2 behind, 3 right
    np.testing.assert_allclose(np.bincount(quadrant, minlength=4) / len(b), 0.25, atol=0.03)
    gait = np.array([t.gait for t in draws])
    ahead = np.abs(b) <= FORWARD_BEARING
    steps = ~ahead & (length <= STEPPING_LENGTH)
    assert np.all(gait[ahead | ~steps] == "forward") and np.all([t.turns for t in np.array(draws)[~steps]])
    assert np.all(gait[steps & (np.abs(b) <= np.pi - FORWARD_BEARING)] == "sideways")
    assert np.all(gait[steps & (np.abs(b) > np.pi - FORWARD_BEARING)] == "backwards")
    dealt = _bearings("carry", n=400, quadrant=3)  # dealt a quadrant: within 45 degrees of the right
    assert np.all(np.abs(np.array([t.bearing for t in dealt]) + np.pi / 2) <= FORWARD_BEARING)


def test_pushes_go_ahead_and_pulls_behind_walking_backwards():
    for action, centre, gait in (("push", 0.0, "forward"), ("pull", np.pi, "backwards")):
        draws = _bearings(action, n=500, quadrant=1)  # the quadrant is for carries only
        off = np.angle(np.exp(1j * (np.array([t.bearing for t in draws]) - centre)))
        assert np.abs(off).max() <= PUSH_PULL_SPREAD and {t.gait for t in draws} == {gait}
    with pytest.raises(ValueError, match="quadrant must be"):
        sample_transport("carry", np.random.default_rng(0), quadrant=4)
    with pytest.raises(ValueError, match="unknown action"):
        sample_transport("throw", np.random.default_rng(0))


TRANSPORTS = {
    "sideways left": Transport(np.pi / 2, 1.2, turns=False),
    "sideways right": Transport(-np.radians(100.0), 1.0, turns=False),
    "backwards": Transport(np.pi, 1.2, turns=False),
    "turning round": Transport(-np.radians(170.0), 2.8, turns=True),
    "ahead": Transport(np.radians(20.0), 2.0, turns=True),
}


@pytest.fixture(scope="module")
def body():
    return BodyGeometry(make_subject(3, 0).rest_offsets)


@pytest.mark.parametrize("name", list(TRANSPORTS))
def test_a_planned_transport_leaves_at_its_bearing_and_scores_like_captured_data(name, body):
    """The object leaves in the bearing's direction in the body frame at the grasp; stepping keeps the heading,
    turning ends facing along the path; the motion keeps the generator's contracts (feet pinned, legs apart, the
    body clear of the object, no velocity spikes)."""
    transport = TRANSPORTS[name]
    spec = get_object("largebox")
    plan = plan_sequence(spec, "carry", body, np.random.default_rng(1), transport=transport)
    motion = synthesize_motion(plan, body)
    held = np.flatnonzero(plan.channels.attached)
    yaw0 = float(plan.transport_start[2])
    move = motion.obj_trans[held[-1], :2] - motion.obj_trans[held[0], :2]
    seen = np.arctan2(move @ left_of_heading(np.array(yaw0)), move @ forward_of_heading(np.array(yaw0)))
    yaw_change = float(plan.transport_end[2] - yaw0)
    if transport.turns:
        assert abs(np.angle(np.exp(1j * (seen - transport.bearing)))) < np.radians(60.0)  # the path may curve
        assert abs(yaw_change) > 0.5 * abs(transport.bearing)  # turned towards the path
    else:
        assert abs(np.angle(np.exp(1j * (seen - transport.bearing)))) < np.radians(2.0)  # straight, same heading
        assert abs(yaw_change) < 1e-6
    contacts = contact_labels(spec, plan.scale, motion.joints, motion.global_rot, motion.obj_trans, motion.obj_rot)
    q = sequence_quality(spec, plan.scale, motion.joints, motion.global_rot, motion.obj_trans, motion.obj_rot,
                         contacts)
    assert q["foot_sliding_cm"] < 0.1 and q["body_object_min_cm"] > 2.0
    assert q["max_joint_speed"] < 7.0 and q["max_joint_accel"] < 80.0
    assert q["contact_recall"] == 1.0 and q["max_penetration_cm"] < 0.1
    lateral = np.sum((motion.joints[:, 7, :2] - motion.joints[:, 8, :2]) * motion.global_rot[:, 0, :2, 0], axis=-1)
    assert lateral.min() > 0.05  # left ankle 5 cm or more to the left of the right one: legs never cross


def test_a_sequence_that_cannot_fit_is_a_placement_error(body):
    """Too little time for the draw: the caller (generate_sequence) draws again, so it is a PlacementError."""
    from mamihoi.synthetic.posture import PlacementError

    with pytest.raises(PlacementError, match="cannot fit a carry of largebox into 3.0 s"):
        plan_sequence(get_object("largebox"), "carry", body, np.random.default_rng(1), max_seconds=3.0,
                      transport=TRANSPORTS["turning round"])


def test_pushable_objects_are_pushed_ahead_pulled_behind_and_carried_sideways():
    from mamihoi.synthetic.plan import choose_action

    rng = np.random.default_rng(0)
    both = ("carry", "push", "pull")
    assert [choose_action(both, rng, q) for q in range(4)] == ["push", "carry", "pull", "carry"]
    assert {choose_action(("carry",), rng, q) for q in range(4)} == {"carry"}
    assert {choose_action(("push", "pull"), rng, 1) for _ in range(50)} == {"push", "pull"}  # no carry: any
    assert {choose_action(both, rng) for _ in range(100)} == set(both)  # no quadrant: any
