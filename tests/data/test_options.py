"""HOIDataModule's option groups (mamihoi.data.options): YAML through the CLI parser gives the datamodule the flat
keywords of the earlier release gave, defaults are declared once, earlier keywords and checkpoints still work."""

from __future__ import annotations

import inspect
import re
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from lightning.pytorch.cli import LightningArgumentParser

from mamihoi.data import BPSOptions, HOIDataModule, ReaderOptions, SDFOptions, TextOptions, WindowOptions
from mamihoi.data.cache import cache_key
from mamihoi.data.fullbody import ReaderConfig
from mamihoi.data.options import GROUPS, LOADER_NAMES, upgrade_settings
from mamihoi.data.windows import WindowConfig
from mamihoi.format import protocol
from mamihoi.format.representation import MinMaxStats

#: non-default values of every group, as a YAML ``data:`` section states them
GROUPED_YAML = """
root: {root}
reader: {{train_subjects: [1, 2, 3], test_subjects: [4], skip_objects: [mop], scale_tolerance: 0.01,
         missing_text: skip}}
windows: {{length: 64, stride: 16, min_length: 8, tail_windows: false, full_test_windows: false,
          canonical_heading: left_hip, waypoint_frames: [10, 20]}}
text: {{model_name: RN50, pretrained: /weights/clip.bin, normalise: true, device: cuda:1}}
bps: {{target: surface, surface_samples: 123, frame: first, basis: {basis}, eval_frame_seed: 5, workers: 2}}
sdf: {{grid_dim: 32, use_shipped: false}}
batch_size: 3
"""


def _flat(root: str, basis: str) -> dict[str, Any]:
    """The same settings as the earlier release's flat keywords (its constructor signature, written out here)."""
    return dict(root=root, train_subjects=(1, 2, 3), test_subjects=(4,), skip_objects=("mop",), scale_tolerance=0.01,
                missing_text="skip", window=64, stride=16, min_window_length=8, tail_windows=False,
                full_test_windows=False, canonical_heading="left_hip", waypoint_frames=(10, 20),
                text_model_name="RN50", text_pretrained="/weights/clip.bin", text_normalise=True,
                text_device="cuda:1", bps_target="surface", bps_surface_samples=123, bps_frame="first",
                bps_basis=basis, eval_frame_seed=5, bps_workers=2, sdf_grid_dim=32, use_shipped_sdf=False,
                batch_size=3)


def _earlier_hparams(root: str, basis: str | None) -> dict[str, Any]:
    """``datamodule_hyper_parameters`` as the earlier release saved them: every flat keyword, from the CLI."""
    return {**_flat(root, basis), "eval_batch_size": None, "num_workers": 0, "pin_memory": False,
            "body_model_folder": None, "cache_dir": None, "val_split": "test", "val_fraction": 0.1, "shuffle": True,
            "drop_last": False, "seed": 0, "text_normalize": None,
            "_instantiator": "lightning.pytorch.cli.instantiate_module"}


def _settings(dm: HOIDataModule) -> dict[str, Any]:
    """What the datamodule builds with: the windows, reader, text, geometry and loader settings, and cache keys."""
    dm._files_fingerprint = []  # the cache key without reading the (absent) dataset files
    return {"window": dm.window_config, "reader": dm.reader_config, "text": dm.text_settings,
            "text_device": dm.text_device, "sdf": (dm.sdf_grid_dim, dm.use_shipped_sdf),
            "bps": (dm.bps_target, dm.bps_surface_samples, dm.bps_frame, dm.eval_frame_seed, dm.bps_workers),
            "basis": dm.bps_basis.tolist(), "loader": (dm.batch_size, dm.eval_batch_size, dm.seed),
            "keys": [cache_key(dm._key_parts(e)) for e in ("meta", "train", "test", "stats")],
            "hparams": dict(dm.hparams)}


@pytest.fixture
def basis(tmp_path) -> str:
    path = tmp_path / "bps.pt"
    torch.save({"obj": torch.rand(1, 1024, 3, generator=torch.Generator().manual_seed(2)) - 0.5}, path)
    return str(path)


def _from_yaml(text: str) -> HOIDataModule:
    parser = LightningArgumentParser(exit_on_error=False)
    parser.add_lightning_class_args(HOIDataModule, "data")
    return parser.instantiate_classes(parser.parse_string(yaml.safe_dump({"data": yaml.safe_load(text)}))).data


def test_groups_from_yaml_build_what_the_flat_keywords_built(tmp_path, basis) -> None:
    grouped = _from_yaml(GROUPED_YAML.format(root=tmp_path, basis=basis))
    with pytest.warns(DeprecationWarning):
        flat = HOIDataModule(**_flat(str(tmp_path), basis))
    assert _settings(grouped) == _settings(flat)
    assert grouped.window_config == WindowConfig(window=64, stride=16, min_length=8, tail_windows=False,
                                                 waypoint_frames=(10, 20), full_test_windows=False, heading="left_hip")
    assert grouped.reader_config == ReaderConfig(train_subjects=(1, 2, 3), test_subjects=(4,), skip_objects=("mop",),
                                                 min_length=8, scale_tolerance=0.01, missing_text="skip")
    assert grouped.text_settings == {"model_name": "RN50", "pretrained": "/weights/clip.bin", "normalize": True}
    assert torch.equal(grouped.bps_basis, torch.load(basis)["obj"][0].float())
    assert grouped.options["sdf"] == SDFOptions(grid_dim=32, use_shipped=False)
    default = HOIDataModule(tmp_path)
    assert all(a != b for a, b in zip(_settings(grouped)["keys"], _settings(default)["keys"]))


