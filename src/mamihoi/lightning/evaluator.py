"""``EvaluatorModule``: train the text-motion evaluator (paper App. B.1) on ``HOIDataModule`` batches.

``mamihoi fit --config configs/evaluator.yaml`` trains it on the training windows (FullBodyManipulation or the
synthetic set); ``mamihoi test --config configs/evaluator.yaml --ckpt_path ...`` reports its own R-precision
(top-1..3 over pools of 32), MM-Dist and Diversity on the ground-truth test windows, the ceiling a generator's
samples can reach. Its checkpoint is what :class:`~mamihoi.lightning.perceptual.PerceptualMetrics` loads to add
FID and R-precision to a diffusion model's test table.

- fit: the reference contrastive loss (:func:`~mamihoi.models.evaluator.contrastive_loss`) with the negative
  shift drawn from a step-seeded generator, Adam at lr 1e-4 (the text-to-motion options; CHOIS's
  ``TextMotionMatchTrainer`` clips gradients at norm 0.5: ``trainer.gradient_clip_val`` in the config).
- validate / test: loss plus the metrics on ground truth, logged under ``val/`` and ``test/``.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import Tensor

from mamihoi.format.representation import Representation
from mamihoi.lightning._support import datamodule_representation, step_seed
from mamihoi.metrics.functional.perceptual import DIVERSITY_TIMES, R_PRECISION_POOL_SIZE
from mamihoi.metrics.perceptual import Diversity, MatchingDistance, RPrecision
from mamihoi.models.evaluator import TextMotionEvaluator, contrastive_loss

__all__ = ["EvaluatorModule", "load_evaluator"]


class EvaluatorModule(L.LightningModule):
    """Trains and scores a :class:`~mamihoi.models.evaluator.TextMotionEvaluator`.

    Args:
        text_dim, movement_hidden, movement_latent, motion_hidden, text_hidden, coemb_dim, dropout: the
            evaluator's architecture (reference sizes by default; see ``TextMotionEvaluator``).
        lr: Adam learning rate. margin: contrastive margin for mismatched pairs.
        pool_size, top_k: R-precision pools (1 matched + ``pool_size - 1``) and the largest k reported.
        diversity_times: pairs of the Diversity metric (fewer when the split has fewer windows).
        seed: seeds the negative shifts and the metrics' pools and pairs.
    """

    #: hyperparameters the weights fit: ``mamihoi test/predict --ckpt_path`` takes them from the checkpoint
    ARCHITECTURE_KEYS: tuple[str, ...] = ("text_dim", "movement_hidden", "movement_latent", "motion_hidden",
                                          "text_hidden", "coemb_dim")

    def __init__(self, *, text_dim: int = 512, movement_hidden: int = 512, movement_latent: int = 512,
                 motion_hidden: int = 1024, text_hidden: int = 512, coemb_dim: int = 512, dropout: float = 0.2,
                 lr: float = 1e-4, margin: float = 10.0, pool_size: int = R_PRECISION_POOL_SIZE, top_k: int = 3,
                 diversity_times: int = DIVERSITY_TIMES, seed: int = 0) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.evaluator = TextMotionEvaluator(
            text_dim=text_dim, movement_hidden=movement_hidden, movement_latent=movement_latent,
            motion_hidden=motion_hidden, text_hidden=text_hidden, coemb_dim=coemb_dim, dropout=dropout)
        for stage in ("val", "test"):
            setattr(self, f"{stage}_r_precision", RPrecision(top_k, pool_size, seed=seed))
            setattr(self, f"{stage}_matching", MatchingDistance(seed=seed))
            setattr(self, f"{stage}_diversity", Diversity(diversity_times, seed=seed))
        self._counts = {"val": 0, "test": 0}

    def setup(self, stage: str) -> None:
        if stage != "fit":
            return  # evaluation keeps the statistics of the checkpoint it was trained with
        data_rep = datamodule_representation(getattr(self.trainer, "datamodule", None))
        if data_rep is None:
            raise RuntimeError("EvaluatorModule: fit needs a datamodule with a `representation` (normalisation "
                               "statistics), such as mamihoi.data.datamodule.HOIDataModule")
        if self.trainer.ckpt_path is None:
            self.evaluator.set_normalisation(data_rep.stats)

    def _embed(self, batch: dict[str, Any]) -> tuple[Tensor, Tensor]:
        data_rep = datamodule_representation(getattr(self.trainer, "datamodule", None))
        if data_rep is None:
            raise RuntimeError("EvaluatorModule: needs the datamodule's `representation` to decode its batches")
        decoder = Representation(data_rep.stats).to(batch["motion"].device)  # a copy: leave the datamodule's alone
        motion = decoder.decode(batch["motion"], batch)
        return self.evaluator(motion, batch["text_embedding"])

    def _loss(self, text: Tensor, motion: Tensor, stage: str, batch_idx: int) -> Tensor | None:
        size = text.shape[0]
        step = self.global_step if stage == "train" else batch_idx
        generator = torch.Generator().manual_seed(step_seed(self.hparams.seed, len(stage), step, self.global_rank))
        shift = int(torch.randint(1, size, (1,), generator=generator)) if size > 1 else 0
        if shift == 0:
            return None  # a single window has no mismatched partner: Lightning skips the step
        losses = contrastive_loss(text, motion, margin=self.hparams.margin, shift=shift)
        for name, value in losses.items():
            self.log(f"{stage}/{name}", value, prog_bar=name == "loss", on_step=stage == "train", on_epoch=True,
                     sync_dist=stage != "train", batch_size=size)
        return losses["loss"]

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> Tensor | None:
        text, motion = self._embed(batch)
        return self._loss(text, motion, "train", batch_idx)

    def _eval_step(self, batch: dict[str, Any], batch_idx: int, stage: str) -> None:
        text, motion = self._embed(batch)
        self._loss(text, motion, stage, batch_idx)
        getattr(self, f"{stage}_r_precision").update(text, motion)
        getattr(self, f"{stage}_matching").update(text, motion)
        getattr(self, f"{stage}_diversity").update(motion)
        self._counts[stage] += text.shape[0]

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "val")

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._eval_step(batch, batch_idx, "test")

    def _log_metrics(self, stage: str) -> None:
        metrics = [getattr(self, f"{stage}_{name}") for name in ("r_precision", "matching", "diversity")]
        total = torch.tensor(float(self._counts[stage]), device=self.device)
        if self.trainer.world_size > 1:
            total = self.all_gather(total).sum()
        self._counts[stage] = 0
        if total >= self.hparams.pool_size and not self.trainer.sanity_checking:
            values = {f"{stage}/R_prec_top{k}": v for k, v in enumerate(metrics[0].compute(), start=1)}
            values[f"{stage}/MM_Dist"] = metrics[1].compute()
            values[f"{stage}/Diversity"] = metrics[2].compute()
            chance = {f"{stage}/R_prec_chance_top{k}": k / self.hparams.pool_size
                      for k in range(1, self.hparams.top_k + 1)}
            self.log_dict({**{k: v.float() for k, v in values.items()}, **chance}, sync_dist=False)
        for metric in metrics:
            metric.reset()

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val")

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.evaluator.parameters(), lr=self.hparams.lr)


def load_evaluator(path: str, map_location: str | torch.device = "cpu") -> TextMotionEvaluator:
    """The trained evaluator of an ``EvaluatorModule`` checkpoint, in eval mode (weights and statistics)."""
    try:
        module = EvaluatorModule.load_from_checkpoint(path, map_location=map_location)
    except FileNotFoundError:
        raise FileNotFoundError(f"evaluator checkpoint {path} not found; train one with "
                                "`mamihoi fit --config configs/evaluator.yaml`") from None
    except (KeyError, TypeError, RuntimeError) as error:
        raise ValueError(f"{path} is not an EvaluatorModule checkpoint ({type(error).__name__}: {error}); "
                         "give the checkpoint of `mamihoi fit --config configs/evaluator.yaml`") from None
    return module.evaluator.eval()
