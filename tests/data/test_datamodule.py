"""HOIDataModule: the batch contract end to end, caches (reuse, staleness, nothing half-built) and splits."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from tests.data._fullbody_fake import write_fake_dataset
from mamihoi.data import datamodule as dm_module
from mamihoi.format.batch import validate_batch
from mamihoi.data.bps import basis_points, bps_offsets
from mamihoi.data.datamodule import EpochSampler, EpochShuffleSampler, HOIDataModule
from mamihoi.data.fullbody import DatasetFormatError, read_fullbody
from mamihoi.data.options import TextOptions
from mamihoi.format.representation import NORMALISED_CHANNELS
from mamihoi.data.windows import from_canonical, waypoint_mask

pytestmark = pytest.mark.filterwarnings("ignore:CLIPTextEncoder")


def _make(root, clip, **kwargs) -> HOIDataModule:
    """A small datamodule; a group's mapping in ``kwargs`` (``bps={"frame": "first"}``) adds to the small one."""
    groups = {"text": {"model_name": clip}, "sdf": {"grid_dim": 8}, "bps": {"workers": 1}}
    groups.update({k: {**groups.get(k, {}), **kwargs.pop(k)} for k in list(kwargs) if isinstance(kwargs[k], dict)})
    return HOIDataModule(root, batch_size=4, **groups, **kwargs)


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
    assert torch.equal(batch["waypoint_mask"], waypoint_mask(batch["lengths"], T))
    assert torch.equal(batch["waypoints"], batch["motion"] * batch["waypoint_mask"])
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
    # first window of each test sequence with a full window (the 95-frame ones are dropped, as the release does)
    assert (batch["window_start"] == 0).all() and len(ds) == 2 and (batch["lengths"] == 120).all()
    motion = dm.representation.decode(batch["motion"], batch)
    records = {r.seq_name: r for r in read_fullbody(dm.root).splits["test"]}
    for i, name in enumerate(batch["seq_name"]):
        rec, n = records[name], int(batch["lengths"][i])
        assert n == min(120, rec.num_frames)
        world = from_canonical(motion.joints[i:i + 1, :n], batch["canon_rot"][i:i + 1], batch["canon_trans"][i:i + 1])
        # float32 through normalise, decode (min-max: 2 operations each way) and the canonical transform
        # (3-term products), against the float64 records
        assert_rounding_close(world[0, :, 0].double(), rec.trans[:n] - rec.trans2joint, n=4 + 3 + 3 + 1,
                              dtype=torch.float32)
        obj_world = batch["canon_rot"][i].T @ motion.object_rot[i, :n]
        assert_rounding_close(obj_world.double(), rec.obj_rot[:n], n=4 + 3 * 3, dtype=torch.float32)


def _posed_vertices_canonical(dm, batch, i, frame):
    """Object vertices at window frame ``frame`` in the window's canonical frame, from the raw records."""
    rec = {r.seq_name: r for recs in read_fullbody(dm.root).splits.values() for r in recs}[batch["seq_name"][i]]
    t = int(batch["window_start"][i]) + frame
    rest = np.asarray(dm.object_library.meshes[int(batch["object_index"][i])].vertices, np.float64)
    world = rec.obj_scale * rest @ rec.obj_rot[t].T + rec.obj_trans[t]
    return world @ batch["canon_rot"][i].double().numpy().T + batch["canon_trans"][i].double().numpy()


