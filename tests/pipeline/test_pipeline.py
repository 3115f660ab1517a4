"""HOIPipeline end to end on a tiny trained checkpoint: inputs reach the model, seeds, batching, files, errors."""

import json
import math

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from tests._tolerance import assert_rounding_close
from mamihoi.lightning._cli_support import CheckpointError
from mamihoi.pipeline import HOIPipeline

WAYPOINTS = [(10, 0.3, 0.1), (20, 0.6, 0.2)]
FAST = {"steps": 2, "num_frames": 24}
STEM = "a-person-pushes-the-chair_mychair_seed7"  # the name of the `result` fixture's sample


@pytest.fixture(scope="module")
def chair_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "my_chair.obj"
    mesh = trimesh.creation.box(extents=(0.4, 0.4, 0.8))
    mesh.apply_translation((5.0, 5.0, 3.0))  # anywhere: canonicalisation puts it on the floor at the origin
    mesh.export(path)
    return path


@pytest.fixture(scope="module")
def result(pipe, chair_file):
    return pipe("a person pushes the chair", chair_file, object_pose=(0.5, -0.2, 90), waypoints=WAYPOINTS,
                seed=7, **FAST)


def test_user_mesh_inputs_reach_the_condition(result):
    a = result.arrays[0]
    assert str(a["object_name"]) == "mychair" and str(a["seq_name"]) == STEM
    assert a["global_jpos"].shape == (24, 24, 3) and a["obj_rot"].shape == (24, 3, 3)
    np.testing.assert_array_equal(a["waypoint_frames"], [0, 10, 20, 23])
    # frame 0: the box's centre at the pose (its vertex mean is its centre, 0.4 m up); the end set down there too
    expected = np.array([[0.5, -0.2, 0.4], [0.3, 0.1, np.nan], [0.6, 0.2, np.nan], [0.6, 0.2, 0.4]])
    np.testing.assert_allclose(a["waypoints"], expected, atol=1e-5)
    assert result.inputs[0]["object"]["content_hash"] == result.objects[0].content_hash
    assert json.loads(str(a["sampler"]))["seed"] == 7
    assert result.inputs[0]["name"] == STEM and result.inputs[0]["steps"] == 2


def test_names_say_prompt_and_seed_and_the_default_steps_are_recorded(pipe):
    from mamihoi.diffusion import DEFAULT_STEPS

    batched = pipe(["Lift the box!", "push the box away", "lift the box"], "smallbox", seed=[3, 4], num_frames=24)
    assert batched.seq_names == ["lift-the-box_smallbox_seed3", "lift-the-box_smallbox_seed4",
                                 "push-the-box-away_smallbox_seed3", "push-the-box-away_smallbox_seed4",
                                 "lift-the-box_smallbox_seed3_2", "lift-the-box_smallbox_seed4_2"]
    assert [i["name"] for i in batched.inputs] == batched.seq_names
    assert {i["steps"] for i in batched.inputs} == {DEFAULT_STEPS["dpmpp"]} == {20}  # the sampler's, not null
    assert {json.loads(str(a["sampler"]))["steps"] for a in batched.arrays} == {20}


def test_library_object_and_seeds(pipe):
    one = pipe("lift the box", "woodchair", seed=1, **FAST)
    same = pipe("lift the box", "woodchair", seed=1, **FAST)
    other = pipe("lift the box", "woodchair", seed=2, **FAST)
    assert str(one.arrays[0]["object_name"]) == "woodchair"
    np.testing.assert_array_equal(one.arrays[0]["global_jpos"], same.arrays[0]["global_jpos"])
    assert np.abs(one.arrays[0]["global_jpos"] - other.arrays[0]["global_jpos"]).max() > 1e-3


