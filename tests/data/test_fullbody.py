"""Reader of the real on-disk format: a valid read, and bad inputs that must fail with a message naming them."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from _fullbody_fake import TEST_FILE, TRAIN_FILE, fake_record, rewrite_pickle
from mamihoi.data.fullbody import (
    DatasetFormatError,
    ReaderConfig,
    parse_seq_name,
    read_fullbody,
)


def _first(records: dict, split: str = "train") -> dict:
    return records[split][0]


def _raises(root, *fragments, config=None):
    with pytest.raises(DatasetFormatError) as info:
        read_fullbody(root, config=config)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in:\n{message}"
    return info.value


# ------------------------------------------------------------------------------------------------ valid data
def test_valid_read_fields_and_split(fb_dataset, caplog):
    root, records = fb_dataset
    with caplog.at_level(logging.INFO, logger="mamihoi.data.fullbody"):
        data = read_fullbody(root)
    assert [len(data.splits["train"]), len(data.splits["test"])] == [8, 4]
    assert data.skipped == {"vacuum": 1}
    assert "skipped 1 sequence" in caplog.text
    assert data.object_names == ["largebox", "smalltable"]
    names = [r.seq_name for r in data.splits["train"]]
    assert names == sorted(names)
    rec = next(r for r in data.splits["train"] if r.seq_name == "sub1_largebox_000")
    raw = next(v for v in records["train"].values() if v.get("seq_name") == "sub1_largebox_000")
    assert (rec.subject, rec.object_name, rec.split, rec.num_frames) == (1, "largebox", "train", 150)
    np.testing.assert_array_equal(rec.obj_trans, raw["obj_trans"][:, :, 0])
    np.testing.assert_array_equal(rec.pose_body, raw["pose_body"])
    assert rec.obj_scale == pytest.approx(raw["obj_scale"][0])
    assert rec.betas.shape == (16,) and rec.contacts.shape == (150, 4)
    assert rec.text == "Lift the largebox and put it down."
    assert all(r.subject == 16 for r in data.splits["test"])


def test_obj_trans_as_t_by_3_is_accepted(fb_dataset):
    root, records = fb_dataset
    records["train"][0]["obj_trans"] = records["train"][0]["obj_trans"][:, :, 0]
    rewrite_pickle(root, "train", records["train"])
    data = read_fullbody(root)
    assert data.splits["train"][0].obj_trans.shape[1:] == (3,)


def test_pose_body_as_t_by_21_by_3_is_accepted(fb_dataset):
    """chois_release ``cano_traj_dataset.py`` reads ``pose_body`` with ``.reshape(-1, 21, 3)``: both layouts work."""
    root, records = fb_dataset
    flat = records["train"][0]["pose_body"].copy()
    records["train"][0]["pose_body"] = flat.reshape(-1, 21, 3)
    rewrite_pickle(root, "train", records["train"])
    data = read_fullbody(root)
    rec = next(r for r in data.splits["train"] if r.seq_name == records["train"][0]["seq_name"])
    np.testing.assert_array_equal(rec.pose_body, flat)
    records["train"][0]["pose_body"] = flat.reshape(-1, 7, 9)
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "key 'pose_body' has shape", "Tx21x3 is also accepted")


def test_reference_poses_are_the_first_record_of_each_object_in_file_order(fb_dataset):
    """chois_release ``extract_rest_pose_object_geometry_and_rotation``: iterating the loaded train dict, the first
    sequence of an object (vacuum and mop skipped) fixes its rest frame with ``obj_rot[0]``."""
    root, records = fb_dataset
    first: dict = {}
    for record in [*records["train"].values(), *records["test"].values()]:
        obj = record["seq_name"].split("_")[1]
        if obj not in ("vacuum", "mop") and obj not in first:
            first[obj] = record
    poses = read_fullbody(root).reference_poses
    assert sorted(poses) == sorted(first) == ["largebox", "smalltable"]
    for obj, record in first.items():
        assert poses[obj].seq_name == record["seq_name"]
        np.testing.assert_array_equal(poses[obj].rotation, record["obj_rot"][0])
        assert poses[obj].scale == pytest.approx(record["obj_scale"][0])


def test_parse_seq_name():
    assert parse_seq_name("sub12_largebox_007") == (12, "largebox", 7)
    assert parse_seq_name("sub3_large_box_10") == (3, "large_box", 10)
    with pytest.raises(ValueError, match="does not match"):
        parse_seq_name("s12_box_1")


def test_split_mismatch_warn_follows_subject(fb_dataset, caplog):
    root, records = fb_dataset
    moved = fake_record("sub16_largebox_099", 60, np.random.default_rng(1))
    records["train"][100] = moved
    rewrite_pickle(root, "train", records["train"])
    (root / "omomo_text_anno_json_data" / "sub16_largebox_099.json").write_text(
        json.dumps({"sub16_largebox_099": "x"}))
    np.save(root / "contact_labels_w_semantics_npy_files" / "sub16_largebox_099.npy", np.zeros((60, 4)))
    _raises(root, "sub16_largebox_099", "belongs to the test split", TRAIN_FILE)
    with caplog.at_level(logging.WARNING, logger="mamihoi.data.fullbody"):
        data = read_fullbody(root, config=ReaderConfig(split_mismatch="warn"))
    assert "sub16_largebox_099" in [r.seq_name for r in data.splits["test"]]
    assert "1 sequence(s) were in the file of the other split" in caplog.text


def test_custom_split_config(fb_dataset):
    root, _ = fb_dataset
    data = read_fullbody(root, config=ReaderConfig(train_subjects=(1, 2), test_subjects=(16,)))
    assert len(data.splits["train"]) == 8
    with pytest.raises(ValueError, match="both train_subjects and test_subjects"):
        ReaderConfig(train_subjects=(1, 2), test_subjects=(2,))


# ------------------------------------------------------------------------------------------------- bad inputs
def test_missing_root_gives_hint(tmp_path):
    with pytest.raises(FileNotFoundError, match="python -m mamihoi.synthetic --root"):
        read_fullbody(tmp_path / "nope")


def test_missing_pickle(fb_dataset):
    root, _ = fb_dataset
    (root / TEST_FILE).unlink()
    _raises(root, TEST_FILE, "missing file")


def test_unreadable_pickle(fb_dataset):
    root, _ = fb_dataset
    (root / TRAIN_FILE).write_bytes(b"\x80\x04this is not a pickle")
    _raises(root, TRAIN_FILE, "unreadable pickle")


def test_pickle_not_a_dict(fb_dataset):
    root, records = fb_dataset
    rewrite_pickle(root, "train", list(records["train"].values()))
    _raises(root, TRAIN_FILE, "expected a dict of sequence records, got list")


def test_missing_key(fb_dataset):
    root, records = fb_dataset
    del _first(records)["obj_rot"]
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "missing key(s) ['obj_rot']")


def test_wrong_shape(fb_dataset):
    root, records = fb_dataset
    _first(records)["pose_body"] = _first(records)["pose_body"][:, :60]
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'pose_body' has shape (150, 60), expected (T, 63)")


def test_betas_wrong_shape(fb_dataset):
    root, records = fb_dataset
    _first(records)["betas"] = np.zeros((1, 10))
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'betas' has shape (1, 10)")


def test_human_object_frame_mismatch(fb_dataset):
    root, records = fb_dataset
    rec = _first(records)
    for key in ("obj_rot", "obj_trans", "obj_scale"):
        rec[key] = rec[key][:148]
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "human frames (150, from 'trans') differ from object frames",
            "'obj_rot': 148")


def test_human_keys_disagree(fb_dataset):
    root, records = fb_dataset
    _first(records)["root_orient"] = _first(records)["root_orient"][:100]
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "human keys disagree on the frame count", "'root_orient': 100")


def test_nan_values(fb_dataset):
    root, records = fb_dataset
    _first(records)["trans"][5, 1] = np.nan
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'trans' has 1 NaN/inf")


def test_inf_values(fb_dataset):
    root, records = fb_dataset
    _first(records)["obj_trans"][3, 0, 0] = np.inf
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'obj_trans' has 1 NaN/inf")


def test_non_numeric_value(fb_dataset):
    root, records = fb_dataset
    _first(records)["trans2joint"] = "abc"
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'trans2joint' is not numeric")


def test_unknown_object_without_mesh(fb_dataset):
    root, _ = fb_dataset
    (root / "captured_objects" / "smalltable_cleaned_simplified.obj").unlink()
    _raises(root, "unknown object 'smalltable'", "smalltable_cleaned_simplified.obj")


def test_sequence_shorter_than_minimum(fb_dataset):
    root, records = fb_dataset
    short = fake_record("sub2_largebox_050", 20, np.random.default_rng(3))
    records["train"][50] = short
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub2_largebox_050", "only 20 frames, fewer than min_length=30")


def test_non_constant_obj_scale(fb_dataset):
    root, records = fb_dataset
    _first(records)["obj_scale"] = np.linspace(1.0, 1.1, 150)
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub1_largebox_000", "'obj_scale' is not constant", "scale_tolerance=0.001")


def test_bad_seq_name(fb_dataset):
    root, records = fb_dataset
    _first(records)["seq_name"] = "subject1-largebox"
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "'subject1-largebox' does not match 'sub{N}_{object}_{idx}'", f"{TRAIN_FILE}[record 0]")


def test_missing_text(fb_dataset):
    root, _ = fb_dataset
    (root / "omomo_text_anno_json_data" / "sub2_smalltable_001.json").unlink()
    _raises(root, "sub2_smalltable_001.json", "missing text annotation for sequence 'sub2_smalltable_001'")


def test_text_with_wrong_key(fb_dataset):
    root, _ = fb_dataset
    (root / "omomo_text_anno_json_data" / "sub2_smalltable_001.json").write_text(json.dumps({"other": "x"}))
    _raises(root, "sub2_smalltable_001.json", "expected {'sub2_smalltable_001': sentence}")


def test_missing_contacts(fb_dataset):
    root, _ = fb_dataset
    (root / "contact_labels_w_semantics_npy_files" / "sub16_largebox_001.npy").unlink()
    _raises(root, "sub16_largebox_001.npy", "missing contact labels for sequence 'sub16_largebox_001'")


def test_contacts_wrong_frames(fb_dataset):
    root, _ = fb_dataset
    np.save(root / "contact_labels_w_semantics_npy_files" / "sub1_largebox_000.npy", np.zeros((149, 4)))
    _raises(root, "sub1_largebox_000.npy", "shape (149, 4), expected (150, 4)")


def test_subject_in_no_split(fb_dataset):
    root, records = fb_dataset
    _first(records)["seq_name"] = "sub20_largebox_000"
    rewrite_pickle(root, "train", records["train"])
    _raises(root, "sub20_largebox_000", "subject 20 is in neither train_subjects")


def test_duplicate_sequence(fb_dataset):
    root, records = fb_dataset
    records["test"][99] = dict(records["test"][0])
    rewrite_pickle(root, "test", records["test"])
    _raises(root, "sequence 'sub16_largebox_000' appears twice")


def test_all_problems_reported_together_and_nothing_returned(fb_dataset):
    root, records = fb_dataset
    _first(records)["trans"][0, 0] = np.nan
    records["train"][1]["pose_body"] = np.zeros((3, 63))
    rewrite_pickle(root, "train", records["train"])
    (root / "contact_labels_w_semantics_npy_files" / "sub16_smalltable_000.npy").unlink()
    error = _raises(root, "3 problem(s)")
    assert len(error.problems) == 3


def test_missing_text_skip_mode(fb_dataset, caplog):
    root, _ = fb_dataset
    (root / "omomo_text_anno_json_data" / "sub2_smalltable_001.json").unlink()
    with caplog.at_level(logging.WARNING, logger="mamihoi.data.fullbody"):
        data = read_fullbody(root, config=ReaderConfig(missing_text="skip"))
    assert data.without_text == ["sub2_smalltable_001"]
    assert "sub2_smalltable_001" not in [r.seq_name for r in data.splits["train"]]
    assert "skipped 1 sequence(s) without a text annotation" in caplog.text