def test_one_group_from_yaml_leaves_the_others_at_their_defaults(tmp_path) -> None:
    dm = _from_yaml(f"root: {tmp_path}\nwindows: {{length: 100}}\nbps: {{frame: first}}")
    assert dm.options == {**HOIDataModule(tmp_path).options, "windows": WindowOptions(length=100),
                          "bps": BPSOptions(frame="first")}
    assert dm.window_config.window == 100 and dm.window_config.stride == protocol.WINDOW_STRIDE_FRAMES


def test_a_flat_keyword_is_deprecated_with_its_new_place(tmp_path) -> None:
    message = "HOIDataModule(window=...) is deprecated: use windows=WindowOptions(length=...)"
    with pytest.warns(DeprecationWarning, match=re.escape(message)):
        HOIDataModule(tmp_path, window=100)
    with pytest.warns(DeprecationWarning, match=re.escape("use bps=BPSOptions(frame=...)")):
        HOIDataModule(tmp_path, bps_frame="first")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the groups themselves warn about nothing
        HOIDataModule(tmp_path, windows=WindowOptions(length=100), bps=BPSOptions(frame="first"))


def test_a_flat_keyword_with_its_group_is_a_one_line_error(tmp_path) -> None:
    with pytest.raises(ValueError, match=re.escape("window= and windows= both given; set windows=WindowOptions("
                                                   "length=...) alone")) as error:
        HOIDataModule(tmp_path, windows=WindowOptions(stride=10), window=100)
    assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match="text_pretrained= and text= both given"):
        HOIDataModule(tmp_path, text=TextOptions(), text_pretrained="x.bin")  # given, even if equal to the default
    with pytest.warns(DeprecationWarning):  # a flat keyword of another group mixes with nothing
        dm = HOIDataModule(tmp_path, windows=WindowOptions(length=100), sdf_grid_dim=16)
    assert dm.window_config.window == 100 and dm.sdf_grid_dim == 16


def test_unknown_keywords_and_group_fields_are_named(tmp_path) -> None:
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['windw'\]"):
        HOIDataModule(tmp_path, windw=100)
    with pytest.raises(TypeError, match=r"WindowOptions has no option\(s\) \['window'\]"):
        HOIDataModule(tmp_path, windows={"window": 100})


def test_defaults_are_declared_once() -> None:
    assert WindowOptions().waypoint_frames is protocol.WAYPOINT_FRAMES
    assert WindowOptions().length is protocol.WINDOW_FRAMES and WindowOptions().stride is protocol.WINDOW_STRIDE_FRAMES
    assert ReaderOptions().train_subjects is protocol.TRAIN_SUBJECTS
    assert ReaderOptions().test_subjects is protocol.TEST_SUBJECTS
    assert ReaderOptions().skip_objects is protocol.SKIPPED_OBJECTS
    # the datamodule's defaults are the lower-level configs' (as the flat constructor's were)
    dm = HOIDataModule("unused")
    assert dm.window_config == WindowConfig() and dm.reader_config == ReaderConfig()
    from mamihoi.data.objects import ObjectLibrary
    from mamihoi.data.text_encoder import CLIPTextEncoder

    assert TextOptions().model_name == inspect.signature(CLIPTextEncoder).parameters["model_name"].default
    assert SDFOptions().grid_dim == inspect.signature(ObjectLibrary.from_root).parameters["sdf_grid_dim"].default


def test_every_keyword_is_a_group_or_a_loader_setting() -> None:
    parameters = [p for p in inspect.signature(HOIDataModule).parameters.values() if p.kind != p.VAR_KEYWORD]
    assert sorted(p.name for p in parameters) == sorted([*GROUPS, *LOADER_NAMES])
    assert all(isinstance(p.default, GROUPS[p.name]) for p in parameters if p.name in GROUPS)


def test_earlier_flat_hparams_load(tmp_path, basis) -> None:
    """A checkpoint of the earlier release (flat ``datamodule_hyper_parameters``, with the CLI's instantiator key)
    loads through ``upgrade_settings`` and ``load_from_checkpoint`` into today's groups."""
    earlier = _earlier_hparams(str(tmp_path), basis)
    today = _from_yaml(GROUPED_YAML.format(root=tmp_path, basis=basis))
    upgraded = upgrade_settings(earlier)
    assert set(upgraded) == {*GROUPS, *LOADER_NAMES}
    assert _settings(HOIDataModule(**upgraded)) == _settings(today)
    stats = MinMaxStats(min=-torch.arange(75.0), max=torch.arange(75.0) + 1).to_dict()
    torch.save({"datamodule_hyper_parameters": earlier, "HOIDataModule": {"stats": stats}}, tmp_path / "earlier.ckpt")
    torch.save({"datamodule_hyper_parameters": dict(today.hparams)}, tmp_path / "today.ckpt")
    loaded = HOIDataModule.load_from_checkpoint(tmp_path / "earlier.ckpt")  # weights_only: plain values only
    assert _settings(loaded) == _settings(today)
    assert loaded.representation.stats.to_dict() == stats
    again = HOIDataModule.load_from_checkpoint(tmp_path / "today.ckpt", root=str(Path(tmp_path) / "elsewhere"))
    assert _settings(again)["window"] == today.window_config and again.root == Path(tmp_path) / "elsewhere"
    assert upgrade_settings(today.hparams) == dict(today.hparams)  # grouped hparams are today's already
