"""configs/: base.yaml plus overlays. Each composed config builds the model it names, runs a training step on the
CPU (paper sizes, tiny data), and equals the flat config of the earlier release it replaces, value for value."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml

from tests.lightning._lt_fixtures import LT_DATA, LT_WINDOW
from mamihoi.data.datamodule import HOIDataModule
from mamihoi.data.options import FLAT_NAMES
from mamihoi.lightning._cli_support import MaMiHOIArgumentParser
from mamihoi.lightning.cli import ROOT_PLACEHOLDER, MaMiHOICLI, cli_main
from mamihoi.lightning.module import HOIDiffusionModule
from mamihoi.lightning.options import FLAT_NAMES as MODEL_FLAT_NAMES
from mamihoi.models import BackboneOptions, GAPAOptions, KHAOptions
from mamihoi.models.options import group_dicts, upgrade_init_args

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: the flat configs of the earlier release (one file per run, about five lines apart)
LEGACY = Path(__file__).resolve().parent / "legacy"
_DEMO_BACKBONE = BackboneOptions(dim=128, depth=2, heads=4, dim_head=32, ff_dim=256, dropout=0.0, bps_hidden=256,
                                 bps_code_dim=64, time_hidden_dim=128)
_DEMO_GAPA = GAPAOptions(geometry_dim=64, heads=2, dim_head=32, psi_hidden=32)
#: overlay -> the denoiser's option groups it must build (max_frames is linked to data.window)
EXPECTED: dict[str, dict[str, Any]] = {
    "mamihoi.yaml": {"backbone": BackboneOptions(), "kha": KHAOptions(), "gapa": GAPAOptions()},
    "chois.yaml": {"backbone": BackboneOptions(), "kha": None, "gapa": None},
    "mamihoi_no_kha.yaml": {"backbone": BackboneOptions(), "kha": None, "gapa": GAPAOptions()},
    "mamihoi_no_gapa.yaml": {"backbone": BackboneOptions(), "kha": KHAOptions(), "gapa": None},
    "mamihoi_dense.yaml": {"backbone": BackboneOptions(), "kha": KHAOptions(), "gapa": GAPAOptions(tokens="dense")},
    "finetune_adapters.yaml": {"backbone": BackboneOptions(), "kha": KHAOptions(), "gapa": GAPAOptions()},
    "demo.yaml": {"backbone": _DEMO_BACKBONE, "kha": KHAOptions(), "gapa": _DEMO_GAPA},
}


class _ParseOnly(MaMiHOICLI):
    """The CLI's parser and config composition without building anything."""

    def before_instantiate_classes(self) -> None:
        pass

    def instantiate_classes(self) -> None:
        pass

    def after_instantiate_classes(self) -> None:
        pass


def _parsed(*configs: Path) -> dict[str, Any]:
    args = [a for c in configs for a in ("--config", str(c))]
    cli = _ParseOnly(HOIDiffusionModule, HOIDataModule, args=args, run=False, seed_everything_default=0,
                     parser_class=MaMiHOIArgumentParser, parser_kwargs={"exit_on_error": False})
    config = cli.config.as_dict()
    config.pop("config", None)  # the --config file names themselves
    root = config["trainer"]["default_root_dir"]
    for callback in config["trainer"]["callbacks"] or []:  # what after_instantiate_classes resolves
        output_dir = callback["init_args"].get("output_dir")
        if isinstance(output_dir, str):
            callback["init_args"]["output_dir"] = output_dir.replace(ROOT_PLACEHOLDER, root)
    return config


def _legacy(name: str, tmp_path: Path) -> Path:
    """The earlier flat config with its flat denoiser, model and data keywords translated (the only changes to the
    file): the model and data keys onto the option groups they moved to, stated only where the earlier file stated
    them."""
    config = yaml.safe_load((LEGACY / name).read_text())
    denoiser = config["model"]["denoiser"]
    denoiser["init_args"] = upgrade_init_args(denoiser["init_args"])
    for section, names in (("model", MODEL_FLAT_NAMES), ("data", FLAT_NAMES)):
        flat = config.get(section) or {}
        config[section] = {k: v for k, v in flat.items() if k not in names}
        for key in [k for k in flat if k in names]:
            group, field = names[key]
            config[section].setdefault(group, {})[field] = flat[key]
    path = tmp_path / f"legacy_{name}"
    path.write_text(yaml.safe_dump(config))
    return path


