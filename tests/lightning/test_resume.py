"""Resuming from a checkpoint repeats the uninterrupted run exactly (CPU, deterministic)."""

from __future__ import annotations

import lightning as L
import torch
from lightning.pytorch.callbacks import EMAWeightAveraging, ModelCheckpoint

from tests.lightning._lt_fixtures import datamodule, tiny_denoiser
from mamihoi.lightning import HOIDiffusionModule


def _run(root, folder, *, max_steps: int, ckpt_path=None) -> L.Trainer:
    L.seed_everything(0, verbose=False)
    # shuffle off: a plain RandomSampler's order is not part of a checkpoint (DDP's DistributedSampler is)
    dm = datamodule(root, shuffle=False)
    module = HOIDiffusionModule(tiny_denoiser(), sample_every_n_epochs=0)
    trainer = L.Trainer(accelerator="cpu", max_steps=max_steps, limit_train_batches=2, limit_val_batches=0,
                        logger=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=str(folder), deterministic=True,
                        callbacks=[EMAWeightAveraging(decay=0.8, use_buffers=False),
                                   ModelCheckpoint(dirpath=folder, filename="{step}", every_n_train_steps=2,
                                                   save_top_k=-1)])
    trainer.fit(module, dm, ckpt_path=ckpt_path)
    return trainer


def test_resume_gives_the_same_weights_and_ema(lt_root, tmp_path) -> None:
    _run(lt_root, tmp_path / "straight", max_steps=4)  # checkpoints at steps 2 and 4 (two batches per epoch)
    _run(lt_root, tmp_path / "resumed", max_steps=4, ckpt_path=str(tmp_path / "straight" / "step=2.ckpt"))

    a = torch.load(tmp_path / "straight" / "step=4.ckpt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "step=4.ckpt", weights_only=True)
    assert a["global_step"] == b["global_step"] == 4
    for part in ("state_dict", "current_model_state"):  # the EMA weights and the raw weights
        assert a[part].keys() == b[part].keys()
        for key in a[part]:
            torch.testing.assert_close(a[part][key], b[part][key], rtol=0, atol=0, msg=f"{part}/{key}")
    half = torch.load(tmp_path / "straight" / "step=2.ckpt", weights_only=True)["current_model_state"]
    assert any(not torch.equal(half[k], b["current_model_state"][k]) for k in half)  # it did train on
    assert a["optimizer_states"][0]["state"][0]["step"] == b["optimizer_states"][0]["state"][0]["step"]
