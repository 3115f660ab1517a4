"""Every config in configs/ instantiates and runs a training step on the CPU (paper sizes, tiny data)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from _lt_fixtures import LT_DATA
from mamihoi.lightning.cli import cli_main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
EXPECTED = {
    "mamihoi.yaml": {"use_kha": True, "use_gapa": True, "gapa_tokens": "global"},
    "chois.yaml": {"use_kha": False, "use_gapa": False},
    "mamihoi_no_kha.yaml": {"use_kha": False, "use_gapa": True},
    "mamihoi_no_gapa.yaml": {"use_kha": True, "use_gapa": False},
    "mamihoi_dense.yaml": {"use_kha": True, "use_gapa": True, "gapa_tokens": "dense"},
    "finetune_adapters.yaml": {"use_kha": True, "use_gapa": True},
    "demo.yaml": {"use_kha": True, "use_gapa": True, "dim": 128},
}


def _overrides(root: Path, tmp_path: Path) -> list[str]:
    data = {**LT_DATA, "batch_size": 2, "eval_batch_size": 2, "num_workers": 0}
    args = ["--data.root", str(root)]
    for key, value in data.items():
        args += [f"--data.{key}", str(value) if not isinstance(value, list) else f"[{','.join(map(str, value))}]"]
    return args + ["--trainer.fast_dev_run", "1", "--trainer.accelerator", "cpu", "--trainer.devices", "1",
                   "--trainer.precision", "32-true", "--trainer.default_root_dir", str(tmp_path / "run"),
                   "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]


def test_every_config_is_covered() -> None:
    assert sorted(p.name for p in CONFIGS.glob("*.yaml")) == sorted([*EXPECTED, "evaluator.yaml"])


def test_evaluator_config_runs_a_training_step(cfg_root, tmp_path, monkeypatch) -> None:
    from mamihoi.lightning.evaluator import EvaluatorModule

    monkeypatch.chdir(tmp_path)
    cli = cli_main(["--config", str(CONFIGS / "evaluator.yaml"), *_overrides(cfg_root, tmp_path)], run=False)
    assert isinstance(cli.model, EvaluatorModule) and cli.model.hparams["motion_hidden"] == 1024
    before = {k: v.clone() for k, v in cli.model.state_dict().items()}
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    assert any(not torch.equal(v, before[k]) for k, v in cli.model.state_dict().items())


@pytest.mark.parametrize("name", [n for n in EXPECTED if n != "finetune_adapters.yaml"])
def test_config_runs_a_training_step(name, cfg_root, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    cli = cli_main(["--config", str(CONFIGS / name), *_overrides(cfg_root, tmp_path)], run=False)
    hparams = cli.model.denoiser.hparams
    assert {k: hparams[k] for k in EXPECTED[name]} == EXPECTED[name]
    assert hparams["max_frames"] == LT_DATA["window"]  # linked to data.window
    before = {k: v.clone() for k, v in cli.model.state_dict().items()}
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    assert any(not torch.equal(v, before[k]) for k, v in cli.model.state_dict().items())


def test_finetune_config_trains_only_the_adapters(cfg_root, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    overrides = _overrides(cfg_root, tmp_path)
    baseline = cli_main(["--config", str(CONFIGS / "chois.yaml"), *overrides], run=False).model
    checkpoint = tmp_path / "baseline.ckpt"
    torch.save({"state_dict": baseline.state_dict()}, checkpoint)
    cli = cli_main(["--config", str(CONFIGS / "finetune_adapters.yaml"), *overrides,
                    "--model.init_from_baseline", str(checkpoint)], run=False)
    cli.trainer.fit(cli.model, cli.datamodule)
    assert cli.trainer.global_step == 1
    trained = cli.model.denoiser.state_dict()
    for key, value in baseline.denoiser.state_dict().items():
        assert torch.equal(trained[key], value), f"{key} moved although only the adapters train"
    assert sum(p.requires_grad for p in cli.model.denoiser.kha.parameters()) > 0
