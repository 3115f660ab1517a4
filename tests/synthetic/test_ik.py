"""Kinematics kit: two-bone IK, frames, blends."""

import numpy as np
import pytest

from mamihoi.synthetic.ik import align, frame, keyframes, smootherstep, smoothstep, two_bone_ik

REST_UPPER = np.array([0.04, -0.005, -0.375])
REST_LOWER = np.array([-0.01, 0.035, -0.42])
REST_POLE = np.array([0.0, -1.0, 0.0])


def test_frame_and_align_are_rotations():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 50, 3))
    f = frame(a, b)
    np.testing.assert_allclose(f @ np.swapaxes(f, -1, -2), np.broadcast_to(np.eye(3), f.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(f), 1.0, atol=1e-12)
    c, d = rng.normal(size=(2, 50, 3))
    r = align(a, b, c, d)
    mapped = np.einsum("nij,nj->ni", r, a / np.linalg.norm(a, axis=-1, keepdims=True))
    np.testing.assert_allclose(mapped, c / np.linalg.norm(c, axis=-1, keepdims=True), atol=1e-12)


def test_two_bone_ik_reaches_reachable_targets_with_a_hinge():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(200, 3))
    direction = rng.normal(size=(200, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    length = np.linalg.norm(REST_UPPER) + np.linalg.norm(REST_LOWER)
    target = base + direction * rng.uniform(0.2, 0.95, size=(200, 1)) * length
    pole = rng.normal(size=(200, 3))
    upper, lower, mid, end = two_bone_ik(base, target, pole, REST_UPPER, REST_LOWER, REST_POLE)
    np.testing.assert_allclose(end, target, atol=1e-10)
    # Forward kinematics with the returned rotations lands on the middle joint and the target.
    np.testing.assert_allclose(base + upper @ REST_UPPER, mid, atol=1e-10)
    np.testing.assert_allclose(mid + lower @ REST_LOWER, target, atol=1e-10)
    # The middle joint bends towards the pole side.
    side = np.cross(np.cross(target - base, pole), target - base)
    assert np.all(np.sum((mid - 0.5 * (base + target)) * side, axis=-1) > 0)


def test_straight_rest_limb_bends_as_a_pure_hinge():
    rest_upper, rest_lower = np.array([0.0, 0.0, -0.4]), np.array([0.0, 0.0, -0.38])
    rng = np.random.default_rng(2)
    target = rng.normal(size=(100, 3)) * 0.3
    upper, lower, _, end = two_bone_ik(np.zeros((100, 3)), target, rng.normal(size=(100, 3)), rest_upper,
                                       rest_lower, REST_POLE)
    local = np.swapaxes(upper, -1, -2) @ lower
    axis = np.stack([local[:, 2, 1] - local[:, 1, 2], local[:, 0, 2] - local[:, 2, 0],
                     local[:, 1, 0] - local[:, 0, 1]], -1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    hinge = np.cross(rest_upper, REST_POLE)
    np.testing.assert_allclose(np.abs(axis @ (hinge / np.linalg.norm(hinge))), 1.0, atol=1e-9)


def test_out_of_reach_targets_are_pulled_in_along_the_line():
    base = np.zeros((1, 3))
    target = np.array([[0.0, 0.0, -5.0]])
    *_, end = two_bone_ik(base, target, np.array([[0.0, -1.0, 0.0]]), REST_UPPER, REST_LOWER, REST_POLE)
    length = np.linalg.norm(REST_UPPER) + np.linalg.norm(REST_LOWER)
    np.testing.assert_allclose(end, [[0.0, 0.0, -0.9995 * length]], atol=1e-9)


def test_smoothsteps_and_keyframes():
    x = np.linspace(-0.5, 1.5, 41)
    for f in (smoothstep, smootherstep):
        y = f(x)
        assert y[0] == 0.0 and y[-1] == 1.0 and np.all(np.diff(y) >= 0)
        assert f(np.array(0.5)) == pytest.approx(0.5)
    t = np.arange(0, 31, dtype=float)
    v = keyframes([0, 10, 20, 30], [[0.0], [1.0], [1.0], [3.0]], t)
    assert v.shape == (31, 1)
    np.testing.assert_allclose(v[[0, 10, 20, 30], 0], [0, 1, 1, 3])
    np.testing.assert_allclose(v[10:21, 0], 1.0)  # hold
    assert np.all(np.diff(v[:, 0]) >= -1e-12)
    with pytest.raises(ValueError, match="increasing"):
        keyframes([0, 5, 3], [0, 1, 2], t)
