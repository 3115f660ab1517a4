"""generate_dataset writes the real FullBodyManipulation format, readable by the library, deterministically."""

import filecmp
import json
from pathlib import Path

import joblib
import numpy as np
import pytest

from mamihoi.data.fullbody import read_fullbody
from mamihoi.data.objects import ObjectLibrary, load_object_mesh
from mamihoi.data.sdf_grid import check_sdf_grid, load_sdf_grid
from mamihoi.synthetic import generate_dataset
from mamihoi.synthetic.__main__ import main

OBJECTS = ("smallbox", "woodchair", "trashcan")


def _generate(root: Path, seed: int = 0):
    return generate_dataset(root, num_sequences=4, seed=seed, objects=OBJECTS, sdf_grid_dim=16)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    summary = _generate(root)
    return root, summary


def test_layout_and_record_format(dataset):
    root, summary = dataset
    assert summary.num_train >= 1 and summary.num_test >= 1 and summary.num_train + summary.num_test == 4
    train = joblib.load(root / "train_diffusion_manip_seq_joints24.p")
    assert isinstance(train, dict) and all(isinstance(k, int) for k in train)
    r = next(iter(train.values()))
    T = len(r["trans"])
    expected = {"betas": (1, 16), "trans": (T, 3), "root_orient": (T, 3), "pose_body": (T, 63),
                "rest_offsets": (24, 3), "trans2joint": (3,), "obj_trans": (T, 3, 1), "obj_rot": (T, 3, 3),
                "obj_scale": (T,)}
    for key, shape in expected.items():
        assert r[key].shape == shape and r[key].dtype == np.float32, key
    assert isinstance(r["gender"], str) and isinstance(r["seq_name"], str)
    subject = int(r["seq_name"].split("_")[0][3:])
    assert 1 <= subject <= 15
    name = r["seq_name"]
    text = json.loads((root / "omomo_text_anno_json_data" / f"{name}.json").read_text())
    assert isinstance(text[name], str) and len(text[name]) > 10
    contacts = np.load(root / "contact_labels_w_semantics_npy_files" / f"{name}.npy")
    assert contacts.shape == (T, 4)


def test_library_readers_accept_it(dataset):
    root, summary = dataset
    data = read_fullbody(root)
    assert len(data.splits["train"]) == summary.num_train and len(data.splits["test"]) == summary.num_test
    assert all(16 <= r.subject <= 17 for r in data.splits["test"])
    lib = ObjectLibrary.from_root(root, data.object_names, cache_dir=root / "unused_cache")
    assert not (root / "unused_cache").exists()  # shipped SDF grids were used (and checked against meshes)
    for name in data.object_names:
        mesh = load_object_mesh(root, name)
        assert mesh.is_watertight
        grid = load_sdf_grid(root / "rest_object_sdf_256_npy_files", name, mesh=mesh,
                             reference_pose=data.reference_poses[name])
        assert grid.grid_dim == 16 and grid.rotation is not None  # written in the release convention
        check_sdf_grid(grid, mesh)
    assert len(lib) == len(summary.objects)


def test_same_seed_same_bytes_other_seed_differs(dataset, tmp_path):
    root, _ = dataset
    again = tmp_path / "again"
    _generate(again)
    files = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    mismatch = [str(f) for f in files if not filecmp.cmp(root / f, again / f, shallow=False)]
    assert mismatch == []
    other = tmp_path / "other"
    _generate(other, seed=1)
    assert not filecmp.cmp(root / "train_diffusion_manip_seq_joints24.p",
                           other / "train_diffusion_manip_seq_joints24.p", shallow=False)


def test_refuses_to_overwrite_unless_asked(dataset, tmp_path):
    root = tmp_path / "d"
    generate_dataset(root, num_sequences=1, seed=0, objects=("smallbox",), sdf_grid_dim=8)
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_dataset(root, num_sequences=1, seed=0, objects=("smallbox",), sdf_grid_dim=8)
    (root / "notes.txt").write_text("mine")
    summary = generate_dataset(root, num_sequences=1, seed=1, objects=("trashcan",), sdf_grid_dim=8, overwrite=True)
    assert summary.objects == ["trashcan"]
    assert not (root / "captured_objects" / "smallbox_cleaned_simplified.obj").exists()
    assert (root / "notes.txt").read_text() == "mine"


def test_bad_arguments_fail_before_anything_is_written(tmp_path):
    root = tmp_path / "never"
    with pytest.raises(KeyError, match="unknown synthetic object"):
        generate_dataset(root, num_sequences=1, objects=("vacuum",))
    with pytest.raises(ValueError, match="num_sequences"):
        generate_dataset(root, num_sequences=0)
    with pytest.raises(ValueError, match="sdf_grid_dim"):
        generate_dataset(root, num_sequences=1, sdf_grid_dim=1)
    assert not root.exists()


def test_command_line(tmp_path, capsys):
    assert main(["--root", str(tmp_path / "cli"), "--sequences", "2", "--seed", "0", "--objects", "smallbox",
                 "--sdf-grid-dim", "8"]) == 0
    assert "wrote 1 train + 1 test sequences" in capsys.readouterr().out
    assert (tmp_path / "cli" / "test_diffusion_manip_seq_joints24.p").is_file()
