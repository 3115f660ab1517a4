import numpy as np
import pytest
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.body.smplx_body import SMPLX_JOINTS24, SMPLXBody, smplx_model_file

V, J = 10475, 55
SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
                 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
                 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53]


def fake_rest_joints() -> np.ndarray:
    """A 55-joint rest skeleton: our 24-joint rest pose for the body, fingers fanned out past the wrists."""
    body = S.rest_pose_joints().double().numpy()
    joints = np.zeros((J, 3))
    joints[:22] = body[:22]
    joints[22:25] = body[15] + [[0, -0.05, 0.0], [0.03, -0.08, 0.03], [-0.03, -0.08, 0.03]]
    for side, wrist, first in ((1.0, 20, 25), (-1.0, 21, 40)):
        for finger in range(5):
            for seg in range(3):
                j = first + 3 * finger + seg
                joints[j] = body[wrist] + [side * (0.09 + 0.03 * seg), 0.02 * (finger - 2), -0.01]
    return joints


@pytest.fixture(scope="module")
def model_folder(tmp_path_factory):
    """A fake SMPL-X model with the real file layout and 55-joint tree; every vertex rigidly bound to one joint."""
    rng = np.random.default_rng(0)
    joints = fake_rest_joints()
    owner = np.arange(V) % J
    v_template = joints[owner] + rng.normal(scale=0.01, size=(V, 3))
    regressor = np.zeros((J, V))
    regressor[owner, np.arange(V)] = 1.0
    regressor /= regressor.sum(1, keepdims=True)
    weights = np.zeros((V, J))
    weights[np.arange(V), owner] = 1.0
    kintree = np.stack([np.array(SMPLX_PARENTS), np.arange(J)]).astype(np.int64)
    kintree[0, 0] = -1
    shapedirs = np.zeros((V, 3, 20))
    shapedirs[:, 2, 0] = 0.01  # beta_0 lifts everything by 1 cm
    root = tmp_path_factory.mktemp("body_models")
    path = smplx_model_file(root, "neutral")
    path.parent.mkdir(parents=True)
    np.savez(path, v_template=v_template, f=np.arange(V - V % 3).reshape(-1, 3).astype(np.int64),
             J_regressor=regressor.astype(np.float32), weights=weights.astype(np.float32), kintree_table=kintree, shapedirs=shapedirs,
             posedirs=np.zeros((V, 3, 486), np.float32), hands_componentsl=np.eye(45), hands_componentsr=np.eye(45),
             hands_meanl=np.zeros(45), hands_meanr=np.zeros(45), lmk_faces_idx=np.arange(51, dtype=np.int64),
             lmk_bary_coords=np.full((51, 3), 1 / 3))
    return root, v_template, owner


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
    assert torch.allclose(ours, joints24, atol=1e-5)
    # and back: global rotations + root position -> the same SMPL-X inputs
    ro, pb, tr = body.pose_from_global(global_rot[:, :22], ours[:, 0])
    assert torch.allclose(body(ro, pb, tr), body(root_orient, pose_body, trans), atol=1e-4)


def test_input_errors(body):
    with pytest.raises(ValueError, match="pose_body"):
        body(torch.zeros(2, 3), torch.zeros(2, 60), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="betas: this SMPL-X model uses 10"):
        body(torch.zeros(2, 3), torch.zeros(2, 63), torch.zeros(2, 3), torch.zeros(2, 16))
