"""Resuming from a checkpoint repeats the uninterrupted run exactly (CPU, deterministic)."""

from __future__ import annotations

import lightning as L
import torch
from lightning.pytorch.callbacks import EMAWeightAveraging, ModelCheckpoint

from tests.lightning._lt_fixtures import datamodule, tiny_denoiser
from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule


class _BatchRecorder(L.Callback):
    """Records, per global step, which windows the training batch holds."""

    def __init__(self) -> None:
        self.batches: dict[int, list[tuple[str, int]]] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self.batches[trainer.global_step] = list(zip(batch["seq_name"], batch["window_start"].tolist()))


def _run(root, folder, *, max_steps: int, ckpt_path=None, shuffle: bool = False,
         recorder: _BatchRecorder | None = None) -> L.Trainer:
    L.seed_everything(0, verbose=False)
    dm = datamodule(root, shuffle=shuffle)
    module = HOIDiffusionModule(tiny_denoiser(), evaluation=EvaluationOptions(sample_every_n_epochs=0))
    trainer = L.Trainer(accelerator="cpu", max_steps=max_steps, limit_train_batches=2, limit_val_batches=0,
                        logger=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=str(folder), deterministic=True,
                        callbacks=[EMAWeightAveraging(decay=0.8, use_buffers=False),
                                   ModelCheckpoint(dirpath=folder, filename="{step}", every_n_train_steps=2,
                                                   save_top_k=-1),
                                   *([recorder] if recorder else [])])
    trainer.fit(module, dm, ckpt_path=ckpt_path)
    return trainer


def _assert_same_checkpoints(a: dict, b: dict) -> None:
    assert a["global_step"] == b["global_step"] == 4
    for part in ("state_dict", "current_model_state"):  # the EMA weights and the raw weights
        assert a[part].keys() == b[part].keys()
        for key in a[part]:
            torch.testing.assert_close(a[part][key], b[part][key], rtol=0, atol=0, msg=f"{part}/{key}")
    assert a["optimizer_states"][0]["state"][0]["step"] == b["optimizer_states"][0]["state"][0]["step"]


def test_resume_gives_the_same_weights_and_ema(lt_root, tmp_path) -> None:
    _run(lt_root, tmp_path / "straight", max_steps=4)  # checkpoints at steps 2 and 4 (two batches per epoch)
    _run(lt_root, tmp_path / "resumed", max_steps=4, ckpt_path=str(tmp_path / "straight" / "step=2.ckpt"))
    b = torch.load(tmp_path / "resumed" / "step=4.ckpt", weights_only=True)
    _assert_same_checkpoints(torch.load(tmp_path / "straight" / "step=4.ckpt", weights_only=True), b)
    half = torch.load(tmp_path / "straight" / "step=2.ckpt", weights_only=True)["current_model_state"]
    assert any(not torch.equal(half[k], b["current_model_state"][k]) for k in half)  # it did train on


def test_resume_with_shuffle_sees_the_same_batches_and_weights(lt_root, tmp_path) -> None:
    """shuffle=True: the epoch order comes from the data module's EpochSampler (seeded by seed and epoch, set by
    Lightning before each epoch), so a run resumed at step 2 trains steps 2 and 3 on exactly the windows of the
    uninterrupted run and ends with identical weights, EMA and optimizer state. The shuffle is real: the two
    epochs see different orders."""
    straight, resumed = _BatchRecorder(), _BatchRecorder()
    _run(lt_root, tmp_path / "straight", max_steps=4, shuffle=True, recorder=straight)
    _run(lt_root, tmp_path / "resumed", max_steps=4, shuffle=True, recorder=resumed,
         ckpt_path=str(tmp_path / "straight" / "step=2.ckpt"))
    assert sorted(straight.batches) == [0, 1, 2, 3] and sorted(resumed.batches) == [2, 3]
    assert [resumed.batches[s] for s in (2, 3)] == [straight.batches[s] for s in (2, 3)]
    assert [straight.batches[s] for s in (0, 1)] != [straight.batches[s] for s in (2, 3)]
    _assert_same_checkpoints(torch.load(tmp_path / "straight" / "step=4.ckpt", weights_only=True),
                             torch.load(tmp_path / "resumed" / "step=4.ckpt", weights_only=True))
