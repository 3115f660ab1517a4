"""Window slicing, canonicalisation, features against slow references, masks and statistics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d, rotation_z
from mamihoi.body.skeleton import LEFT_HIP, forward_kinematics
from mamihoi.data.fullbody import read_fullbody
from mamihoi.data.objects import load_object_mesh
from mamihoi.format.representation import FEATURE_DIM, MinMaxStats, unpack_features
from mamihoi.data.windows import (
    WindowConfig,
    canonical_transform,
    compute_frames,
    from_canonical,
    gather_windows,
    make_window_index,
    padding_mask,
    rotations_from_canonical,
    rotations_to_canonical,
    to_canonical,
    waypoint_mask,
    window_starts,
    window_stats,
)


def _reference_starts(lengths, W, stride, min_len, tail, train, full_test):
    out = []
    for s, L in enumerate(lengths):
        if L < min_len:
            continue
        if not train:
            if L >= W or not full_test:  # chois_release filter_out_short_sequences: full windows starting at 0
                out.append((s, 0, min(L, W)))
            continue
        start = 0
        while start < L:
            n = min(W, L - start)
            full_ok = tail or L < W and start == 0 or n == W
            if n >= min_len and full_ok:
                out.append((s, start, n))
            start += stride
    return out


@pytest.mark.parametrize("full_test", [True, False])
@pytest.mark.parametrize("tail", [True, False])
@pytest.mark.parametrize("train", [True, False])
def test_window_starts_match_reference(tail, train, full_test):
    lengths = [150, 95, 300, 30, 29, 120, 121]
    cfg = WindowConfig(window=120, stride=30, min_length=30, tail_windows=tail, full_test_windows=full_test)
    got = list(zip(*(a.tolist() for a in window_starts(lengths, cfg, train=train))))
    assert got == _reference_starts(lengths, 120, 30, 30, tail, train, full_test)


def test_release_training_windows_with_min_length_one():
    """chois_release ``cal_normalize_data_input``: starts every window // 4 frames while start < T (its ``< 30``
    test compares unclipped indices and never fires), so the tail windows run down to one frame."""
    lengths = [150, 95, 121]
    expected = [(s, a, min(120, L - a)) for s, L in enumerate(lengths) for a in range(0, L, 30)]
    cfg = WindowConfig(min_length=1)
    assert list(zip(*(a.tolist() for a in window_starts(lengths, cfg, train=True)))) == expected


def test_window_starts_known_values():
    seq, start, length = window_starts([150], WindowConfig(), train=True)
    assert start.tolist() == [0, 30, 60, 90, 120] and length.tolist() == [120, 120, 90, 60, 30]


def test_canonical_transform_properties_and_round_trip():
    g = torch.Generator().manual_seed(0)
    joints0 = torch.randn(5, 24, 3, generator=g, dtype=torch.float64)
    rot, trans = canonical_transform(joints0, heading="left_hip")
    canon = to_canonical(joints0, rot, trans)
    torch.testing.assert_close(canon[:, 0, :2], torch.zeros(5, 2, dtype=torch.float64))
    torch.testing.assert_close(canon[:, 0, 2], joints0[:, 0, 2])  # z kept
    direction = canon[:, LEFT_HIP] - canon[:, 0]
    torch.testing.assert_close(direction[:, 1], torch.zeros(5, dtype=torch.float64), atol=1e-12, rtol=0)
    assert (direction[:, 0] > 0).all()
    torch.testing.assert_close(rot[:, 2], torch.tensor([0.0, 0, 1], dtype=torch.float64).expand(5, 3))
    points = torch.randn(5, 7, 24, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(from_canonical(to_canonical(points, rot, trans), rot, trans), points)
    rots = axis_angle_to_matrix(torch.randn(5, 7, 3, generator=g, dtype=torch.float64))
    torch.testing.assert_close(rotations_from_canonical(rotations_to_canonical(rots, rot), rot), rots)


def test_canonical_transform_known_rotation():
    joints0 = torch.zeros(1, 24, 3)
    joints0[0, 0] = torch.tensor([1.0, 2.0, 0.9])
    joints0[0, LEFT_HIP] = torch.tensor([1.0, 3.0, 0.9])  # left hip along +y -> rotate by -90 degrees
    rot, trans = canonical_transform(joints0, heading="left_hip")
    torch.testing.assert_close(rot[0], rotation_z(torch.tensor(-np.pi / 2)), atol=1e-6, rtol=0)
    torch.testing.assert_close(trans[0], torch.tensor([-2.0, 1.0, 0.0]), atol=1e-6, rtol=0)


@pytest.fixture
def fb_windows(fb_dataset):
    root, _ = fb_dataset
    data = read_fullbody(root)
    records = data.splits["train"]
    meshes = {n: load_object_mesh(root, n) for n in data.object_names}
    means = {n: torch.tensor(m.vertices.mean(0)) for n, m in meshes.items()}
    store = compute_frames(records, means)
    index = make_window_index(store, WindowConfig(), train=True,
                              trans2joint=torch.from_numpy(np.stack([r.trans2joint for r in records])))
    return records, meshes, store, index


def test_frames_root_and_com_are_exact(fb_windows):
    records, meshes, store, _ = fb_windows
    rec = records[0]
    first = int(store.seq_offset[0])
    joints = store.joints[first:first + rec.num_frames].double()
    # the float32 store against float64 here
    assert_rounding_close(joints[:, 0], torch.from_numpy(rec.trans - rec.trans2joint), n=2, dtype=torch.float32)
    vertices = np.asarray(meshes[rec.object_name].vertices)
    posed = rec.obj_scale * np.einsum("tij,vj->tvi", rec.obj_rot, vertices) + rec.obj_trans[:, None]
    # the store poses the vertex mean (3-term rotation, scale, shift); here the mean of the posed vertices
    assert_rounding_close(store.object_com[first:first + rec.num_frames].double(), posed.mean(1),
                          n=len(vertices) + 3 + 2, dtype=torch.float32)


def test_gathered_features_match_slow_reference(fb_windows):
    records, _, store, index = fb_windows
    W = 120
    out = gather_windows(store, index, window=W)
    assert out["features"].shape == (len(index), W, FEATURE_DIM)
    for w in (0, 3, len(index) - 1):  # full and padded windows
        s, start, n = int(index.seq_index[w]), int(index.start[w]), int(index.length[w])
        rec = records[s]
        frames = slice(start, start + n)
        local = axis_angle_to_matrix(torch.from_numpy(
            np.concatenate([rec.root_orient, rec.pose_body], 1)[frames]).reshape(n, 22, 3))
        root = torch.from_numpy(rec.trans - rec.trans2joint)[frames]
        glob, joints = forward_kinematics(local, torch.from_numpy(rec.rest_offsets), root)
        R, c = index.canon_rot[w].double(), index.canon_trans[w].double()
        parts = unpack_features(out["features"][w].double())
        # float32 features against float64 forward kinematics (3-term products along <= 24 joints, positions
        # and rotations) and the canonical transform (3-term products, a shift)
        fk = 3 * 2 * 24
        assert_rounding_close(parts["joints"][:n], joints @ R.T + c, n=fk + 3 + 1, dtype=torch.float32)
        assert_rounding_close(parts["joint_rot6d"][:n], matrix_to_rot6d(R @ glob[:, :22]), n=fk + 3,
                              dtype=torch.float32)
        obj_canon = R @ torch.from_numpy(rec.obj_rot[frames])
        assert_rounding_close(parts["object_rot_rel"][:n] @ out["obj_rot_ref"][w].double(), obj_canon, n=3 * 3,
                              dtype=torch.float32)
        torch.testing.assert_close(parts["object_rot_rel"][0], torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0)
        torch.testing.assert_close(parts["contacts"][:n], torch.from_numpy(rec.contacts[frames]).double())
        torch.testing.assert_close(out["object_com0"][w].double(), parts["object_com"][0])
        assert out["mask"][w].sum() == n
        assert (out["features"][w, n:] == 0).all()
        # release canonical frame: the frame-0 translation (root joint + trans2joint) at x = y = 0
        torch.testing.assert_close(parts["joints"][0, 0, :2], -torch.from_numpy(rec.trans2joint[:2]), atol=1e-5,
                                   rtol=0)


def test_window_stats_match_reference(fb_windows):
    _, _, store, index = fb_windows
    out = gather_windows(store, index, window=120)
    reference = MinMaxStats.from_features(out["features"], out["mask"])
    stats = window_stats(store, index, window=120, chunk=3)  # several chunks
    torch.testing.assert_close(stats.min, reference.min)
    torch.testing.assert_close(stats.max, reference.max)


def test_padding_mask():
    assert padding_mask(torch.tensor([3, 1]), 4).tolist() == [[True, True, True, False], [True, False, False, False]]


def test_waypoint_mask_exact():
    W = 120
    lengths = torch.tensor([120, 90, 59, 30])
    mask = waypoint_mask(lengths, W)
    expected = torch.zeros(4, W, FEATURE_DIM, dtype=torch.bool)
    for n, L in enumerate(lengths.tolist()):
        expected[n, 0, :216] = True          # frame 0: object 12 + human 204
        for f in (29, 59, 89):
            if f < L - 1:
                expected[n, f, 0:2] = True   # COM x, y
        expected[n, L - 1, 0:3] = True       # last valid frame: COM x, y, z
    assert torch.equal(mask, expected)
    assert not mask[..., 216:].any()  # contacts never given
    assert mask[0].sum() == 216 + 2 * 3 + 3
    assert mask[1].sum() == 216 + 2 * 2 + 3  # frame 89 is the last frame: x, y, z once
    assert mask[3].sum() == 216 + 3


def test_window_config_validation():
    with pytest.raises(ValueError, match="min_length"):
        WindowConfig(window=120, min_length=200)
    with pytest.raises(ValueError, match="waypoint_frames"):
        WindowConfig(window=60, waypoint_frames=(29, 59, 89))
    with pytest.raises(ValueError, match="waypoint frame 130"):
        waypoint_mask(torch.tensor([120]), 120, (130,))


# --- the release's canonical frame, re-derived from lijiaman/chois_release --------------------------------------
def _quat_between(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Shortest-arc quaternion (w, x, y, z) taking x onto y, as ``manip/lafan1/utils.py`` ``quat_between``
    builds it: ``[sqrt(|x|^2 |y|^2) + x.y, x cross y]``, normalised."""
    w = np.sqrt((x ** 2).sum(-1) * (y ** 2).sum(-1)) + (x * y).sum(-1)
    q = np.concatenate([w[..., None], np.cross(x, y)], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v [..., 3]`` by unit quaternions ``q [..., 4]`` (w, x, y, z): ``v + 2 w (u x v) + 2 u x (u x v)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _release_canonical(joints: np.ndarray, root_rot0: np.ndarray, trans2joint: np.ndarray,
                       points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """chois_release ``rotate_at_frame_w_obj(..., floor_z=True)`` followed by ``process_window_data``.

    The release runs FK with the root at ``trans`` (= root joint + trans2joint), rotates everything by the inverse
    of ``yrot`` (the quaternion from e_x to the xy-projected ``R_root e_x`` of frame 0), moves the object with
    ``+ trans2joint`` / ``- trans2joint`` around that rotation, then subtracts the frame-0 root translation's x, y.
    Returns the canonical joints and object points.
    """
    forward = np.array([1.0, 1.0, 0.0]) * (root_rot0 @ np.array([1.0, 0.0, 0.0]))
    forward = forward / np.linalg.norm(forward)
    yrot_inv = _quat_between(np.array([1.0, 0.0, 0.0]), forward) * np.array([1.0, -1.0, -1.0, -1.0])
    global_x = joints + trans2joint  # FK positions with the root at `trans`
    new_x = _quat_apply(yrot_inv, global_x)
    new_points = _quat_apply(yrot_inv, points + trans2joint) - trans2joint
    move = new_x[0, 0].copy()
    move[2] = 0.0
    new_joints = new_x - move - trans2joint  # root joint = root translation - trans2joint
    return new_joints, new_points - move


def test_root_x_canonical_frame_equals_the_release(fb_windows):
    records, _, store, index = fb_windows
    out = gather_windows(store, index, window=120)
    for w in (0, 2, len(index) - 1):
        s, start, n = int(index.seq_index[w]), int(index.start[w]), int(index.length[w])
        rec = records[s]
        frames = slice(start, start + n)
        local = axis_angle_to_matrix(torch.from_numpy(
            np.concatenate([rec.root_orient, rec.pose_body], 1)[frames]).reshape(n, 22, 3))
        _, joints = forward_kinematics(local, torch.from_numpy(rec.rest_offsets),
                                       torch.from_numpy(rec.trans - rec.trans2joint)[frames])
        com = store.object_com[store.seq_offset[s] + start:store.seq_offset[s] + start + n].double().numpy()
        want_joints, want_com = _release_canonical(joints.numpy(), local[0, 0].numpy(), rec.trans2joint, com)
        parts = unpack_features(out["features"][w].double())
        # float32 features against the release's steps in float64: forward kinematics, the canonical transform
        assert_rounding_close(parts["joints"][:n], want_joints, n=3 * 2 * 24 + 3 + 3, dtype=torch.float32)
        assert_rounding_close(parts["object_com"][:n], want_com, n=3 + 3, dtype=torch.float32)


def test_root_x_and_left_hip_headings_differ_on_a_turned_pelvis():
    """The two rules agree only when the pelvis x-axis points at the left hip; twist the pelvis by 20 degrees."""
    joints0 = torch.zeros(1, 24, 3, dtype=torch.float64)
    joints0[0, LEFT_HIP] = torch.tensor([0.1, 0.0, 0.0], dtype=torch.float64)
    twist = rotation_z(torch.tensor(np.deg2rad(20.0), dtype=torch.float64))
    six = matrix_to_rot6d(twist)[None]
    t2j = torch.tensor([[0.01, 0.3, 0.0]], dtype=torch.float64)
    rot_x, trans_x = canonical_transform(joints0, six, t2j)
    rot_h, _ = canonical_transform(joints0, heading="left_hip")
    torch.testing.assert_close(rot_x[0], twist.T)
    torch.testing.assert_close(rot_h[0], torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(trans_x[0], torch.tensor([-0.01, -0.3, 0.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="root_rot6d0"):
        canonical_transform(joints0)