def test_batched_call_equals_separate_calls(pipe, sampling_terms):
    batched = pipe(["lift the box", "push the box away"], "smallbox", waypoints=WAYPOINTS, seed=[3, 4], **FAST)
    assert len(batched) == 4 and [i["seed"] for i in batched.inputs] == [3, 4, 3, 4]
    alone = pipe("push the box away", "smallbox", waypoints=WAYPOINTS, seed=4, **FAST)
    n = sampling_terms(FAST["steps"])  # batched against per-sample kernels
    assert_rounding_close(batched.sample[3], alone.sample[0], n=n)
    assert_rounding_close(batched.arrays[3]["global_jpos"], alone.arrays[0]["global_jpos"], n=n)
    several = pipe("lift the box", "smallbox", waypoints=WAYPOINTS, seed=3, num_samples=2, **FAST)
    assert_rounding_close(several.sample, batched.sample[:2], n=n)


def test_continue_from_a_previous_result(pipe, result):
    following = pipe("put it down", start=result, waypoints=[(12, 0.9, 0.6)], seed=0, **FAST)
    last = result.last_state(0)
    np.testing.assert_allclose(following.arrays[0]["waypoints"][0], last["object_com"], atol=1e-5)
    assert following.inputs[0]["start"] == "previous result"
    assert following.objects[0].content_hash == result.objects[0].content_hash
    assert result[0].arrays[0] is result.arrays[0] and len(result[-1]) == 1


def test_save_round_trip(result, tmp_path):
    out = tmp_path / "out"
    paths = result.save(out, gif_stride=3)
    a, obj = result.arrays[0], result.objects[0]
    with np.load(out / f"{STEM}.npz") as saved:
        assert set(saved.files) == set(a) and not any(k.startswith("gt_") for k in saved.files)
        for key in a:
            np.testing.assert_array_equal(saved[key], a[key])
    plys = sorted((out / f"{STEM}_ply").glob("object_*.ply"))
    assert len(plys) == 24
    mesh = trimesh.load(plys[5], process=False)
    assert len(mesh.vertices) == len(obj.vertices)
    np.testing.assert_allclose(mesh.vertices, result.object_vertices(0)[5], atol=1e-5)
    with Image.open(out / f"{STEM}.gif") as gif:
        assert gif.n_frames == math.ceil(24 / 3)
    assert json.loads((out / "inputs.json").read_text())[0]["text"] == "a person pushes the chair"
    assert {p.name for p in paths} == {f"{STEM}.npz", f"{STEM}_object.ply", f"{STEM}_ply",
                                       f"{STEM}.gif", "inputs.json"}
    with pytest.raises(FileExistsError, match="exists; choose another or pass overwrite=True"):
        result.save(out)
    result.save(out, overwrite=True, gif=False, ply=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(["inputs.json", f"{STEM}.npz", f"{STEM}_object.ply"])
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging folder left behind


def test_bad_calls_are_one_line_errors(pipe):
    cases = [({"text": "  ", "object": "smallbox"}, "text is empty"),
             ({"text": "lift", "object": "smallbox", "waypoints": [(40, 1, 1)], "num_frames": 32},
              r"waypoint frame\(s\) \[40\] outside the sequence"),
             ({"text": "lift", "object": None}, "object is missing"),
             ({"text": "lift", "object": "smallbox", "sampler": "euler"}, "sampler must be one of")]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message) as error:
            pipe(**kwargs)
        assert "\n" not in str(error.value)


def test_bad_checkpoints(tiny_checkpoint, tmp_path):
    (tmp_path / "notes.ckpt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a PyTorch checkpoint"):
        HOIPipeline.from_checkpoint(tmp_path / "notes.ckpt")
    payload = torch.load(tiny_checkpoint, map_location="cpu", weights_only=True)
    payload["hyper_parameters"]["denoiser"]["init_args"]["dim"] = 48  # weights are dim 32
    torch.save(payload, tmp_path / "other.ckpt")
    with pytest.raises(CheckpointError, match="its weights do not fit the configuration stored with them") as error:
        HOIPipeline.from_checkpoint(tmp_path / "other.ckpt")
    assert "\n" not in str(error.value)
    del payload["datamodule_hyper_parameters"]
    torch.save(payload, tmp_path / "nodata.ckpt")
    with pytest.raises(CheckpointError, match="holds no HOIDataModule settings"):
        HOIPipeline.from_checkpoint(tmp_path / "nodata.ckpt")


