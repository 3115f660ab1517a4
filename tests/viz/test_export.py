"""Export: canonical -> world conversion, the npz payload, atomic npz / PLY writing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix, rotation_z
from mamihoi.body.skeleton import DEFAULT_REST_OFFSETS, forward_kinematics
from mamihoi.format.batch import HOIMotion
from mamihoi.data.windows import rotations_to_canonical, to_canonical
from mamihoi.viz import export
from mamihoi.viz.export import (
    NPZ_KEYS, motion_to_world, object_vertices, sequence_arrays, write_npz, write_ply_sequence,
)


def _world_motion(batch: int, frames: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A kinematically consistent world-frame motion (joints from FK of random local rotations)."""
    g = torch.Generator().manual_seed(seed)
    local = axis_angle_to_matrix(torch.randn(batch, frames, 22, 3, generator=g) * 0.4)
    root = torch.randn(batch, frames, 3, generator=g) + torch.tensor([0.0, 0.0, 1.0])
    global_rot, joints = forward_kinematics(local, DEFAULT_REST_OFFSETS, root)
    return {
        "joints": joints, "joint_rot": global_rot[..., :22, :, :],
        "object_com": torch.randn(batch, frames, 3, generator=g),
        "object_rot": axis_angle_to_matrix(torch.randn(batch, frames, 3, generator=g)),
        "contacts": (torch.rand(batch, frames, 4, generator=g) > 0.5).float(),
    }


def _canonical(world: dict[str, torch.Tensor], canon_rot: torch.Tensor, canon_trans: torch.Tensor,
               mask: torch.Tensor) -> HOIMotion:
    batch = canon_rot.shape[0]
    return HOIMotion(
        joints=to_canonical(world["joints"], canon_rot, canon_trans),
        joint_rot=rotations_to_canonical(world["joint_rot"], canon_rot),
        object_com=to_canonical(world["object_com"], canon_rot, canon_trans),
        object_rot=rotations_to_canonical(world["object_rot"], canon_rot),
        contacts=world["contacts"], mask=mask, object_index=torch.zeros(batch, dtype=torch.long),
        object_scale=torch.full((batch,), 0.9),
    )