def _overrides(root: Path, tmp_path: Path) -> list[str]:
    data = {**LT_DATA, "batch_size": 2, "eval_batch_size": 2, "num_workers": 0}
    leaves = {f"{k}.{f}" if isinstance(v, dict) else k: v[f] if isinstance(v, dict) else v
              for k, v in data.items() for f in (v if isinstance(v, dict) else [None])}
    args = ["--data.root", str(root)]
    for key, value in leaves.items():
        args += [f"--data.{key}", str(value) if not isinstance(value, list) else f"[{','.join(map(str, value))}]"]
    return args + ["--trainer.fast_dev_run", "1", "--trainer.accelerator", "cpu", "--trainer.devices", "1",
                   "--trainer.precision", "32-true", "--trainer.default_root_dir", str(tmp_path / "run"),
                   "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]


def test_every_config_is_covered() -> None:
    assert sorted(p.name for p in CONFIGS.glob("*.yaml")) == sorted([*EXPECTED, "base.yaml", "evaluator.yaml"])
    assert sorted(p.name for p in LEGACY.glob("*.yaml")) == sorted(EXPECTED)


def test_evaluator_config_runs_a_training_step(cfg_root, tmp_path, monkeypatch) -> None:
    from mamihoi.lightning.evaluator import EvaluatorModule

    monkeypatch.chdir(tmp_path)
    cli = cli_main(["--config", str(CONFIGS / "evaluator.yaml"), *_overrides(cfg_root, tmp_path)], run=False)
    assert isinstance(cli.model, EvaluatorModule) and cli.model.hparams["motion_hidden"] == 1024
    before = {k: v.clone() for k, v in cli.model.state_dict().items()}
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    assert any(not torch.equal(v, before[k]) for k, v in cli.model.state_dict().items())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_overlay_states_its_command_and_only_its_difference(name: str) -> None:
    text = (CONFIGS / name).read_text()
    assert f"--config configs/base.yaml --config configs/{name}" in text
    overlay, base = yaml.safe_load(text), yaml.safe_load((CONFIGS / "base.yaml").read_text())

    def leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(tree, dict):
            return {k: v for key, sub in tree.items() for k, v in leaves(sub, f"{prefix}{key}.").items()}
        return {prefix[:-1]: tree}

    same = {k: v for k, v in leaves(overlay).items() if leaves(base).get(k, object()) == v}
    assert not same, f"{name} repeats base.yaml: {same}"


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_composed_config_equals_the_earlier_flat_one(name: str, tmp_path: Path) -> None:
    composed, legacy = _parsed(CONFIGS / "base.yaml", CONFIGS / name), _parsed(_legacy(name, tmp_path))
    if name == "demo.yaml":  # base.yaml states Lightning's default precision, the flat demo left it unset
        assert composed["trainer"].pop("precision") == "32-true" and legacy["trainer"].pop("precision") is None
    assert composed == legacy
    denoiser = composed["model"]["denoiser"]["init_args"]
    expected = group_dicts(EXPECTED[name])
    expected["backbone"]["max_frames"] = composed["data"]["windows"]["length"]  # the link -> max_frames
    assert {k: denoiser[k] for k in expected} == expected


def test_an_overlay_without_its_base_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"chois\.yaml is an overlay on base\.yaml: give the base first"):
        cli_main(["--config", str(CONFIGS / "chois.yaml")], run=False)


@pytest.mark.parametrize("name", [n for n in sorted(EXPECTED) if n != "finetune_adapters.yaml"])
def test_config_runs_a_training_step(name, cfg_root, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    cli = cli_main(["--config", str(CONFIGS / "base.yaml"), "--config", str(CONFIGS / name),
                    *_overrides(cfg_root, tmp_path)], run=False)
    options = cli.model.denoiser.options
    assert options["kha"] == EXPECTED[name]["kha"] and options["gapa"] == EXPECTED[name]["gapa"]
    assert options["backbone"].max_frames == LT_WINDOW  # linked to data.windows.length
    writers = [c for c in cli.trainer.callbacks if hasattr(c, "output_dir")]
    assert all(re.fullmatch(re.escape(str(tmp_path / "run")) + r"(/predict)?", str(c.output_dir)) for c in writers)
    before = {k: v.clone() for k, v in cli.model.state_dict().items()}
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    assert any(not torch.equal(v, before[k]) for k, v in cli.model.state_dict().items())


def test_finetune_config_trains_only_the_adapters(cfg_root, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    overrides = _overrides(cfg_root, tmp_path)
    base = ["--config", str(CONFIGS / "base.yaml")]
    baseline = cli_main([*base, "--config", str(CONFIGS / "chois.yaml"), *overrides], run=False).model
    checkpoint = tmp_path / "baseline.ckpt"
    torch.save({"state_dict": baseline.state_dict()}, checkpoint)
    cli = cli_main([*base, "--config", str(CONFIGS / "finetune_adapters.yaml"), *overrides,
                    "--model.init_from_baseline", str(checkpoint)], run=False)
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    trained = cli.model.denoiser.state_dict()
    for key, value in baseline.denoiser.state_dict().items():
        assert torch.equal(trained[key], value), f"{key} moved although only the adapters train"
    assert sum(p.requires_grad for p in cli.model.denoiser.kha.parameters()) > 0
