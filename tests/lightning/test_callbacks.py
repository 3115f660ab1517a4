"""The prediction writer (npz / PLY / GIF per window, nothing half-written) and the metrics writer."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest

from tests.lightning._lt_fixtures import datamodule, tiny_denoiser
from mamihoi.diffusion import DiffusionSampler, GuidanceOptions
from mamihoi.lightning import (
    EvaluationOptions, HOIDiffusionModule, HOIPredictionWriter, MetricsWriter, metrics_markdown,
)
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
                                guidance=GuidanceOptions(names=("feet_on_floor",)),
                                evaluation=EvaluationOptions(metric_protocol="reference", sample_seed=4))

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


def _legend_lines(text: str) -> dict[str, str]:
    """Legend bullets of a metrics table, column -> line."""
    legend = text.split("scores the ground truth against itself")[0]
    lines = [line for line in legend.splitlines() if line.startswith("- `")]
    return {line[3:line.index("`", 3)]: line for line in lines}


def test_every_metric_column_has_a_legend_entry_with_unit_and_direction() -> None:
    """Units and directions are read here from each metric class's own metadata (output_units: 100 = cm;
    higher_is_better_by_key), independently of mamihoi.lightning.legend; a metric output without a legend
    description or ground-truth note fails."""
    from mamihoi.lightning.legend import DESCRIPTIONS, GROUND_TRUTH_NOTES
    from mamihoi.metrics import (
        COLUMNS, ConditionMatching, FootQuality, GroundTruthDifference, HandObjectInteraction, HandPenetration,
    )

    expected = {}
    for cls in (ConditionMatching, FootQuality, HandObjectInteraction, HandPenetration, GroundTruthDifference):
        for name, factor in zip(cls.output_names, cls.output_units, strict=True):
            unit = "cm" if factor == 100.0 else "dimensionless"
            assert (factor == 100.0) == name.endswith("_cm"), name  # the suffix states the unit
            better = cls.higher_is_better_by_key[name]
            arrow, words = {True: ("↑", "higher is better"), False: ("↓", "lower is better"),
                            None: ("·", "no better direction")}[better]
            expected[name] = f"- `{name}` {arrow} ({unit}, {words}): "
    assert set(COLUMNS) <= set(expected)
    assert set(expected) <= set(DESCRIPTIONS) and set(expected) <= set(GROUND_TRUTH_NOTES)
    text = metrics_markdown({"ground truth": {}, "model": {}}, list(expected))
    lines = _legend_lines(text)
    assert set(lines) == set(expected)
    for name, start in expected.items():
        assert lines[name].startswith(start) and DESCRIPTIONS[name] in lines[name]
    assert "docs/metrics.md" in text and (Path(__file__).parents[2] / "docs" / "metrics.md").exists()
    assert expected["Te_cm"].startswith("- `Te_cm` ↓ (cm, lower") and expected["CF1"].startswith("- `CF1` ↑")
    assert expected["Cpct"].startswith("- `Cpct` · (dimensionless")


def test_ground_truth_notes_only_with_a_ground_truth_row() -> None:
    from mamihoi.lightning.legend import GROUND_TRUTH_NOTES

    with_gt = metrics_markdown({"ground truth": {"CF1": 1.0, "Hfeet_cm": 2.0}, "model": {"CF1": 0.5}})
    assert "ground truth against itself" in with_gt
    assert f"- `Hfeet_cm`: {GROUND_TRUTH_NOTES['Hfeet_cm']}." in with_gt
    assert "evaluation_metrics.py, compute_metrics" in with_gt  # CF1 of ground truth: why not always 1
    without = metrics_markdown({"model": {"CF1": 0.5}})
    assert "against itself" not in without and "- `CF1` ↑" in without
    assert "Columns" not in metrics_markdown({"model": {"CF1": 0.5}}, legend=False)


def test_metrics_writer_table_has_a_legend(tmp_path) -> None:
    class FakeTrainer:
        is_global_zero, global_rank, sanity_checking, log_dir = True, 0, False, str(tmp_path)
        callback_metrics = {"test/Te_cm": 1.5, "test/CF1": 0.5, "test/loss": 2.0}

    MetricsWriter().on_test_end(FakeTrainer(), None)
    lines = _legend_lines((tmp_path / "metrics.md").read_text())
    assert lines["test/Te_cm"].startswith("- `test/Te_cm` ↓ (cm, lower is better)")
    assert lines["test/CF1"].startswith("- `test/CF1` ↑ (dimensionless, higher is better)")
    assert lines["test/loss"] == "- `test/loss`: not a mamihoi.metrics output"
