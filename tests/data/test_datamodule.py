"""HOIDataModule: the batch contract end to end, caches (reuse, staleness, nothing half-built) and splits."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from _fullbody_fake import write_fake_dataset
from mamihoi.data import datamodule as dm_module
from mamihoi.data.batch import validate_batch
from mamihoi.data.bps import basis_points, bps_offsets, dense_surface_sample
from mamihoi.data.datamodule import EpochShuffleSampler, HOIDataModule
from mamihoi.data.fullbody import DatasetFormatError, read_fullbody
from mamihoi.data.representation import NORMALISED_CHANNELS
from mamihoi.data.windows import from_canonical, waypoint_mask

pytestmark = pytest.mark.filterwarnings("ignore:CLIPTextEncoder")


def _make(root, clip, **kwargs) -> HOIDataModule:
    return HOIDataModule(root, batch_size=4, text_model_name=clip, sdf_grid_dim=8, bps_workers=1, **kwargs)


@pytest.fixture(scope="module")
def fb_prepared(tmp_path_factory, fb_tiny_clip):
    root = tmp_path_factory.mktemp("fb_dm") / "data"
    write_fake_dataset(root)
    dm = _make(root, fb_tiny_clip)
    dm.prepare_data()
    dm.setup()
    return dm


def test_train_batch_follows_the_contract(fb_prepared):
    dm = fb_prepared
    batch = validate_batch(next(iter(dm.train_dataloader())))
    B, T = batch["motion"].shape[:2]
    assert (B, T) == (4, 120) and batch["bps"].shape == (4, 1024, 3) and batch["text_embedding"].shape == (4, 512)
    assert torch.equal(batch["mask"], torch.arange(T)[None] < batch["lengths"][:, None])
    assert (batch["motion"][~batch["mask"]] == 0).all()
    assert torch.equal(batch["cond_mask"], waypoint_mask(batch["lengths"], T))
    assert torch.equal(batch["cond"], batch["motion"] * batch["cond_mask"])
    torch.testing.assert_close(batch["object_points"], batch["object_scale"][:, None, None] * (
        dm.object_library.surface_points[batch["object_index"]]
        - dm.object_library.rest_means[batch["object_index"], None]))


def test_normalised_training_windows_span_unit_interval(fb_prepared):
    ds = fb_prepared.datasets["train"]
    batch = ds.__getitems__(range(len(ds)))
    values = batch["motion"][batch["mask"]][:, list(NORMALISED_CHANNELS)]
    assert values.min() >= -1 - 1e-5 and values.max() <= 1 + 1e-5
    torch.testing.assert_close(values.amin(0), -torch.ones(75), atol=1e-5, rtol=0)  # stats are exactly these


def test_decoded_windows_match_the_records_in_world(fb_prepared):
    dm = fb_prepared
    ds = dm.datasets["test"]
    batch = ds.__getitems__(range(len(ds)))
    assert (batch["window_start"] == 0).all() and len(ds) == 4  # first window of each test sequence
    motion = dm.representation.decode(batch["motion"], batch)
    records = {r.seq_name: r for r in read_fullbody(dm.root).splits["test"]}
    for i, name in enumerate(batch["seq_name"]):
        rec, n = records[name], int(batch["lengths"][i])
        assert n == min(120, rec.num_frames)
        world = from_canonical(motion.joints[i:i + 1, :n], batch["canon_rot"][i:i + 1], batch["canon_trans"][i:i + 1])
        np.testing.assert_allclose(world[0, :, 0].numpy(), rec.trans[:n] - rec.trans2joint, atol=1e-4)
        obj_world = batch["canon_rot"][i].T @ motion.object_rot[i, :n]
        np.testing.assert_allclose(obj_world.numpy(), rec.obj_rot[:n], atol=1e-4)


def test_bps_equals_direct_query_on_the_posed_object(fb_prepared):
    dm = fb_prepared
    batch = dm.datasets["train"].__getitems__([0, 5])
    for i in range(2):
        obj = int(batch["object_index"][i])
        mesh = dm.object_library.meshes[obj]
        s, R = float(batch["object_scale"][i]), batch["obj_rot_ref"][i].double()
        m = dm.object_library.rest_means[obj].double()
        rest = torch.from_numpy(dense_surface_sample(mesh))
        posed = batch["bps_centre"][i].double() + s * (rest - m) @ R.T
        direct = bps_offsets(posed, basis_points(), batch["bps_centre"][i])
        torch.testing.assert_close(batch["bps"][i], direct, atol=1e-5, rtol=0)


def test_item_collate_equals_batched_getitems(fb_prepared):
    ds = fb_prepared.datasets["train"]
    from mamihoi.data.dataset import collate_hoi

    batched = ds.__getitems__([3, 1])
    items = collate_hoi([ds[3], ds[1]])
    for key, value in batched.items():
        assert value == items[key] if isinstance(value, list) else torch.equal(value, items[key]), key


def test_second_prepare_reuses_caches_and_touch_rebuilds(fb_prepared, monkeypatch, fb_tiny_clip):
    root = fb_prepared.root
    calls = []
    real = dm_module.build_split
    monkeypatch.setattr(dm_module, "build_split", lambda *a, **k: calls.append(1) or real(*a, **k))
    _make(root, fb_tiny_clip).prepare_data()
    assert calls == []
    contact = root / "contact_labels_w_semantics_npy_files" / "sub1_largebox_000.npy"
    st = contact.stat()
    os.utime(contact, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    fresh = _make(root, fb_tiny_clip)
    fresh.prepare_data()
    assert len(calls) == 2  # train and test windows rebuilt
    assert len(list(fresh.cache_dir.glob("train-*.pt"))) == 1  # the stale entry is gone


def test_window_settings_key_the_cache(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, stride=60)
    dm.setup("fit")
    assert len(dm.datasets["train"]) < len(fb_prepared.datasets["train"])


def test_bps_surface_samples_key_the_cache(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, bps_surface_samples=300)
    dm.setup("fit")
    ours, default = dm.datasets["train"].split.bps, fb_prepared.datasets["train"].split.bps
    assert ours.shape == default.shape and not torch.equal(ours, default)
    with pytest.raises(ValueError, match="bps_surface_samples"):
        _make(fb_prepared.root, fb_tiny_clip, bps_surface_samples=-5)


def test_holdout_validation_split(tmp_path, fb_tiny_clip):
    write_fake_dataset(tmp_path / "d")
    dm = _make(tmp_path / "d", fb_tiny_clip, val_split="holdout", val_fraction=0.25, seed=3)
    dm.setup("fit")
    train_names = set(dm.datasets["train"].split.seq_names)
    val_names = set(dm.datasets["val"].split.seq_names)
    assert len(val_names) == 2 and not train_names & val_names and len(train_names) == 6
    assert all(n.startswith(("sub1_", "sub2_")) for n in val_names)


def test_bad_data_builds_nothing(tmp_path, fb_tiny_clip):
    write_fake_dataset(tmp_path / "d")
    (tmp_path / "d" / "omomo_text_anno_json_data" / "sub16_largebox_000.json").unlink()
    dm = _make(tmp_path / "d", fb_tiny_clip)
    with pytest.raises(DatasetFormatError, match="sub16_largebox_000"):
        dm.prepare_data()
    assert not dm.cache_dir.exists() or not list(dm.cache_dir.glob("*.pt"))


def test_missing_root_has_a_hint(tmp_path, fb_tiny_clip):
    dm = _make(tmp_path / "absent", fb_tiny_clip)
    with pytest.raises(FileNotFoundError, match="generate_synthetic"):
        dm.prepare_data()
    with pytest.raises(ValueError, match="val_split"):
        _make(tmp_path, fb_tiny_clip, val_split="nope")


def test_state_dict_carries_stats(fb_prepared, fb_tiny_clip, tmp_path):
    state = fb_prepared.state_dict()
    other = _make(tmp_path, fb_tiny_clip)
    other.load_state_dict(state)
    torch.testing.assert_close(other.representation.stat_max, fb_prepared.representation.stat_max)


def test_generate_synthetic_fills_an_empty_root(tmp_path, fb_tiny_clip):
    dm = _make(tmp_path / "synthetic", fb_tiny_clip, generate_synthetic=3)
    dm.setup("fit")  # without a Trainer, setup runs prepare_data itself
    batch = validate_batch(next(iter(dm.train_dataloader())))
    assert len(dm.datasets["val"]) == 1 and len(dm.object_library) >= 1
    assert all(name.startswith("sub") for name in batch["seq_name"])
    assert (tmp_path / "synthetic" / "train_diffusion_manip_seq_joints24.p").is_file()


def test_worker_processes_give_the_same_batches(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, num_workers=1, eval_batch_size=3)
    dm.setup("test")
    in_workers = list(dm.test_dataloader())
    dm.num_workers = 0
    in_process = list(dm.test_dataloader())
    assert [len(b["seq_name"]) for b in in_workers] == [3, 1]
    for a, b in zip(in_workers, in_process):
        assert a["seq_name"] == b["seq_name"] and torch.equal(a["motion"], b["motion"])


def test_shuffle_order_depends_on_seed_and_epoch_only() -> None:
    first, again = EpochShuffleSampler(50, seed=3), EpochShuffleSampler(50, seed=3)
    first.set_epoch(4)
    again.set_epoch(4)  # a resumed run: a new sampler told the epoch
    assert list(first) == list(again)
    assert sorted(first) == list(range(50))
    again.set_epoch(5)
    assert list(again) != list(first)
    assert list(EpochShuffleSampler(50, seed=4)) != list(EpochShuffleSampler(50, seed=3))


def test_paths_are_stored_as_strings_in_hparams(fb_prepared) -> None:
    assert isinstance(fb_prepared.hparams["root"], str)
    assert fb_prepared.hparams["cache_dir"] is None  # the default stays None, not "None"
