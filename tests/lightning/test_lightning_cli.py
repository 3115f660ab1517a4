"""`mamihoi fit|test|predict` through LightningCLI: linked arguments, saved configs, clear errors, checkpoints."""

from __future__ import annotations

import numpy as np
import yaml

from tests.lightning._lt_fixtures import tiny_config
from mamihoi.cli import main
from mamihoi.viz.export import NPZ_KEYS


def test_print_config_and_linked_arguments(lt_root, tmp_path, capsys) -> None:
    config = tiny_config(tmp_path / "c.yaml", lt_root)
    assert main(["fit", "--config", str(config), "--print_config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["denoiser"]["class_path"] == "mamihoi.models.MaMiHOI"
    assert printed["data"]["windows"]["waypoint_frames"] == [8, 16, 24]
    assert "waypoint_frames" not in printed["model"]["evaluation"]  # a link target: from data.windows.waypoint_frames

    from mamihoi.lightning.cli import cli_main

    cli = cli_main(["--config", str(config)], run=False)
    assert cli.model.options["evaluation"].waypoint_frames == (8, 16, 24)
    assert cli.model.denoiser.hparams["backbone"]["max_frames"] == 32 == cli.datamodule.window_config.window


def test_unknown_key_wrong_type_and_missing_root_are_reported(lt_root, tmp_path, capsys) -> None:
    config = str(tiny_config(tmp_path / "c.yaml", lt_root))
    assert main(["fit", "--config", config, "--model.objective.fk_wieght", "1"]) == 2
    assert "fk_wieght" in capsys.readouterr().err
    assert main(["fit", "--config", config, "--model.objective.fk_weight", "heavy"]) == 2
    assert "fk_weight" in capsys.readouterr().err
    assert main(["fit", "--config", config, "--data.root", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert "nowhere" in err and "python -m mamihoi.synthetic" in err


def test_fit_test_predict_from_the_command_line(lt_root, tmp_path) -> None:
    writer = {"class_path": "mamihoi.lightning.callbacks.HOIPredictionWriter",
              "init_args": {"output_dir": str(tmp_path / "predict"), "preview": True, "max_previews": 1}}
    metrics = {"class_path": "mamihoi.lightning.callbacks.MetricsWriter",
               "init_args": {"output_dir": str(tmp_path / "metrics")}}
    ema = {"class_path": "lightning.pytorch.callbacks.EMAWeightAveraging",
           "init_args": {"decay": 0.9, "use_buffers": False}}
    config = str(tiny_config(tmp_path / "c.yaml", lt_root, trainer={
        "limit_val_batches": 1, "callbacks": [ema, writer, metrics]}))
    assert main(["fit", "--config", config]) == 0
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["model"]["denoiser"]["init_args"]["backbone"]["dim"] == 32
    checkpoint = next((tmp_path / "run" / "checkpoints").glob("*.ckpt"))
    assert main(["fit", "--config", config]) == 2  # a fresh fit refuses a folder holding another run's checkpoints
    assert main(["fit", "--config", config, "--ckpt_path", str(checkpoint), "--trainer.max_steps", "3"]) == 0
    checkpoint = max((tmp_path / "run" / "checkpoints").glob("*.ckpt"), key=lambda p: p.stat().st_mtime)

    assert main(["test", "--config", config, "--ckpt_path", str(checkpoint)]) == 0
    table = (tmp_path / "metrics" / "metrics.md").read_text()
    assert "test/Te_cm" in table and "test/CF1" in table

    assert main(["predict", "--config", config, "--ckpt_path", str(checkpoint)]) == 0
    written = sorted(p.name for p in (tmp_path / "predict").iterdir())
    npz = [name for name in written if name.endswith(".npz")]
    assert len(npz) == 4 and sum(name.endswith(".gif") for name in written) == 1
    arrays = np.load(tmp_path / "predict" / npz[0])
    assert set(arrays.files) == set(NPZ_KEYS) and arrays["global_jpos"].shape[1:] == (24, 3)

    from mamihoi.lightning import HOIDiffusionModule

    module = HOIDiffusionModule.load_from_checkpoint(checkpoint)  # rebuilt from the CLI's saved config
    assert module.denoiser.hparams["backbone"]["dim"] == 32 and module.normalisation is not None


def test_fit_help_is_short_and_types_the_denoiser_against_our_base_class(capsys) -> None:
    """`mamihoi fit --help` was 1,530 lines (the denoiser typed nn.Module listed every torch module class)."""
    from mamihoi.cli import main

    assert main(["fit", "--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) < 300 and lines[0].startswith("usage: mamihoi fit [-h]")
    denoiser = next(i for i, line in enumerate(lines) if line.lstrip().startswith("--model.denoiser DENOISER"))
    assert "HOIDenoiser" in " ".join(lines[denoiser:denoiser + 3])
    assert not any("torch.nn.modules" in line or "known subclasses" in line for line in lines)