@pytest.mark.parametrize("split", ["train", "test"])
def test_bps_is_the_nearest_vertex_at_the_reference_frame(fb_prepared, split):
    """chois_release ``cano_traj_dataset.py``: per frame, ``bps_torch.encode(x=obj_verts, feature_type=['deltas'],
    custom_basis=bps + centre)`` with ``centre = obj_verts.mean``, then (``--use_random_frame_bps``) one random frame
    of the window; its rotation channels are ``R_t R_ref^T``. Re-derived here by brute force over the vertices."""
    dm = fb_prepared
    ds = dm.datasets[split]
    indices = [(0, 17), (5, 2 ** 40 + 3)] if split == "train" else [0, 1]
    batch = ds.__getitems__(indices)
    for i in range(2):
        frame = int(batch["ref_frame"][i])
        assert 0 <= frame < int(batch["lengths"][i])
        if split == "train":
            assert frame == indices[i][1] % int(batch["lengths"][i])
        verts = _posed_vertices_canonical(dm, batch, i, frame)
        centre = verts.mean(0)
        query = basis_points().double().numpy() + centre
        nearest = verts[((query[:, None] - verts[None]) ** 2).sum(-1).argmin(1)]
        # float32 against float64: posed vertices (3-term rotation, scale, shift), their mean, the offsets
        # (coordinate differences: rounding relative to the coordinates)
        coordinates = float(np.abs(verts).max() + np.abs(query).max())
        assert_rounding_close(batch["bps"][i].double(), nearest - query, n=3 + 2 + 2, dtype=torch.float32,
                              scale=coordinates)
        assert_rounding_close(batch["bps_centre"][i].double(), centre, n=3 + 2 + len(verts), dtype=torch.float32)
        rel = batch["motion"][i, :, 3:12].reshape(-1, 3, 3)  # not normalised
        torch.testing.assert_close(rel[frame], torch.eye(3), atol=1e-5, rtol=0)


def test_random_reference_frames_cover_the_window(fb_prepared):
    ds = fb_prepared.datasets["train"]
    frames = ds.__getitems__([(0, d) for d in range(240)])["ref_frame"]
    assert sorted(set(frames.tolist())) == list(range(int(ds.split.windows.length[0])))
    assert not torch.equal(ds.__getitems__([0] * 8)["ref_frame"], torch.zeros(8, dtype=torch.long))
    test = fb_prepared.datasets["test"]
    first, again = test.__getitems__([0, 1]), test.__getitems__([0, 1])
    assert torch.equal(first["ref_frame"], again["ref_frame"]) and torch.equal(first["bps"], again["bps"])


def test_first_frame_mode_and_surface_target(fb_prepared, fb_tiny_clip, tmp_path):
    dm = _make(fb_prepared.root, fb_tiny_clip, bps={"frame": "first", "target": "surface", "surface_samples": 300},
               cache_dir=tmp_path / "cache")
    dm.setup("fit")
    batch = dm.datasets["train"].__getitems__([0, 5])
    assert (batch["ref_frame"] == 0).all()
    torch.testing.assert_close(batch["motion"][:, 0, 3:12], torch.eye(3).reshape(1, 9).expand(2, 9), atol=1e-5,
                               rtol=0)
    for i in range(2):  # the nearest of 300 surface samples + vertices is never farther than the nearest vertex
        verts = _posed_vertices_canonical(dm, batch, i, 0)
        query = basis_points().double().numpy() + batch["bps_centre"][i].double().numpy()
        to_vertex = np.sqrt(((query[:, None] - verts[None]) ** 2).sum(-1).min(1))
        assert (batch["bps"][i].double().norm(dim=-1).numpy() <= to_vertex + 1e-5).all()
    with pytest.raises(ValueError, match="BPSOptions.frame"):
        _make(fb_prepared.root, fb_tiny_clip, bps={"frame": "middle"})
    with pytest.raises(ValueError, match="BPSOptions.target"):
        _make(fb_prepared.root, fb_tiny_clip, bps={"target": "faces"})


def test_item_collate_equals_batched_getitems(fb_prepared):
    ds = fb_prepared.datasets["train"]
    from mamihoi.data.dataset import collate_hoi

    batched = ds.__getitems__([(3, 11), (1, 40)])
    items = collate_hoi([ds[(3, 11)], ds[(1, 40)]])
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
    dm = _make(fb_prepared.root, fb_tiny_clip, windows={"stride": 60})
    dm.setup("fit")
    assert len(dm.datasets["train"]) < len(fb_prepared.datasets["train"])


def test_bps_settings_key_the_cache(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, bps={"surface_samples": 300, "target": "surface"})
    dm.setup("test")
    ours, default = dm.datasets["test"].split.bps, fb_prepared.datasets["test"].split.bps
    assert ours.shape == default.shape and not torch.equal(ours, default)
    assert fb_prepared.datasets["train"].split.bps is None  # random frames: computed per batch, not cached
    with pytest.raises(ValueError, match="BPSOptions.surface_samples"):
        _make(fb_prepared.root, fb_tiny_clip, bps={"surface_samples": -5})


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
    with pytest.raises(FileNotFoundError, match="python -m mamihoi.synthetic --root"):
        dm.prepare_data()
    with pytest.raises(ValueError, match="val_split"):
        _make(tmp_path, fb_tiny_clip, val_split="nope")