def test_generate_command(tiny_checkpoint, chair_file, tmp_path, capsys):
    from mamihoi.cli import main
    from mamihoi.pipeline.cli import example_path

    out = tmp_path / "gen"
    (tmp_path / "path.csv").write_text("frame,x,y\n10,0.2,0.0\n20,0.4,0.1\n")
    args = ["generate", "--ckpt_path", str(tiny_checkpoint), "--text", "push the chair", "--object",
            str(chair_file), "--waypoints", str(tmp_path / "path.csv"), "--frames", "24", "--steps", "2",
            "--num_samples", "2", "--out", str(out), "--no_gif", "--cache_dir", str(tmp_path / "cache"),
            "--start", "-0.6,0.1,-15", "--object_pose", "-0.25,-0.5,-30"]  # negative numbers as the help writes them
    capsys.readouterr()
    assert main(args) == 0
    err = capsys.readouterr().err
    assert sorted(p.name for p in out.glob("*.npz")) == ["push-the-chair_mychair_seed0.npz",
                                                         "push-the-chair_mychair_seed1.npz"]
    inputs = json.loads((out / "inputs.json").read_text())
    assert inputs[0]["start"] == {"x": -0.6, "y": 0.1, "z": 0.0, "yaw": -15.0}
    assert inputs[0]["object_pose"] == {"x": -0.25, "y": -0.5, "z": 0.0, "yaw": -30.0}
    assert inputs[0]["steps"] == 2 and [i["name"] for i in inputs] == [p.stem for p in sorted(out.glob("*.npz"))]
    # the tiny checkpoint has a random text tower: said once, in one short line naming the docs page
    notices = [line for line in err.splitlines() if "pretrained weights" in line.lower()]
    assert len(notices) == 1 and len(notices[0]) < 300 and "docs/tutorials/train-fullbody.md" in notices[0], err
    assert main(args) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"mamihoi generate: error: output folder {out} exists; choose another --out or pass --overwrite")
    assert main(["generate", "--print_example", "csv"]) == 0
    assert capsys.readouterr().out == example_path("csv").read_text()


def test_a_checkpoint_with_the_earlier_flat_data_settings_loads(pipe, tiny_checkpoint, tmp_path):
    """``datamodule_hyper_parameters`` of the earlier release (flat keywords) give the pipeline today's settings."""
    from tests.lightning._lt_fixtures import earlier_data_hparams

    payload = torch.load(tiny_checkpoint, map_location="cpu", weights_only=True)
    assert "windows" in payload["datamodule_hyper_parameters"]  # written grouped today
    payload["datamodule_hyper_parameters"] = earlier_data_hparams(payload["datamodule_hyper_parameters"])
    assert "window" in payload["datamodule_hyper_parameters"]
    torch.save(payload, tmp_path / "earlier.ckpt")
    earlier = HOIPipeline.from_checkpoint(tmp_path / "earlier.ckpt", cache_dir=tmp_path / "objects",
                                          text_cache_dir=tmp_path / "text")
    assert earlier.data_options == pipe.data_options and earlier.window == pipe.window == 32
    assert torch.equal(earlier.basis, pipe.basis) and earlier.text_encoder.model_name == pipe.text_encoder.model_name


def test_prompt_slugs_are_short_readable_and_safe():
    from mamihoi.pipeline.result import SLUG_CHARS, prompt_slug, sample_names

    assert prompt_slug("A person pushes the chair, slowly!") == "a-person-pushes-the-chair-slowly"
    long = prompt_slug("a person slowly carries the big wooden chair across the whole room")
    assert long == "a-person-slowly-carries-the-big-wooden" and len(long) <= SLUG_CHARS  # cut between words
    assert prompt_slug("x" * 60) == "x" * SLUG_CHARS and prompt_slug("抬起箱子") == "prompt"
    assert sample_names(["抬起箱子", "把椅子推开"], [5], "box") == ["prompt_box_seed5", "prompt_box_seed5_2"]
