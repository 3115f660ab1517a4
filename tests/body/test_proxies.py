import math

import pytest
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.proxies import (FOOT_PROXY_NAMES, HAND_PROXY_COEFFS, HAND_PROXY_NAMES, foot_proxy_points,
                                  hand_proxy_points, rest_body_axes)
from mamihoi.body.rotations import axis_angle_to_matrix

D = torch.float64


def fk(local, offsets=None, root=None):
    offsets = S.DEFAULT_REST_OFFSETS.to(D) if offsets is None else offsets
    root = torch.zeros(*local.shape[:-3], 3, dtype=D) if root is None else root
    rot, joints = S.forward_kinematics(local, offsets, root)
    return joints, rot[..., :22, :, :]


def random_pose(n, seed=0, scale=0.4):
    g = torch.Generator().manual_seed(seed)
    return axis_angle_to_matrix(scale * torch.randn(n, 22, 3, generator=g, dtype=D))


def test_rest_pose_analytic_points():
    joints, rot = fk(torch.eye(3, dtype=D).expand(22, 3, 3))
    lateral, up, forward = rest_body_axes(joints, rot)
    assert torch.allclose(lateral, torch.tensor([1.0, 0, 0], dtype=D), atol=1e-12)
    assert up[2] > 0.99 and forward[1] < -0.99  # z up, facing -y
    hands = hand_proxy_points(joints, rot)
    assert hands.shape == (2, len(HAND_PROXY_NAMES), 3)
    w, m = joints[S.LEFT_WRIST], joints[S.LEFT_MIDDLE]
    L = (m - w).norm()
    a = (m - w) / L
    n = -up - (-up @ a) * a
    n = n / n.norm()
    assert torch.allclose(hands[0, 0], w) and torch.allclose(hands[0, 1], m, atol=1e-12)
    assert torch.allclose(hands[0, 2], w + L * (0.5 * a + 0.15 * n), atol=1e-12)
    assert torch.allclose(hands[0, 6], w + 1.85 * L * a, atol=1e-12)
    # palms face down, thumbs point forward (-y) for both hands, fingertips point outwards
    assert (hands[:, 2, 2] < joints[[S.LEFT_WRIST, S.RIGHT_WRIST], 2]).all()
    assert (hands[:, 7, 1] < joints[[S.LEFT_WRIST, S.RIGHT_WRIST], 1] - 0.03).all()
    assert hands[0, 6, 0] > m[0] and hands[1, 6, 0] < joints[S.RIGHT_MIDDLE, 0]
    feet = foot_proxy_points(joints, rot)
    assert feet.shape == (2, len(FOOT_PROXY_NAMES), 3)
    heel, tip = feet[0, 2], feet[0, 3]
    assert heel[2] < joints[S.LEFT_ANKLE, 2] - 0.05 and heel[1] > joints[S.LEFT_ANKLE, 1]  # below and behind
    assert tip[1] < joints[S.LEFT_FOOT, 1] - 0.03  # ahead of the toe joint


def test_rigid_motion_equivariance():
    local = random_pose(4)
    joints, rot = fk(local)
    turn = axis_angle_to_matrix(torch.tensor([0.3, -1.0, 2.0], dtype=D))
    shift = torch.tensor([1.0, 2.0, -0.5], dtype=D)
    moved_local = local.clone()
    moved_local[:, 0] = turn @ local[:, 0]
    joints2, rot2 = fk(moved_local, root=shift.expand(4, 3))
    for fn in (hand_proxy_points, foot_proxy_points):
        expected = fn(joints, rot) @ turn.T + shift
        assert torch.allclose(fn(joints2, rot2), expected, atol=1e-10)


def test_independent_of_rest_frame_convention():
    # The same motion stored SMPL-X style: y-up rest offsets, the turn to z-up inside the root rotation.
    q = axis_angle_to_matrix(torch.tensor([math.pi / 2, 0, 0], dtype=D))  # y-up body frame -> z-up
    offsets_yup = S.DEFAULT_REST_OFFSETS.to(D) @ q  # rows: q^T applied to each offset
    local = random_pose(3, seed=1)
    local_yup = q.T @ local @ q
    local_yup[:, 0] = local[:, 0] @ q
    joints, rot = fk(local)
    joints_y, rot_y = fk(local_yup, offsets_yup)
    assert torch.allclose(joints_y, joints, atol=1e-10)
    assert torch.allclose(hand_proxy_points(joints_y, rot_y), hand_proxy_points(joints, rot), atol=1e-10)
    assert torch.allclose(foot_proxy_points(joints_y, rot_y), foot_proxy_points(joints, rot), atol=1e-10)
    # Passing the rest offsets gives the same answer as recovering them.
    assert torch.allclose(hand_proxy_points(joints_y, rot_y, rest_offsets=offsets_yup),
                          hand_proxy_points(joints, rot), atol=1e-10)


def test_palm_follows_wrist_twist():
    local = torch.eye(3, dtype=D).repeat(22, 1, 1)
    joints, rot = fk(local)
    a = joints[S.LEFT_MIDDLE] - joints[S.LEFT_WRIST]
    twist = axis_angle_to_matrix(math.pi * a / a.norm())  # half-turn about the hand axis: palm faces up
    # apply the twist as a global rotation of the wrist only (positions unchanged since the axis is the bone)
    rot2 = rot.clone()
    rot2[S.LEFT_WRIST] = twist @ rot[S.LEFT_WRIST]
    joints2 = joints.clone()
    joints2[S.LEFT_MIDDLE] = joints[S.LEFT_WRIST] + twist @ a
    p1, p2 = hand_proxy_points(joints, rot)[0], hand_proxy_points(joints2, rot2)[0]
    w = joints[S.LEFT_WRIST]
    assert torch.allclose(p2 - w, (p1 - w) @ twist.T, atol=1e-10)
    assert p2[2, 2] > w[2] > p1[2, 2]


def test_batched_shapes_and_errors():
    joints, rot = fk(random_pose(6).reshape(2, 3, 22, 3, 3))
    assert hand_proxy_points(joints, rot).shape == (2, 3, 2, 8, 3)
    assert foot_proxy_points(joints.float(), rot.float()).dtype == torch.float32
    with pytest.raises(ValueError, match="joints"):
        hand_proxy_points(joints[..., :22, :], rot)
    with pytest.raises(ValueError, match="joint_rot"):
        hand_proxy_points(joints, rot[..., :21, :, :])
    assert HAND_PROXY_COEFFS.shape == (len(HAND_PROXY_NAMES), 3)