def test_state_dict_carries_stats(fb_prepared, fb_tiny_clip, tmp_path):
    state = fb_prepared.state_dict()
    other = _make(tmp_path, fb_tiny_clip)
    other.load_state_dict(state)
    torch.testing.assert_close(other.representation.stat_max, fb_prepared.representation.stat_max)


def _synthetic_root(root):
    from mamihoi.synthetic import generate_dataset

    generate_dataset(root, num_sequences=3, seed=0, sdf_grid_dim=8)
    return root


def test_reads_a_generated_dataset(tmp_path, fb_tiny_clip):
    dm = _make(_synthetic_root(tmp_path / "synthetic"), fb_tiny_clip)
    dm.setup("fit")  # without a Trainer, setup runs prepare_data itself
    batch = validate_batch(next(iter(dm.train_dataloader())))
    assert len(dm.datasets["val"]) == 1 and len(dm.object_library) >= 1
    assert all(name.startswith("sub") for name in batch["seq_name"])
    assert (tmp_path / "synthetic" / "train_diffusion_manip_seq_joints24.p").is_file()


def test_worker_processes_give_the_same_batches(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, num_workers=1, eval_batch_size=1)
    dm.setup(None)
    loaders = (dm.test_dataloader, dm.train_dataloader)  # training: the sampler draws the random frames
    in_workers = [list(make()) for make in loaders]
    dm.num_workers = 0
    in_process = [list(make()) for make in loaders]
    assert [len(b["seq_name"]) for b in in_workers[0]] == [1, 1]
    for got, want in zip(in_workers, in_process):
        for a, b in zip(got, want):
            assert a["seq_name"] == b["seq_name"] and torch.equal(a["motion"], b["motion"])
            assert torch.equal(a["bps"], b["bps"])


def test_shuffle_order_depends_on_seed_and_epoch_only() -> None:
    first, again = EpochShuffleSampler(50, seed=3), EpochShuffleSampler(50, seed=3)
    first.set_epoch(4)
    again.set_epoch(4)  # a resumed run: a new sampler told the epoch
    assert list(first) == list(again)
    assert sorted(first) == list(range(50))
    again.set_epoch(5)
    assert list(again) != list(first)
    assert list(EpochShuffleSampler(50, seed=4)) != list(EpochShuffleSampler(50, seed=3))
    draws = EpochSampler(50, seed=3, frame_draws=True)
    draws.set_epoch(4)
    assert [i for i, _ in draws] == list(first)  # the same order, plus a draw per item
    assert list(draws) == list(draws) and len({d for _, d in draws}) == 50
    ordered = EpochSampler(5, seed=3, shuffle=False, frame_draws=True)
    assert [i for i, _ in ordered] == list(range(5))


def test_short_test_sequences_can_be_kept(fb_prepared, fb_tiny_clip):
    dm = _make(fb_prepared.root, fb_tiny_clip, windows={"full_test_windows": False})
    dm.setup("test")
    assert sorted(dm.datasets["test"].split.windows.length.tolist()) == [95, 95, 120, 120]


