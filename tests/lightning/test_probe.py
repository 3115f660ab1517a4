"""The HOI feature probe (mamihoi.lightning.probe, benchmarks/probe.py) end to end on a tiny trained checkpoint."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from tests._tolerance import assert_rounding_close
from tests.lightning._lt_fixtures import datamodule, tiny_denoiser



@pytest.fixture(scope="module")
def probe_checkpoint(lt_root, tmp_path_factory) -> Path:
    """The full model (KHA + GAPA, 2 blocks of width 32) fitted 2 steps on the tiny dataset."""
    import lightning as L

    from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule

    folder = tmp_path_factory.mktemp("probe_ckpt")
    trainer = L.Trainer(max_steps=2, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=str(folder))
    trainer.fit(HOIDiffusionModule(tiny_denoiser("full", depth=2),
                                   evaluation=EvaluationOptions(sample_every_n_epochs=0)),
                datamodule=datamodule(lt_root))
    trainer.save_checkpoint(folder / "probe.ckpt")
    return folder / "probe.ckpt"


@pytest.fixture(scope="module")
def probed(probe_checkpoint):
    from mamihoi.lightning.probe import load_checkpoint, probe_module, window_batches

    module, data = load_checkpoint(probe_checkpoint, stage="fit")
    batches = window_batches(data, batch_size=16, split="train")  # the tiny test split has one window per sequence
    return module, batches, probe_module(module, batches, timesteps=(10, 500), folds=3)


def test_probe_gives_one_finite_row_per_block(probed):
    module, batches, results = probed
    windows = sum(batch["motion"].shape[0] for batch in batches)
    assert sorted(results) == [10, 500]
    for result in results.values():
        assert result.windows == windows and [row["layer"] for row in result.rows] == [0, 1]
        for row in result.rows:
            for key in ("geometry_cos", "geometry_random_cos", "text_cos", "geometry_r2", "text_r2",
                        "bps_code_trunc_cos", "bps_code_r2"):
                assert math.isfinite(row[key]) and math.isfinite(row[f"{key}_std"]), key
        assert result.calibration.std == pytest.approx(32 ** -0.5, rel=0.1)
        # the geometry target is the BPS the windows are conditioned on
        torch.testing.assert_close(result.targets["geometry"],
                                   torch.cat([b["bps"].flatten(1) for b in batches]).double())
    # different timesteps see different inputs
    assert not torch.equal(results[10].hidden[1], results[500].hidden[1])


def test_a_layer_read_against_itself_has_r2_one(probed):
    from mamihoi.analysis import linear_probe_r2

    _, _, results = probed
    hidden = results[10].hidden[1]
    assert linear_probe_r2(hidden, hidden, folds=3, ridge=1e-12).mean == pytest.approx(1.0, abs=1e-6)


def test_recorded_hidden_states_are_the_last_blocks_output(probed):
    """Pooled hidden state of the last block = the mean of the backbone's final tokens over valid frames,
    recomputed here by a forward hook-free path: the output head is linear, so head(pooled) = mean(x0_hat)."""
    from mamihoi.diffusion import conditions_from_batch
    from mamihoi.diffusion.schedule import add_noise

    module, batches, results = probed
    batch = batches[0]
    x0 = batch["motion"]
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0), dtype=x0.dtype)
    t = torch.full((x0.shape[0],), 10, dtype=torch.long)
    with torch.no_grad():
        x0_hat = module.denoiser(add_noise(module.objective.scheduler, x0, noise, t), t, conditions_from_batch(batch))
    mask = batch["mask"].double()
    pooled_output = (x0_hat.double() * mask[..., None]).sum(1) / mask.sum(1, keepdim=True)
    head = module.denoiser.backbone.output_proj
    from_hidden = results[10].hidden[-1][: x0.shape[0]] @ head.weight.double().T + head.bias.double()
    # float32 hidden states and x0_hat (the head's dim-term sums; the pooling over frames) against float64 here
    assert_rounding_close(from_hidden, pooled_output, n=head.in_features + x0.shape[1] + 2, dtype=torch.float32)


def test_probe_is_deterministic_and_checks_its_timesteps(probed):
    from mamihoi.lightning.probe import probe_module

    module, batches, results = probed
    again = probe_module(module, batches[:2], timesteps=(10,), folds=3)
    torch.testing.assert_close(again[10].hidden[0], results[10].hidden[0][: again[10].windows])
    with pytest.raises(ValueError, match=r"each in \[0, 1000\)"):
        probe_module(module, batches, timesteps=(1000,))


def test_missing_data_folder_is_a_clear_error(probe_checkpoint, tmp_path):
    from mamihoi.lightning.probe import load_checkpoint

    with pytest.raises(FileNotFoundError, match="pass root="):
        load_checkpoint(probe_checkpoint, root=tmp_path / "nowhere")


def test_benchmark_script_writes_a_record(probe_checkpoint, tmp_path, monkeypatch):
    from tests.benchmarks._loader import load_benchmark_module

    monkeypatch.setenv("MAMIHOI_BENCH_RUN", str(tmp_path / "run"))
    for name in ("_common", "_results", "render"):  # what probe.py and Record.write import
        load_benchmark_module(name)
    script = load_benchmark_module("probe")
    script.main(["--ckpt_path", str(probe_checkpoint), "--label", "tiny", "--ckpt_path", str(probe_checkpoint),
                 "--label", "again", "--group", "g", "--group", "g", "--timesteps", "5", "--split", "train",
                 "--max_windows", "30", "--folds", "3"])
    record = json.loads((tmp_path / "run" / "probe.json").read_text())
    titles = [table["title"] for table in record["tables"]]
    assert titles[0].startswith("tiny (KHA + GAPA") and "t = 5, 30 train windows" in titles[0]
    assert titles[-1].startswith("Paper Table 6")
    rows = record["measurements"]["results"]["tiny"]["timesteps"]["5"]["rows"]
    assert len(rows) == 2 and record["tables"][0]["rows"][1]["layer"] == "Layer_1"
    assert record["tables"][0]["rows"][0]["geometry_r2"] == f"{rows[0]['geometry_r2']:.3f} +- " \
                                                          f"{rows[0]['geometry_r2_std']:.3f}"
    # the group's row: mean and (n - 1) std over its two checkpoints of each layer's value
    again = record["measurements"]["results"]["again"]["timesteps"]["5"]["rows"]
    values = torch.tensor([rows[0]["geometry_r2"], again[0]["geometry_r2"]], dtype=torch.float64)
    group = next(table for table in record["tables"] if table["title"].startswith("group g (2 checkpoints"))
    assert group["rows"][0]["geometry_r2"] == f"{values.mean():.3f} +- {abs(values[0] - values[1]) / 2 ** 0.5:.3f}"
