"""A 2-process CPU DDP fit through the CLI: it trains, and its sampled validation metrics are synchronised."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.lightning._lt_fixtures import LT_DATA, tiny_config
from mamihoi.data.datamodule import HOIDataModule
from mamihoi.metrics import COLUMNS


def test_two_process_ddp_fit_syncs_validation_metrics(lt_root, tmp_path) -> None:
    writer = {"class_path": "mamihoi.lightning.callbacks.MetricsWriter",
              "init_args": {"output_dir": str(tmp_path / "metrics"), "prefixes": ["val/"], "on_validation": True,
                            "all_ranks": True}}
    ema = {"class_path": "lightning.pytorch.callbacks.EMAWeightAveraging",
           "init_args": {"decay": 0.9, "use_buffers": False}}
    config = tiny_config(
        tmp_path / "ddp.yaml", lt_root,
        trainer={"max_epochs": 1, "limit_train_batches": 2, "limit_val_batches": 2, "num_sanity_val_steps": 0,
                 "callbacks": [ema, writer]},
        model={"evaluation": {"val_sample_batches": 2}}, data={"eval_batch_size": 1, "shuffle": False})
    # the worker processes cannot register the tiny CLIP, so their caches must be ready (other tests share the
    # dataset with other settings, e.g. bps_frame="first", and may have rebuilt its caches for those)
    HOIDataModule(lt_root, **LT_DATA).prepare_data()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    command = [sys.executable, "-m", "mamihoi", "fit", "--config", str(config), "--trainer.strategy", "ddp",
               "--trainer.accelerator", "cpu", "--trainer.devices", "2"]
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-4000:]
    ranks = [json.loads((tmp_path / "metrics" / f"metrics_val_rank{r}.json").read_text()) for r in (0, 1)]
    # each process sampled its own two test windows; the logged values cover all four, on both processes
    assert ranks[0]["val/sampled_windows"] == ranks[1]["val/sampled_windows"] == 4.0
    for column in COLUMNS:
        assert ranks[0][f"val/{column}"] == ranks[1][f"val/{column}"], column
    assert ranks[0]["val/loss"] == ranks[1]["val/loss"]
    assert (tmp_path / "run" / "config.yaml").exists() or any(tmp_path.rglob("config.yaml"))