def _transform(batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    angles = torch.linspace(-2.0, 2.5, batch)
    return rotation_z(angles), torch.stack([torch.linspace(-1, 1, batch), torch.linspace(2, 0, batch),
                                            torch.zeros(batch)], dim=-1)


def test_motion_to_world_inverts_canonicalisation_and_gives_smpl_pose() -> None:
    world = _world_motion(2, 6)
    canon_rot, canon_trans = _transform(2)
    motion = _canonical(world, canon_rot, canon_trans, torch.ones(2, 6, dtype=torch.bool))
    out = motion_to_world(motion, canon_rot, canon_trans)
    for key, ref in (("global_jpos", "joints"), ("joint_rot", "joint_rot"), ("obj_com", "object_com"),
                     ("obj_rot", "object_rot")):
        assert_rounding_close(out[key], world[ref], n=2 * 3 + 2, msg=key)  # float32 to canonical and back
    # root_orient + pose_body (axis-angle, SMPL order) drive FK back to the exported joints
    local = axis_angle_to_matrix(torch.cat([out["root_orient"][..., None, :],
                                            out["pose_body"].reshape(2, 6, 21, 3)], dim=-2))
    _, joints = forward_kinematics(local, DEFAULT_REST_OFFSETS, out["global_jpos"][..., 0, :])
    torch.testing.assert_close(joints, out["global_jpos"], atol=1e-4, rtol=0)


def _prediction_output(lengths: list[int], frames: int = 10) -> dict:
    batch = len(lengths)
    canon_rot, canon_trans = _transform(batch)
    mask = torch.arange(frames)[None] < torch.tensor(lengths)[:, None]
    prediction = _canonical(_world_motion(batch, frames, 1), canon_rot, canon_trans, mask)
    target = _canonical(_world_motion(batch, frames, 2), canon_rot, canon_trans, mask)
    given = torch.zeros(batch, frames, 220, dtype=torch.bool)
    given[:, 0, :216] = True
    given[:, 4, 0:2] = True
    for b, length in enumerate(lengths):
        given[b, length - 1, 0:3] = True
    waypoints = torch.randn(batch, frames, 220) * given
    return {
        "prediction": prediction, "target": target, "sample": torch.zeros(batch, frames, 220),
        "batch": {"seq_name": [f"sub16_box_{b:03d}" for b in range(batch)], "text": ["Lift the box."] * batch,
                  "object_name": ["box"] * batch, "canon_rot": canon_rot, "canon_trans": canon_trans,
                  "window_start": torch.tensor([0, 30][:batch]), "lengths": torch.tensor(lengths),
                  "rest_offsets": DEFAULT_REST_OFFSETS.expand(batch, 24, 3), "waypoints": waypoints, "waypoint_mask": given,
                  "object_index": torch.zeros(batch, dtype=torch.long), "object_scale": torch.full((batch,), 0.9)},
        "sampler": {"sampler": "dpmpp", "steps": 10}, "seed": 7,
    }


def test_sequence_arrays_keys_shapes_and_waypoints() -> None:
    output = _prediction_output([10, 7])
    arrays = sequence_arrays(output, 1)
    assert tuple(arrays) == NPZ_KEYS
    assert arrays["global_jpos"].shape == (7, 24, 3) and arrays["gt_global_jpos"].shape == (7, 24, 3)
    assert arrays["pose_body"].shape == (7, 63) and arrays["obj_rot"].shape == (7, 3, 3)
    assert str(arrays["seq_name"]) == "sub16_box_001" and int(arrays["window_start"]) == 30
    assert arrays["waypoint_frames"].tolist() == [0, 4, 6]
    # x, y given at frame 4 only: z is NaN there and given (finite) at the first and last frames
    assert np.isnan(arrays["waypoints"][1, 2]) and np.isfinite(arrays["waypoints"][[0, 2], 2]).all()
    # the given canonical COM maps to the world like the object's own COM
    meta = output["batch"]
    expected = export.from_canonical(meta["waypoints"][1, [0, 6], 0:3][None], meta["canon_rot"][1:2],
                                     meta["canon_trans"][1:2])[0]
    np.testing.assert_allclose(arrays["waypoints"][[0, 2]], expected.numpy(), atol=1e-5)
    sampler = __import__("json").loads(str(arrays["sampler"]))
    assert sampler == {"sampler": "dpmpp", "steps": 10, "seed": 7}


def test_each_npz_key_holds_its_own_tensor() -> None:
    """By value, which tensor lands in which key: the prediction's world motion in the plain keys, the target's in
    the ``gt_`` keys, both cut to the sample's length, and the sample's own (not sample 0's) per-window values."""
    output = _prediction_output([10, 7])
    output["batch"]["object_scale"] = torch.tensor([0.9, 1.1])
    arrays = sequence_arrays(output, 1)
    canon_rot, canon_trans = _transform(2)
    for prefix, seed in (("", 1), ("gt_", 2)):  # _prediction_output: prediction from seed 1, target from seed 2
        world = _world_motion(2, 10, seed)
        for key, source in (("global_jpos", "joints"), ("joint_rot", "joint_rot"), ("obj_com", "object_com"),
                            ("obj_rot", "object_rot"), ("contacts", "contacts")):
            np.testing.assert_allclose(arrays[prefix + key], world[source][1, :7].numpy(), atol=1e-5,
                                       err_msg=prefix + key)
    np.testing.assert_allclose(arrays["canon_rot"], canon_rot[1].numpy())
    np.testing.assert_allclose(arrays["canon_trans"], canon_trans[1].numpy())
    assert float(arrays["obj_scale"]) == pytest.approx(1.1)
    np.testing.assert_array_equal(arrays["rest_offsets"], DEFAULT_REST_OFFSETS.numpy())
    assert (str(arrays["text"]), str(arrays["object_name"]), int(arrays["fps"])) == ("Lift the box.", "box", 30)


def test_write_npz_round_trip(tmp_path) -> None:
    """Every key reads back the array written under it (names, dtypes and values)."""
    arrays = sequence_arrays(_prediction_output([10]), 0)
    path = write_npz(tmp_path / "out" / "seq.npz", arrays)
    loaded = np.load(path)
    assert set(loaded.files) == set(NPZ_KEYS)
    for key in NPZ_KEYS:
        assert loaded[key].dtype == arrays[key].dtype, key
        np.testing.assert_array_equal(loaded[key], arrays[key], err_msg=key)
    assert oct(path.stat().st_mode & 0o777) != oct(0o600)  # not mkstemp's private mode


def test_write_npz_failure_leaves_old_file_and_no_temporaries(tmp_path, monkeypatch) -> None:
    path = tmp_path / "seq.npz"
    path.write_bytes(b"previous")

    def broken(handle, **arrays):
        handle.write(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(KeyboardInterrupt):
        write_npz(path, {"a": np.zeros(3)})
    assert path.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.npz"]


def test_the_removed_atomic_path_names_its_replacement() -> None:
    """``atomic_path`` left the public API (an unused wrapper of ``mamihoi._io.temporary_sibling``)."""
    assert "atomic_path" not in export.__all__
    with pytest.raises(ImportError, match=r"atomic_path moved to mamihoi\._io\.temporary_sibling"):
        from mamihoi.viz.export import atomic_path  # noqa: F401
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        export.nonexistent


def test_object_vertices_pose_the_centred_rest_mesh() -> None:
    rest = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2]]) + 5.0  # mean (5.5, 5.5, 5.5)
    rot = np.stack([np.eye(3), np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])])
    com = np.array([[1.0, 2, 3], [0, 0, 0]])
    verts = object_vertices(rest, com, rot, 0.5)
    np.testing.assert_allclose(verts.mean(axis=1), com, atol=1e-6)
    np.testing.assert_allclose(verts[0, 1], [1.0 + 0.5 * 1.5, 2 - 0.25, 3 - 0.25], atol=1e-6)
    np.testing.assert_allclose(verts[1, 1], [0.25, 0.75, -0.25], atol=1e-6)  # rotated 90 degrees about z


def test_write_ply_sequence_every_nth_frame(tmp_path) -> None:
    import trimesh

    box = trimesh.creation.box()
    verts = np.stack([np.asarray(box.vertices) + t for t in range(5)]).astype(np.float32)
    folder = write_ply_sequence(tmp_path / "seq_ply", verts, np.asarray(box.faces), every=2)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["frame_0000.ply", "frame_0002.ply", "frame_0004.ply"]
    mesh = trimesh.load(folder / "frame_0004.ply", process=False)
    np.testing.assert_allclose(np.asarray(mesh.vertices), verts[4], atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq_ply"]


def test_write_ply_sequence_failure_leaves_nothing(tmp_path, monkeypatch) -> None:
    import trimesh

    calls = []

    def export_then_fail(self, file_obj=None, **kwargs):
        calls.append(file_obj)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return original(self, file_obj, **kwargs)

    original = trimesh.Trimesh.export
    monkeypatch.setattr(trimesh.Trimesh, "export", export_then_fail)
    box = trimesh.creation.box()
    with pytest.raises(RuntimeError, match="disk full"):
        write_ply_sequence(tmp_path / "seq_ply", np.stack([box.vertices] * 3), box.faces)
    assert list(tmp_path.iterdir()) == []
    assert math.isclose(len(calls), 2)
