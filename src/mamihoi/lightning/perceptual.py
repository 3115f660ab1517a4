"""``PerceptualMetrics``: add FID, R-precision, MM-Dist and Diversity to a diffusion model's test table.

A callback, so the diffusion module stays as it is: it loads a trained evaluator (the checkpoint of
``mamihoi fit --config configs/evaluator.yaml``), embeds the texts, the sampled and the ground-truth motions of
every test batch (what ``HOIDiffusionModule.test_step`` returns) and logs
:class:`~mamihoi.metrics.perceptual.TextMotionMetrics` under ``test/`` at the end of the test epoch, beside the
other columns (so :class:`~mamihoi.lightning.callbacks.MetricsWriter` writes them too). In a config::

    trainer:
      callbacks:
        - class_path: mamihoi.lightning.PerceptualMetrics
          init_args:
            evaluator_ckpt: outputs/evaluator/checkpoints/last.ckpt
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities import rank_zero_warn

from mamihoi.format.batch import HOIMotion
from mamihoi.metrics.functional.perceptual import DIVERSITY_TIMES, R_PRECISION_POOL_SIZE
from mamihoi.metrics.perceptual import TextMotionMetrics

__all__ = ["PerceptualMetrics"]


class PerceptualMetrics(Callback):
    """Score test samples with a trained text-motion evaluator.

    Args:
        evaluator_ckpt: an ``EvaluatorModule`` checkpoint (weights and normalisation statistics).
        top_k, pool_size: R-precision's largest k and pool size (1 matched + ``pool_size - 1``).
        diversity_times: pairs of the Diversity metric (fewer, with a warning, on smaller test sets).
        seed: seeds the pools and the pairs.
        prefix: prepended to the logged keys.
    """

    def __init__(self, evaluator_ckpt: str, *, top_k: int = 3, pool_size: int = R_PRECISION_POOL_SIZE,
                 diversity_times: int = DIVERSITY_TIMES, seed: int = 0, prefix: str = "test/") -> None:
        self.evaluator_ckpt = str(evaluator_ckpt)
        self.options = dict(top_k=top_k, pool_size=pool_size, diversity_times=diversity_times, seed=seed)
        self.prefix = prefix
        self.evaluator: torch.nn.Module | None = None
        self.metrics: TextMotionMetrics | None = None

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        from mamihoi.lightning.evaluator import load_evaluator

        if self.evaluator is None:
            self.evaluator = load_evaluator(self.evaluator_ckpt)
        self.evaluator.to(pl_module.device).eval()
        self.metrics = TextMotionMetrics(**self.options, prefix=self.prefix).to(pl_module.device)

    def on_test_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        if not isinstance(outputs, dict) or not all(isinstance(outputs.get(k), HOIMotion)
                                                    for k in ("prediction", "target")):
            raise TypeError(f"PerceptualMetrics: {type(pl_module).__name__}.test_step must return "
                            "{'prediction': HOIMotion, 'target': HOIMotion}, got "
                            f"{type(outputs).__name__}")
        with torch.no_grad():
            text = self.evaluator.encode_text(batch["text_embedding"])
            prediction = self.evaluator.encode_motion(outputs["prediction"])
            target = self.evaluator.encode_motion(outputs["target"])
        self.metrics.update(text, prediction, target)

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        try:
            values = self.metrics.compute()  # torchmetrics gathers every process's features
        except ValueError as error:  # e.g. fewer test windows than one pool
            rank_zero_warn(f"PerceptualMetrics: not logged: {error}")
            values = {}
        pl_module.log_dict({k: v.float() for k, v in values.items()}, sync_dist=False)
        self.metrics.reset()
