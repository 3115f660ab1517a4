"""EvaluatorModule through the CLI (configs/evaluator.yaml) and PerceptualMetrics in a diffusion model's test."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch
import yaml

from tests.lightning._lt_fixtures import LT_DATA, datamodule, tiny_denoiser
from mamihoi.cli import main
from mamihoi.diffusion import DiffusionSampler
from mamihoi.lightning import HOIDiffusionModule, PerceptualMetrics
from mamihoi.lightning.evaluator import EvaluatorModule, load_evaluator

CONFIG = Path(__file__).parents[2] / "configs" / "evaluator.yaml"
TINY = {"movement_hidden": 8, "movement_latent": 8, "motion_hidden": 16, "text_hidden": 8, "coemb_dim": 8,
        "pool_size": 4, "diversity_times": 3}  # the tiny test split has 4 windows


@pytest.fixture(scope="module")
def trained(lt_root, tmp_path_factory) -> tuple[Path, dict[str, torch.Tensor]]:
    """(checkpoint, test metrics) of the shipped evaluator config trained for 3 steps on the tiny dataset."""
    from mamihoi.lightning.cli import cli_main

    folder = tmp_path_factory.mktemp("evaluator")
    config = yaml.safe_load(CONFIG.read_text())
    config["trainer"] |= {"accelerator": "cpu", "devices": 1, "max_steps": 3, "max_epochs": None, "logger": False,
                          "enable_progress_bar": False, "enable_model_summary": False,
                          "limit_val_batches": 0, "default_root_dir": str(folder / "run")}
    config["model"]["init_args"] |= TINY
    config["data"] = {"root": str(lt_root), **LT_DATA, "num_workers": 0}
    path = folder / "evaluator.yaml"
    path.write_text(yaml.safe_dump(config))
    assert main(["fit", "--config", str(path)]) == 0
    checkpoint = folder / "run" / "checkpoints" / "last.ckpt"
    # the sizes come from the checkpoint (a larger GRU on the command line is overridden), the rest from the config
    cli = cli_main(["test", "--config", str(path), "--ckpt_path", str(checkpoint),
                    "--model.init_args.motion_hidden", "1024"])
    assert isinstance(cli.model, EvaluatorModule) and cli.model.hparams["motion_hidden"] == 16
    return checkpoint, dict(cli.trainer.callback_metrics)


def test_the_cli_trains_the_evaluator_and_tests_it_on_ground_truth(trained) -> None:
    checkpoint, metrics = trained
    keys = {"test/loss", "test/R_prec_top1", "test/R_prec_top2", "test/R_prec_top3", "test/MM_Dist",
            "test/Diversity", "test/R_prec_chance_top3"}
    assert keys <= set(metrics)
    assert metrics["test/R_prec_chance_top3"] == pytest.approx(3 / 4)
    r = [float(metrics[f"test/R_prec_top{k}"]) for k in (1, 2, 3)]
    assert r == sorted(r) and all(v in (0.0, 0.25, 0.5, 0.75, 1.0) for v in r)  # 4 windows in one pool
    evaluator = load_evaluator(str(checkpoint))
    # the statistics of the training windows travel in the checkpoint
    assert not torch.equal(evaluator.normalisation.stat_min, -torch.ones(75))
    assert evaluator.config["coemb_dim"] == 8 and not evaluator.training


def test_perceptual_metrics_join_the_diffusion_test_table(trained, lt_root, tmp_path) -> None:
    checkpoint, evaluator_metrics = trained
    sampler = DiffusionSampler(sampler="dpmpp", steps=2)
    module = HOIDiffusionModule(tiny_denoiser(), val_sampler=sampler, test_sampler=sampler,
                                waypoint_frames=(8, 16, 24))
    callback = PerceptualMetrics(str(checkpoint), pool_size=4, diversity_times=3)
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=str(tmp_path), callbacks=[callback])
    with pytest.warns(UserWarning, match="never fitted"):
        trainer.test(module, datamodule(lt_root))
    metrics = trainer.callback_metrics
    assert {"test/FID", "test/R_prec_top3", "test/MM_Dist", "test/Diversity", "test/Te_cm"} <= set(metrics)
    assert float(metrics["test/FID"]) > 0 and torch.isfinite(metrics["test/FID"])
    # the ground-truth columns are the evaluator's own test: same windows, same pools, same pairs
    for k in (1, 2, 3):
        assert float(metrics[f"test/GT_R_prec_top{k}"]) == pytest.approx(float(evaluator_metrics[f"test/R_prec_top{k}"]))
    assert float(metrics["test/GT_Diversity"]) == pytest.approx(float(evaluator_metrics["test/Diversity"]), rel=1e-5)
    from mamihoi.lightning.legend import metrics_legend

    legend = metrics_legend(sorted(metrics))
    assert "not a mamihoi.metrics output" not in legend and "`test/FID` ↓ (dimensionless" in legend


def test_a_missing_or_wrong_checkpoint_is_named(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="configs/evaluator.yaml"):
        load_evaluator(str(tmp_path / "none.ckpt"))
    with pytest.raises(TypeError, match="test_step must return"):
        callback = PerceptualMetrics("unused")
        callback.on_test_batch_end(None, L.LightningModule(), None, {}, 0)
