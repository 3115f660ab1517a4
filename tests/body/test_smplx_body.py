import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body import skeleton as S
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.body.smplx_body import SMPLX_JOINTS24, SMPLXBody, smplx_model_file

V, J = 10475, 55


@pytest.fixture(scope="module")
def model_folder(fake_smplx):
    """The fake SMPL-X model of tests/conftest.py: real file layout and 55-joint tree, each vertex bound to one
    joint."""
    return fake_smplx


@pytest.fixture(scope="module")
def body(model_folder):
    return SMPLXBody(model_folder[0], batch_size=4, num_betas=16)


def test_missing_files_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"smplx/SMPLX_NEUTRAL\.npz.*smpl-x\.is\.tue\.mpg\.de"):
        SMPLXBody(tmp_path)
    with pytest.raises(ValueError, match="gender"):
        SMPLXBody(tmp_path, gender="other")


def test_vertex_sets_from_skinning_weights(body, model_folder):
    _, _, owner = model_folder
    left = set([20, *range(25, 40)])
    assert set(owner[body.left_hand_ids.numpy()]) == left
    assert np.array_equal(body.left_hand_ids.numpy(), np.nonzero(np.isin(owner, list(left)))[0])
    assert set(owner[body.right_hand_ids.numpy()]) == set([21, *range(40, 55)])
    assert set(owner[body.left_foot_ids.numpy()]) == {7, 10} and set(owner[body.right_foot_ids.numpy()]) == {8, 11}
    assert body.num_betas == 10  # the fake file has 20 shape directions: smplx uses 10 shape + 10 expression


def test_zero_pose_and_elbow_rotation_are_analytic(body, model_folder):
    _, v_template, _ = model_folder
    B = 6  # not a multiple of batch_size=4: chunking + padding
    trans = torch.randn(B, 3, generator=torch.Generator().manual_seed(0))
    zeros = torch.zeros(B, 3)
    verts = body(zeros, torch.zeros(B, 63), trans)
    assert verts.shape == (B, V, 3)
    assert torch.allclose(verts, torch.from_numpy(v_template).float() + trans[:, None], atol=1e-5)
    betas = torch.zeros(B, 10)
    betas[:, 0] = 2.0
    lifted = body(zeros, torch.zeros(B, 63), trans, betas)
    assert torch.allclose(lifted[..., 2] - verts[..., 2], torch.full((B, V), 0.02), atol=1e-5)

    # Bend the left elbow (SMPL-X joint 18 = pose_body entry 17): hand vertices turn rigidly about the elbow.
    pose = torch.zeros(1, 63)
    pose[0, 17 * 3 + 2] = 1.2
    hands = body.hand_points(torch.zeros(1, 3), pose, torch.zeros(1, 3))
    rest_hands = body.hand_points(torch.zeros(1, 3), torch.zeros(1, 63), torch.zeros(1, 3))
    elbow = body.rest_joints()[18]
    rot = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 1.2]))
    assert hands.shape == (1, 2, len(body.left_hand_ids), 3)
    assert torch.allclose(hands[0, 0], (rest_hands[0, 0] - elbow) @ rot.T + elbow, atol=1e-5)
    assert torch.allclose(hands[0, 1], rest_hands[0, 1], atol=1e-6)  # right hand untouched
    assert body.foot_points(torch.zeros(2, 3), torch.zeros(2, 63), torch.zeros(2, 3)).shape[:2] == (2, 2)


def test_our_fk_matches_smplx_joints(body):
    g = torch.Generator().manual_seed(1)
    root_orient = 0.5 * torch.randn(3, 3, generator=g)
    pose_body = 0.3 * torch.randn(3, 63, generator=g)
    trans = torch.randn(3, 3, generator=g)
    _, joints24 = body.vertices_and_joints(root_orient, pose_body, trans)
    rest = body.rest_joints()[list(SMPLX_JOINTS24)]
    parents = torch.tensor([0, *S.PARENTS[1:]])
    offsets = rest - rest[parents]
    local = axis_angle_to_matrix(torch.cat([root_orient[:, None], pose_body.reshape(3, 21, 3)], dim=1))
    global_rot, ours = S.forward_kinematics(local, offsets, trans + rest[0])
    # our FK chain against smplx's (linear blend skinning): 3-term products along <= 24 joints, each side
    assert_rounding_close(ours, joints24, n=2 * 3 * 2 * 24)
    # and back: global rotations + root position -> the same SMPL-X inputs
    ro, pb, tr = body.pose_from_global(global_rot[:, :22], ours[:, 0])
    assert torch.allclose(body(ro, pb, tr), body(root_orient, pose_body, trans), atol=1e-4)


def test_input_errors(body):
    with pytest.raises(ValueError, match="pose_body"):
        body(torch.zeros(2, 3), torch.zeros(2, 60), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="betas: this SMPL-X model uses 10"):
        body(torch.zeros(2, 3), torch.zeros(2, 63), torch.zeros(2, 3), torch.zeros(2, 16))
