"""``HOIResult.save(viewer=True)``: the viewer page beside the npz, and ``load_result`` of the saved folder (what
``mamihoi view DIR`` opens) gives back the motion, the waypoints and the real object mesh, by value."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("viser4d", reason="the viewer extra (pip install 'mamihoi[viewer]') is not installed")

from tests.viz.test_viewer import read_page  # noqa: E402


@pytest.fixture(scope="module")
def saved(pipe, tmp_path_factory):
    result = pipe("push the box", "woodchair", waypoints=[(10, 0.4, 0.1)], num_frames=20, steps=2, seed=1)
    out = tmp_path_factory.mktemp("viewer") / "out"
    paths = result.save(out, viewer=True, gif=False, ply=False)
    return result, out, paths


def test_save_writes_the_viewer_page_with_the_object(saved):
    result, out, paths = saved
    stem = result.seq_names[0]
    assert {p.name for p in paths} == {f"{stem}.npz", f"{stem}_object.ply", f"{stem}.html", "inputs.json"}
    _, steps = read_page((out / f"{stem}.html").read_text())
    a, obj = result.arrays[0], result.objects[0]
    assert len(steps) == len(a["global_jpos"])
    mesh = steps[0]["/sample/object"]
    assert "vertices" in mesh and mesh["vertices"].size == obj.vertices.size  # the mesh, not an axes frame
    np.testing.assert_allclose(steps[-1]["/sample/object"]["position"], a["obj_com"][-1], atol=1e-6)


def test_load_result_of_the_saved_folder_round_trips(saved):
    from mamihoi.viz.viewer_data import load_result

    result, out, _ = saved
    a, obj = result.arrays[0], result.objects[0]
    view = load_result(out)
    np.testing.assert_array_equal(view.sample.joints, a["global_jpos"])
    np.testing.assert_array_equal(view.sample.obj_com, a["obj_com"])
    np.testing.assert_array_equal(view.sample.obj_rot, a["obj_rot"])
    np.testing.assert_array_equal(view.sample.joint_rot, a["joint_rot"])
    np.testing.assert_array_equal(view.waypoint_frames, a["waypoint_frames"])
    np.testing.assert_array_equal(view.waypoints, a["waypoints"])
    assert view.object_vertices is not None  # the real mesh (the rest mesh beside the npz), not an axes frame
    np.testing.assert_allclose(view.object_vertices, obj.vertices, atol=1e-6)
    np.testing.assert_array_equal(view.object_faces, obj.faces)
    assert view.name == result.seq_names[0] and view.text == "push the box" and view.ground_truth is None


def test_generate_viewer_flag_and_view_of_the_folder(tiny_checkpoint, tmp_path, capsys):
    from mamihoi.cli import main

    out = tmp_path / "gen"
    assert main(["generate", "--ckpt_path", str(tiny_checkpoint), "--text", "lift the box", "--object", "smallbox",
                 "--frames", "16", "--steps", "2", "--out", str(out), "--no_gif", "--no_ply", "--viewer",
                 "--cache_dir", str(tmp_path / "cache")]) == 0
    assert (out / "lift-the-box_smallbox_seed0.html").is_file()
    capsys.readouterr()
    assert main(["view", str(out), "--list"]) == 0
    assert capsys.readouterr().out.splitlines()[1].split() == ["lift-the-box_smallbox_seed0", "16", "0", "dpmpp",
                                                               "2", "lift", "the", "box"]
    assert main(["view", str(out), "--export", str(tmp_path / "page.html")]) == 0
    _, steps = read_page((tmp_path / "page.html").read_text())
    assert "vertices" in steps[0]["/sample/object"] and len(steps) == 16