def test_a_cut_off_cache_file_is_rebuilt(tmp_path, fb_tiny_clip):
    write_fake_dataset(tmp_path / "d")
    dm = _make(tmp_path / "d", fb_tiny_clip)
    dm.setup("test")
    before = dm.datasets["test"].__getitems__([0, 1])
    (entry,) = dm.cache_dir.glob("test-*.pt")
    data = entry.read_bytes()
    entry.write_bytes(data[: len(data) // 2])
    again = _make(tmp_path / "d", fb_tiny_clip)
    again.prepare_data()  # as a Trainer runs it
    again.setup("test")
    after = again.datasets["test"].__getitems__([0, 1])
    assert entry.stat().st_size == len(data)
    for key, value in before.items():
        assert value == after[key] if isinstance(value, list) else torch.equal(value, after[key]), key


def test_paths_are_stored_as_strings_in_hparams(fb_prepared) -> None:
    assert isinstance(fb_prepared.hparams["root"], str)
    assert fb_prepared.hparams["cache_dir"] is None  # the default stays None, not "None"


def test_shipped_sdf_folder_can_be_ignored(tmp_path, fb_tiny_clip):
    dm = _make(_synthetic_root(tmp_path / "synthetic"), fb_tiny_clip)
    dm.setup("test")
    assert all(g.rotation is not None for g in dm.object_library.sdf_grids)  # release files, release frame
    own = _make(tmp_path / "synthetic", fb_tiny_clip, sdf={"use_shipped": False})
    own.setup("test")
    assert all(g.rotation is None for g in own.object_library.sdf_grids)
    assert list((own.cache_dir / "sdf").glob("*.ply.npy"))  # computed here and cached
    points = torch.from_numpy(np.asarray(dm.object_library.meshes[0].vertices)).float()[None]
    index = torch.zeros(1, dtype=torch.long)
    shipped, computed = dm.object_library.sdf(points, index), own.object_library.sdf(points, index)
    for values, grid in ((shipped, dm.object_library.sdf_grids[0]), (computed, own.object_library.sdf_grids[0])):
        assert values.abs().median() < grid.voxel_size.max()  # both put the vertices on the surface (8^3 grids)


def test_release_basis_file_and_eval_frame_seed(fb_prepared, fb_tiny_clip, tmp_path):
    """The release loads its basis from ``bps.pt`` (``{'obj': [1, 1024, 3]}``, chois_release
    ``CanoObjectTrajDataset.prep_bps_data``); the evaluation frames follow ``eval_frame_seed``, not ``seed``."""
    basis = torch.rand(1, 1024, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64) - 0.5
    torch.save({"obj": basis.float()}, tmp_path / "bps.pt")
    dm = _make(fb_prepared.root, fb_tiny_clip, bps={"basis": str(tmp_path / "bps.pt")}, cache_dir=tmp_path / "c1")
    dm.setup("test")
    batch = dm.datasets["test"].__getitems__([0])
    verts = _posed_vertices_canonical(dm, batch, 0, int(batch["ref_frame"][0]))
    query = basis[0].float().double().numpy() + verts.mean(0)
    nearest = verts[((query[:, None] - verts[None]) ** 2).sum(-1).argmin(1)]
    assert_rounding_close(batch["bps"][0].double(), nearest - query, n=3 + 2 + 2, dtype=torch.float32,
                          scale=float(np.abs(verts).max() + np.abs(query).max()))  # as in the test above
    other_seed = _make(fb_prepared.root, fb_tiny_clip, seed=7, cache_dir=tmp_path / "c2")
    other_seed.setup("test")
    assert torch.equal(other_seed.datasets["test"].split.ref_frame, fb_prepared.datasets["test"].split.ref_frame)
    other_frames = _make(fb_prepared.root, fb_tiny_clip, bps={"eval_frame_seed": 7}, cache_dir=tmp_path / "c3")
    other_frames.setup("test")
    assert not torch.equal(other_frames.datasets["test"].split.ref_frame, fb_prepared.datasets["test"].split.ref_frame)
    with pytest.raises(FileNotFoundError, match="bps.pt"):
        _make(fb_prepared.root, fb_tiny_clip, bps={"basis": str(tmp_path / "missing" / "bps.pt")})


def test_earlier_text_normalize_keywords_map_onto_text_normalise(tmp_path) -> None:
    """Both flat spellings (``text_normalize`` of the first release, ``text_normalise``) reach ``text.normalise``;
    ``text_normalize=None`` (what the flat constructor saved when it was not given) leaves it alone."""
    with pytest.warns(DeprecationWarning, match=r"text_normalize=\.\.\.\) is deprecated: use text=TextOptions"):
        oldest = HOIDataModule(tmp_path, text_normalize=True)
    with pytest.warns(DeprecationWarning):
        old = HOIDataModule(tmp_path, text_normalise=True, text_normalize=None)
    new = HOIDataModule(tmp_path, text=TextOptions(normalise=True))
    assert oldest.text_settings == old.text_settings == new.text_settings == {
        **HOIDataModule(tmp_path).text_settings, "normalize": True}
