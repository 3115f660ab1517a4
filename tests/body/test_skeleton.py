import math

import pytest
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.rotations import axis_angle_to_matrix, rotation_z


def test_tree_constants():
    assert len(S.PARENTS) == len(S.JOINT_NAMES) == S.NUM_JOINTS == 24
    assert all(p < j for j, p in enumerate(S.PARENTS))
    assert S.PARENTS[22] == 20 and S.PARENTS[23] == 21
    assert S.JOINT_NAMES[S.LEFT_HIP] == "left_hip" and S.JOINT_NAMES[S.RIGHT_WRIST] == "right_wrist"
    assert S.JOINT_NAMES[S.LEFT_FOOT] == "left_foot" and S.JOINT_NAMES[S.LEFT_MIDDLE] == "left_middle"
    assert S.HAND_JOINTS == (20, 21, 22, 23) and S.FOOT_JOINTS == (7, 8, 10, 11)


def cumulative_offsets(offsets):
    out = torch.zeros_like(offsets)
    for j in range(1, 24):
        out[..., j, :] = out[..., S.PARENTS[j], :] + offsets[..., j, :]
    return out


def test_identity_fk_gives_cumulative_offsets():
    offsets = torch.randn(2, 24, 3, dtype=torch.float64)
    root = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64).expand(2, 22, 3, 3)
    rot, joints = S.forward_kinematics(eye, offsets, root)
    assert rot.shape == (2, 24, 3, 3) and joints.shape == (2, 24, 3)
    assert torch.allclose(joints, cumulative_offsets(offsets) + root[:, None], atol=1e-12)
    assert torch.allclose(rot, torch.eye(3, dtype=torch.float64).expand(2, 24, 3, 3))


def test_fk_known_rotations_analytic():
    offsets = S.DEFAULT_REST_OFFSETS.double()
    local = torch.eye(3, dtype=torch.float64).repeat(22, 1, 1)
    # Bend the left elbow by 90 degrees about z: the wrist offset (along +x) turns to +y.
    local[S.LEFT_ELBOW] = rotation_z(torch.tensor(math.pi / 2, dtype=torch.float64))
    rot, joints = S.forward_kinematics(local, offsets, torch.zeros(3, dtype=torch.float64))
    rest = cumulative_offsets(offsets)
    o = offsets[S.LEFT_WRIST]
    expected_wrist = rest[S.LEFT_ELBOW] + torch.stack([-o[1], o[0], o[2]])
    assert torch.allclose(joints[S.LEFT_WRIST], expected_wrist, atol=1e-12)
    # The finger joint rides along with the wrist's rotation.
    m = offsets[S.LEFT_MIDDLE]
    assert torch.allclose(joints[S.LEFT_MIDDLE], expected_wrist + torch.stack([-m[1], m[0], m[2]]), atol=1e-12)
    assert torch.allclose(rot[S.LEFT_MIDDLE], rot[S.LEFT_WRIST])
    # Other limbs untouched.
    assert torch.allclose(joints[S.RIGHT_WRIST], rest[S.RIGHT_WRIST], atol=1e-12)

    # A root yaw of 180 degrees mirrors x and y of every joint about the root.
    local = torch.eye(3, dtype=torch.float64).repeat(22, 1, 1)
    local[0] = axis_angle_to_matrix(torch.tensor([0, 0, math.pi], dtype=torch.float64))
    _, joints = S.forward_kinematics(local, offsets, torch.tensor([0.5, 0.0, 0.9], dtype=torch.float64))
    expected = rest * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64) + torch.tensor([0.5, 0.0, 0.9],
                                                                                         dtype=torch.float64)
    assert torch.allclose(joints, expected, atol=1e-12)


def test_global_to_local_inverts_fk():
    g = torch.Generator().manual_seed(0)
    local = axis_angle_to_matrix(torch.randn(3, 5, 22, 3, generator=g, dtype=torch.float64))
    global_rot, _ = S.forward_kinematics(local, S.DEFAULT_REST_OFFSETS.double(), torch.zeros(3, 5, 3,
                                                                                              dtype=torch.float64))
    assert torch.allclose(S.global_to_local(global_rot[..., :22, :, :]), local, atol=1e-12)


def test_default_rest_skeleton_convention():
    rest = S.rest_pose_joints()
    assert rest[S.LEFT_HIP, 0] > 0.03 > -0.03 > rest[S.RIGHT_HIP, 0]  # left is +x
    assert rest[S.HEAD, 2] > 0.5 and rest[S.LEFT_ANKLE, 2] < -0.8  # z up
    assert rest[S.LEFT_FOOT, 1] < rest[S.LEFT_ANKLE, 1] - 0.1  # toes point along -y (facing -y)
    # Right-handed body: left x up = forward.
    lateral = rest[S.LEFT_HIP] - rest[S.RIGHT_HIP]
    up = rest[S.NECK] - rest[S.PELVIS]
    forward = torch.linalg.cross(lateral, up)
    assert forward[1] < 0
    # left/right symmetric
    mirrored = rest[[0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22]]
    assert torch.allclose(mirrored * torch.tensor([-1.0, 1, 1]), rest, atol=1e-6)


def test_fk_shape_errors():
    with pytest.raises(ValueError, match="local_rot"):
        S.forward_kinematics(torch.eye(3).expand(24, 3, 3), S.DEFAULT_REST_OFFSETS, torch.zeros(3))
    with pytest.raises(ValueError, match="rest_offsets"):
        S.forward_kinematics(torch.eye(3).expand(22, 3, 3), torch.zeros(22, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="global_rot"):
        S.global_to_local(torch.eye(3).expand(24, 3, 3))


def test_every_index_constant_names_its_joint():
    """``S.LEFT_SHOULDER`` etc. index the joint they are named after (the middle fingers: ``left_middle``)."""
    constants = {name: getattr(S, name) for name in S.__all__ if isinstance(getattr(S, name), int)
                 and name not in ("NUM_JOINTS", "NUM_ROT_JOINTS")}
    assert len(constants) >= 20
    for name, index in constants.items():
        assert S.JOINT_NAMES[index] == name.lower(), name
    assert [S.JOINT_NAMES[j] for j in S.HAND_JOINTS] == ["left_wrist", "right_wrist", "left_middle", "right_middle"]
    assert [S.JOINT_NAMES[j] for j in S.FOOT_JOINTS] == ["left_ankle", "right_ankle", "left_foot", "right_foot"]
