"""The prediction writer (npz / PLY / GIF per window, nothing half-written) and the metrics writer."""

from __future__ import annotations

import json

import lightning as L
import numpy as np
import pytest

from _lt_fixtures import datamodule, tiny_denoiser
from mamihoi.diffusion import DiffusionSampler
from mamihoi.lightning import HOIDiffusionModule, HOIPredictionWriter, MetricsWriter, metrics_markdown
from mamihoi.viz.export import NPZ_KEYS


def _predict(root, tmp_path, writer: HOIPredictionWriter, module: HOIDiffusionModule | None = None):
    dm = datamodule(root, eval_batch_size=1)
    module = module or HOIDiffusionModule(tiny_denoiser(), predict_sampler=DiffusionSampler(sampler="dpmpp", steps=2),
                                          sampling_progress=False)
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                        callbacks=[writer], default_root_dir=str(tmp_path))
    trainer.predict(module, dm, return_predictions=False)
    return dm, module


def test_predict_writes_every_window(lt_root, tmp_path) -> None:
    out = tmp_path / "out"
    writer = HOIPredictionWriter(str(out), write_ply=True, ply_every=10, preview=True, max_previews=1,
                                 preview_stride=8)
    dm, _ = _predict(lt_root, tmp_path, writer)
    test = dm.datasets["test"].split
    stems = sorted(test.seq_names)
    assert sorted(p.stem for p in out.glob("*.npz")) == stems
    assert len(list(out.glob("*.gif"))) == 1 and len(list(out.glob("*_ply"))) == len(stems)
    arrays = np.load(out / f"{stems[0]}.npz")
    assert set(arrays.files) == set(NPZ_KEYS)
    length = int(test.windows.length[test.seq_names.index(stems[0])])
    assert arrays["global_jpos"].shape == (length, 24, 3) and arrays["gt_obj_rot"].shape == (length, 3, 3)
    assert json.loads(str(arrays["sampler"]))["steps"] == 2
    plys = sorted((out / f"{stems[0]}_ply").iterdir())
    assert len(plys) == -(-length // 10)
    assert not [p for p in out.rglob("*") if p.name.endswith(".part")]


def test_interrupted_predict_leaves_no_half_written_files(lt_root, tmp_path, monkeypatch) -> None:
    calls = []
    original = HOIDiffusionModule.sample

    def fail_on_second_batch(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("machine lost")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(HOIDiffusionModule, "sample", fail_on_second_batch)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="machine lost"):
        _predict(lt_root, tmp_path, HOIPredictionWriter(str(out), preview=True, preview_stride=10))
    files = sorted(p.name for p in out.iterdir())
    assert len(files) == 2 and files[0].endswith(".gif") and files[1].endswith(".npz")  # window 1, complete
    assert set(np.load(out / files[1]).files) == set(NPZ_KEYS)
    import imageio.v3 as iio

    assert iio.imread(out / files[0], index=None).ndim == 4


def test_metrics_writer_and_table(tmp_path) -> None:
    text = metrics_markdown({"trained": {"Te_cm": 4.5, "CF1": 0.731}, "untrained": {"Te_cm": 120.0}},
                            ["Te_cm", "CF1"])
    assert text.splitlines()[2] == "| trained | 4.500 | 0.731 |"
    assert text.splitlines()[3] == "| untrained | 120.0 | - |"

    class FakeTrainer:
        is_global_zero, global_rank, sanity_checking, log_dir = True, 0, False, str(tmp_path)
        callback_metrics = {"test/Te_cm": 1.5, "train/loss": 3.0}

    MetricsWriter().on_test_end(FakeTrainer(), None)
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"test/Te_cm": 1.5}


def test_metrics_writer_records_what_produced_the_numbers(tmp_path) -> None:
    module = HOIDiffusionModule(tiny_denoiser(), test_sampler=DiffusionSampler(sampler="ddim", steps=7),
                                guidance=["feet_on_floor"], metric_protocol="reference", sample_seed=4)

    class FakeTrainer:
        is_global_zero, global_rank, sanity_checking, log_dir, ckpt_path = True, 0, False, str(tmp_path), "a.ckpt"
        callback_metrics = {"test/Te_cm": 1.5}

    MetricsWriter().on_test_end(FakeTrainer(), module)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["test/Te_cm"] == 1.5
    settings = written["settings"]
    assert (settings["sampler"], settings["steps"], settings["guidance"]) == ("ddim", 7, ["feet_on_floor"])
    assert (settings["metric_protocol"], settings["sample_seed"], settings["ckpt_path"]) == ("reference", 4, "a.ckpt")
    assert "Sampled with ddim (7 steps), guidance ['feet_on_floor']" in (tmp_path / "metrics.md").read_text()
