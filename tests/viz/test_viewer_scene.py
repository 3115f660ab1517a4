"""The viewer's scene as data (no viser, no browser): which nodes, their per-frame values, contact colours,
the ground truth's offset, and loading results from npz / folders / PLY frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mamihoi.body.skeleton import PARENTS
from mamihoi.viz.export import object_vertices, write_npz, write_ply_sequence
from mamihoi.viz.layout import CONTACT_COLOUR, CONTACT_JOINTS, FREE_COLOUR
from mamihoi.viz.viewer_data import ViewerMotion, ViewerResult, load_result
from mamihoi.viz.viewer_scene import (
    GROUND_TRUTH_PALETTE, SAMPLE_PALETTE, build_scene, contact_colours, ground_truth_offset, rgb8,
)

FRAMES = 24  # frames of the conftest result


def _nodes(result, **kwargs):
    return {node.name: node for node in build_scene(result, **kwargs)}


def test_node_set_with_and_without_ground_truth_and_mesh(result, make_result) -> None:
    per_group = ["", "/body/bones", "/body/joints", "/body/contacts", "/object", "/waypoints/xyz", "/waypoints/xy"]
    nodes = _nodes(result)
    expected = {"/floor", "/labels/sample", "/labels/ground_truth"}
    expected |= {g + n for g in ("/sample", "/ground_truth") for n in per_group}
    assert set(nodes) == expected
    assert [n for n, node in nodes.items() if not node.timeline] == ["/floor", "/labels/sample",
                                                                       "/labels/ground_truth"]
    assert nodes["/sample/object"].kind == "mesh_simple"

    bare = _nodes(make_result(ground_truth=False, mesh=False))
    assert not any(name.startswith("/ground_truth") for name in bare) and len(bare) == 1 + 1 + len(per_group)
    assert bare["/sample/object"].kind == "frame"  # no mesh: an axes frame at the object centre


def test_per_frame_values_equal_the_input(result) -> None:
    nodes = _nodes(result)
    for group, motion in (("/sample", result.sample), ("/ground_truth", result.ground_truth)):
        bones = nodes[f"{group}/body/bones"].frames["points"]
        assert bones.shape == (FRAMES, 23, 2, 3)
        for k, child in enumerate(range(1, 24)):  # bone k joins joint k+1 to its parent
            assert np.array_equal(bones[:, k, 0], motion.joints[:, PARENTS[child]])
            assert np.array_equal(bones[:, k, 1], motion.joints[:, child])
        assert np.array_equal(nodes[f"{group}/body/joints"].frames["points"], motion.joints)
        assert np.array_equal(nodes[f"{group}/body/contacts"].frames["points"], motion.joints[:, list(CONTACT_JOINTS)])
        obj = nodes[f"{group}/object"]
        assert np.array_equal(obj.frames["position"], motion.obj_com)
        # wxyz back to matrices with scipy (scalar-last quaternions): the object's rotation of every frame
        wxyz = obj.frames["wxyz"].astype(np.float64)
        back = Rotation.from_quat(np.roll(wxyz, -1, axis=1)).as_matrix()
        assert np.allclose(back, motion.obj_rot, atol=1e-6)
        assert np.array_equal(obj.create["position"], motion.obj_com[0])
    # the mesh is centred on its vertex mean and scaled (vertices were shifted by +5 m)
    local = nodes["/sample/object"].create["vertices"]
    assert np.allclose(local.mean(axis=0), 0.0, atol=1e-6)
    assert np.allclose(np.ptp(local, axis=0), [0.4, 0.3, 0.5], atol=1e-6)


def test_contact_flags_to_colours() -> None:
    contacts = np.array([[0.9, 0.5, 0.2, np.nan], [0.51, 0.0, 1.0, 0.7]])
    colours, flags = contact_colours(contacts, 2)
    assert flags.tolist() == [[True, False, False, False], [True, False, True, True]]
    green, grey = np.array(rgb8(CONTACT_COLOUR)), np.array(rgb8(FREE_COLOUR))
    assert np.array_equal(colours[flags], np.broadcast_to(green, (int(flags.sum()), 3)))
    assert np.array_equal(colours[~flags], np.broadcast_to(grey, (int((~flags).sum()), 3)))
    assert np.array_equal(contact_colours(None, 3)[0], np.broadcast_to(grey, (3, 4, 3)))


def test_contact_node_colours_follow_the_channels(result) -> None:
    colours = _nodes(result)["/sample/body/contacts"].frames["colors"]
    green, grey = rgb8(CONTACT_COLOUR), rgb8(FREE_COLOUR)
    assert tuple(colours[9, 0]) == grey and tuple(colours[10, 0]) == green  # left hand touches from frame 10
    assert all(tuple(c) == grey for c in colours[:, 3])  # right foot at 0.3: never in contact


def test_ground_truth_beside_the_sample_in_its_own_colours(result) -> None:
    nodes = _nodes(result)
    offset = nodes["/ground_truth"].create["position"]
    assert np.array_equal(offset, ground_truth_offset(result)) and offset[0] == 0 and offset[2] == 0
    # every point of the shifted ground truth lies beyond the sample's y range
    sample_y = max(result.sample.joints[..., 1].max(), result.sample.obj_com[:, 1].max() + 0.32)
    truth_y = min(result.ground_truth.joints[..., 1].min(), result.ground_truth.obj_com[:, 1].min() - 0.32)
    assert truth_y + offset[1] > sample_y
    assert nodes["/ground_truth/object"].create["color"] == rgb8(GROUND_TRUTH_PALETTE.object)
    assert nodes["/sample/object"].create["color"] == rgb8(SAMPLE_PALETTE.object)
    left_sample = nodes["/sample/body/bones"].create["colors"]
    left_truth = nodes["/ground_truth/body/bones"].create["colors"]
    assert not np.array_equal(left_sample, left_truth)


def test_smplx_mesh_replaces_the_skeleton(result) -> None:
    vertices = np.random.default_rng(0).normal(size=(FRAMES, 30, 3)).astype(np.float32)
    faces = np.arange(30).reshape(10, 3)
    nodes = _nodes(result, body_meshes={"/sample": (vertices, faces)})
    assert "/sample/body/mesh" in nodes and "/sample/body/bones" not in nodes and "/sample/body/joints" not in nodes
    assert np.array_equal(nodes["/sample/body/mesh"].frames["vertices"], vertices)
    assert "/ground_truth/body/bones" in nodes  # no mesh given for it: skeleton


def test_results_folder_npz_and_ply_frames_round_trip(tmp_path, make_result) -> None:
    import trimesh

    truth = make_result()
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.5))
    rest = np.asarray(box.vertices) + [2.0, 1.0, 0.0]
    arrays = {"seq_name": np.array("sub1_box_0"), "text": np.array("push"), "object_name": np.array("box"),
              "global_jpos": truth.sample.joints, "obj_com": truth.sample.obj_com, "obj_rot": truth.sample.obj_rot,
              "contacts": truth.sample.contacts, "gt_global_jpos": truth.ground_truth.joints,
              "gt_obj_com": truth.ground_truth.obj_com, "gt_obj_rot": truth.ground_truth.obj_rot,
              "waypoints": truth.waypoints, "waypoint_frames": truth.waypoint_frames, "obj_scale": np.array(0.8),
              "fps": np.array(30)}
    write_npz(tmp_path / "b_seq.npz", arrays)
    write_npz(tmp_path / "a_seq.npz", {**arrays, "seq_name": np.array("a")})
    posed = object_vertices(rest, truth.sample.obj_com, truth.sample.obj_rot, 0.8)
    write_ply_sequence(tmp_path / "b_seq_ply", posed, np.asarray(box.faces), every=5, prefix="object")

    loaded = load_result(tmp_path, sequence="b_seq")
    assert loaded.name == "sub1_box_0" and loaded.frames == FRAMES and loaded.ground_truth is not None
    assert np.array_equal(loaded.sample.joints, truth.sample.joints)
    # the mesh recovered from the posed PLY frames, re-posed, gives the same vertices on every frame
    again = object_vertices(loaded.object_vertices, loaded.sample.obj_com, loaded.sample.obj_rot, loaded.obj_scale)
    assert np.allclose(again - again.mean(axis=1, keepdims=True), posed - posed.mean(axis=1, keepdims=True),
                       atol=1e-5)
    assert load_result(tmp_path).name == "a"  # default: the first by name, which has no PLY folder
    assert load_result(tmp_path).object_vertices is None


def test_load_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_result(tmp_path / "nope.npz")
    with pytest.raises(FileNotFoundError, match="holds no .npz"):
        load_result(tmp_path)
    write_npz(tmp_path / "x.npz", {"global_jpos": np.zeros((2, 24, 3))})
    with pytest.raises(KeyError, match=r"obj_com"):
        load_result(tmp_path / "x.npz")
    with pytest.raises(FileNotFoundError, match="no result 'y'.*choose from x"):
        load_result(tmp_path, sequence="y")
    with pytest.raises(ValueError, match="ViewerMotion.obj_com: expected shape \\[2, 3\\]"):
        ViewerMotion(np.zeros((2, 24, 3)), np.zeros((3, 3)), np.zeros((2, 3, 3)))
    motion = ViewerMotion(np.zeros((2, 24, 3)), np.zeros((2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="ground truth has 3 frames, the sample 2"):
        ViewerResult(motion, ViewerMotion(np.zeros((3, 24, 3)), np.zeros((3, 3)), np.zeros((3, 3, 3))))


def test_viewer_draws_smplx_meshes_from_a_model_folder(make_result, fake_smplx) -> None:
    """Identity rotations on the fake SMPL-X model (tests/conftest.py): frame t's mesh is the template moved by
    ``root_t - J_0``; without joint rotations the viewer says what is missing."""
    from mamihoi.viz.viewer import HOIViewer

    folder, v_template, owner = fake_smplx
    result = make_result(ground_truth=False)
    with pytest.raises(ValueError, match="needs its joint rotations"):
        HOIViewer(result, body_model_folder=folder)
    result.sample.joint_rot = np.broadcast_to(np.eye(3, dtype=np.float32), (FRAMES, 22, 3, 3)).copy()
    nodes = {n.name: n for n in HOIViewer(result, body_model_folder=folder).nodes}
    assert "/sample/body/bones" not in nodes
    vertices = nodes["/sample/body/mesh"].frames["vertices"]
    shift = result.sample.joints[:, 0] - v_template[owner == 0].mean(axis=0)
    assert np.allclose(vertices, v_template[None] + shift[:, None], atol=1e-4)
