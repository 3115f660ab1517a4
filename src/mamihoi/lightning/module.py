"""``HOIDiffusionModule``: train, validate, test and sample any MaMi-HOI denoiser with Lightning.

One module for every paper configuration (CHOIS baseline, +GAPA, +KHA, MaMi-HOI, dense GAPA): the denoiser is
injected (a ``MaMiHOI`` or another :class:`~mamihoi.models.HOIDenoiser` subclass with the same call,
``model(x_t, t, conditions) -> x0_hat``; in Python any ``nn.Module`` with that call works too).

- fit: the diffusion objective (x0 L1 + contact / FK / object-point L1, :class:`~mamihoi.diffusion.DiffusionObjective`)
  with step-seeded randomness, so a resumed run repeats the uninterrupted one exactly.
- validate: losses every epoch; every ``evaluation.sample_every_n_epochs`` epochs the first
  ``evaluation.val_sample_batches`` batches are also sampled with ``val_sampler`` (fast, DPM-Solver++ by
  default) and scored with ``HOIMetrics``.
- test: one sample per test window with ``test_sampler`` (the paper's 1000-step DDPM by default), the whole
  paper table logged under ``test/``.
- predict: samples returned for :class:`~mamihoi.lightning.callbacks.HOIPredictionWriter`.

EMA is Lightning's ``EMAWeightAveraging`` callback (configs add it); validation, test and predict then run on the
averaged weights. The normalisation statistics come from the datamodule at ``setup("fit")`` and travel in the
checkpoint (``checkpoint["mamihoi"]``), so ``load_from_checkpoint`` + predict needs no recomputation. The
settings come in typed option groups (``objective=``, ``guidance=``, ``evaluation=``, :mod:`mamihoi.lightning.options`).
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml

import lightning as L
import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn
from torch import Tensor, nn

from mamihoi.format.batch import HOIMotion
from mamihoi.format.representation import MinMaxStats, Representation
from mamihoi.diffusion import (
    DiffusionObjective, DiffusionSampler, GuidanceOptions, ObjectiveOptions, conditions_from_batch,
)
from mamihoi.diffusion.conditions import with_current_keys
from mamihoi.lightning._support import (
    CHECKPOINT_KEY, datamodule_objects, denoiser_config, datamodule_representation, as_sampler, check_batch,
    read_baseline_checkpoint, same_stats, seeded, step_seed, stored_denoiser_hparams, to_plain_config,
)
from mamihoi.lightning.options import EvaluationOptions, group_dicts, is_flat, resolve_groups, upgrade_hparams
from mamihoi.metrics import HOIMetrics
from mamihoi.models.base import HOIDenoiser

__all__ = ["HOIDiffusionModule"]

_STAGE_CODES = {"train": 0, "val": 1, "test": 2, "predict": 3}


class HOIDiffusionModule(L.LightningModule):
    """Diffusion training and sampling of an HOI denoiser.

    Args:
        denoiser: the x0 denoiser; None builds ``MaMiHOI.paper("full")`` (paper sizes).
        objective: loss weights, condition dropout, schedule length (:class:`~mamihoi.diffusion.ObjectiveOptions`).
        guidance: what steers test and predict sampling (:class:`~mamihoi.diffusion.GuidanceOptions`).
        evaluation: when and how samples are scored (:class:`~mamihoi.lightning.options.EvaluationOptions`).
        val_sampler: sampler of the validation samples (default DPM-Solver++, 20 steps).
        test_sampler: sampler of ``test`` (default ancestral DDPM, 1000 steps: the paper's protocol).
        predict_sampler: sampler of ``predict`` (default: ``test_sampler``).
        init_from_baseline: checkpoint of a trained baseline (no adapters) to start from: its weights load into
            every non-adapter module, the adapters start at their identity initialisation
            (``MaMiHOI.from_baseline``, which refuses a baseline whose stored hyperparameters differ in one that no
            weight shape shows, e.g. the activation); used by ``fit`` only (a resumed fit restores its own
            checkpoint).
        train_only_adapters: freeze every denoiser parameter outside the adapters (KHA, GAPA, geometry tokens).
        optimizer: optimiser factory (``params -> Optimizer``); default Adam, lr 2e-4.
        lr_scheduler: learning-rate scheduler factory (``optimizer -> scheduler``), stepped every step.
        flat: the flat keywords of earlier releases (``fk_weight``, ``release_guidance``, ``sample_seed``...;
            ``guidance=[names]``), translated onto the groups with a ``DeprecationWarning``
            (:data:`~mamihoi.lightning.options.FLAT_NAMES`); giving one with its group is an error.
    """

    def __init__(
        self,
        denoiser: HOIDenoiser | None = None,
        *,
        objective: ObjectiveOptions = ObjectiveOptions(),
        guidance: GuidanceOptions = GuidanceOptions(),
        evaluation: EvaluationOptions = EvaluationOptions(),
        val_sampler: DiffusionSampler | None = None,
        test_sampler: DiffusionSampler | None = None,
        predict_sampler: DiffusionSampler | None = None,
        init_from_baseline: str | None = None,
        train_only_adapters: bool = False,
        optimizer: OptimizerCallable | None = None,
        lr_scheduler: LRSchedulerCallable | None = None,
        **flat: Any,
    ) -> None:
        super().__init__()
        self.options: dict[str, Any] = resolve_groups(
            {"objective": objective, "guidance": guidance, "evaluation": evaluation}, flat,
            HOIDiffusionModule.__init__.__kwdefaults__)
        num_train_timesteps = self.options["objective"].num_train_timesteps
        stored_denoiser = denoiser_config(denoiser)
        if denoiser is None:
            from mamihoi.models import MaMiHOI

            denoiser = MaMiHOI.paper("full")
        if not isinstance(denoiser, nn.Module):
            raise TypeError(f"denoiser must be an nn.Module, got {type(denoiser).__name__}")
        self.denoiser = denoiser
        self.objective = DiffusionObjective.from_options(self.options["objective"])
        self.val_sampler = as_sampler(val_sampler, "val_sampler") or DiffusionSampler(sampler="dpmpp", steps=20)
        self.test_sampler = as_sampler(test_sampler, "test_sampler") or DiffusionSampler(sampler="ddpm", steps=1000)
        self.predict_sampler = as_sampler(predict_sampler, "predict_sampler") or self.test_sampler
        for sampler in (self.val_sampler, self.test_sampler, self.predict_sampler):
            if sampler.options.num_train_timesteps != num_train_timesteps:
                raise ValueError(f"sampler {sampler} uses num_train_timesteps={sampler.options.num_train_timesteps}"
                                 f" but the model is trained with {num_train_timesteps}")
        # Plain values, so load_from_checkpoint (and jsonargparse) rebuild the module. Optimiser factories are
        # code, not data: stored as the CLI's class_path configs, else None (they only matter to fit).
        self.save_hyperparameters("optimizer", "lr_scheduler")
        self.save_hyperparameters({
            "denoiser": stored_denoiser, **group_dicts(self.options),
            **{key: to_plain_config(value, key) for key, value in (
                ("val_sampler", val_sampler), ("test_sampler", test_sampler), ("predict_sampler", predict_sampler))},
            "init_from_baseline": init_from_baseline, "train_only_adapters": train_only_adapters,
            **{key: None for key in ("optimizer", "lr_scheduler") if callable(self.hparams.get(key))}})
        if stored_denoiser is not None:
            self.hparams.setdefault("_instantiator", "lightning.pytorch.cli.instantiate_module")
        self.optimizer_factory, self.scheduler_factory = optimizer, lr_scheduler
        self.val_metrics = self.make_metrics("val/")
        self.test_metrics = self.make_metrics("test/")
        # Plain attributes, not buffers: EMA weight averaging must never average (or swap) the statistics.
        self._stats: MinMaxStats | None = None
        self._representations: dict[str, Representation] = {}
        self._objects = None
        self._objects_key: tuple[int, str] | None = None
        self._val_sampled = 0

    @property
    def guidance(self) -> list[str]:
        """The reconstruction guidance names of test and predict (``options["guidance"].names``)."""
        return list(self.options["guidance"].names)

    @property
    def sample_seed(self) -> int:
        """Seed of the sampling noise and of the training steps (``options["evaluation"].sample_seed``)."""
        return int(self.options["evaluation"].sample_seed)

    @sample_seed.setter
    def sample_seed(self, seed: int) -> None:
        self.set_options(evaluation={"sample_seed": int(seed)})

    def set_options(self, **changes: Any) -> None:
        """Change ``guidance`` or ``evaluation`` options after construction, e.g.
        ``set_options(guidance={"release": True})`` (a mapping of changed fields, or a whole dataclass); the
        stored hyperparameters (and so checkpoints) follow. The objective is fixed at construction."""
        for name, value in changes.items():
            if name not in ("guidance", "evaluation"):
                raise ValueError(f"set_options: {name!r} cannot change after construction; choose from "
                                 "'guidance', 'evaluation'")
            current = self.options[name]
            self.options[name] = value if isinstance(value, type(current)) else replace(current, **dict(value))
            self.hparams[name] = group_dicts(self.options)[name]
            scoring = ("metric_protocol", "waypoint_frames")
            if name == "evaluation" and any(getattr(current, k) != getattr(self.options[name], k) for k in scoring):
                self.val_metrics, self.test_metrics = (self.make_metrics(p).to(self.device) for p in ("val/", "test/"))

    def make_metrics(self, prefix: str = "") -> HOIMetrics:
        """A fresh metrics collection with this module's protocol and waypoint frames (keys ``prefix + column``)."""
        evaluation = self.options["evaluation"]
        options: dict[str, Any] = {"waypoint_frames": evaluation.waypoint_frames, "prefix": prefix or None}
        if evaluation.metric_protocol == "paper":
            return HOIMetrics(**options)
        # The module decodes joints, not body meshes: D_hand from the middle-finger joints (see EvaluationOptions)
        return HOIMetrics.reference_protocol(dhand_definition="hand", **options)

    # ------------------------------------------------------------------------------ normalisation and data
    @property
    def representation(self) -> Representation:
        """The normalisation the model is trained with, on the module's device."""
        if self._stats is None:
            raise RuntimeError("HOIDiffusionModule: no normalisation statistics yet (fit on a datamodule, load a "
                               "checkpoint or call set_normalisation)")
        key = str(self.device)
        if key not in self._representations:
            self._representations[key] = Representation(self._stats).to(self.device)
        return self._representations[key]

    @property
    def normalisation(self) -> MinMaxStats | None:
        """The min-max statistics of the training windows (None before fit / checkpoint loading)."""
        return self._stats

    def set_normalisation(self, stats: MinMaxStats) -> None:
        """Use these min-max statistics (normally set from the datamodule at ``setup("fit")``)."""
        self._stats = MinMaxStats(min=stats.min.detach().cpu().float(), max=stats.max.detach().cpu().float())
        self._representations = {}

    def setup(self, stage: str) -> None:
        if stage != "fit":
            return  # evaluation stages check the statistics once the checkpoint is restored (_start_stage)
        data_rep = datamodule_representation(getattr(self.trainer, "datamodule", None))
        if data_rep is None:
            raise RuntimeError("HOIDiffusionModule: fit needs a datamodule with a `representation` "
                               "(normalisation statistics), such as mamihoi.data.datamodule.HOIDataModule")
        self.set_normalisation(data_rep.stats)
        if self.hparams.init_from_baseline and self.trainer.ckpt_path is None:
            self._load_baseline(self.hparams.init_from_baseline)
            self._agree_with(data_rep)
        if self.hparams.train_only_adapters:
            self._freeze_non_adapters()

    def _agree_with(self, data_rep: Representation | None) -> None:
        """Make the datamodule normalise its batches with the model's statistics when they differ."""
        if data_rep is not None and not same_stats(data_rep.stats, self._stats):
            rank_zero_warn("HOIDiffusionModule: the datamodule's normalisation statistics differ from the model's "
                           "(from its checkpoint); the model's are used for the batches too")
            data_rep.set_stats(self._stats)

    def _load_baseline(self, path: str) -> None:
        from mamihoi.models import MaMiHOI

        if not isinstance(self.denoiser, MaMiHOI):
            raise TypeError(f"init_from_baseline needs a MaMiHOI denoiser, got {type(self.denoiser).__name__}")
        state, stats = read_baseline_checkpoint(path)
        built = MaMiHOI.from_baseline(state, baseline_hparams=stored_denoiser_hparams(path),
                                      **self.denoiser.hparams)
        self.denoiser.load_state_dict(built.state_dict(), strict=True)
        if stats is not None:
            self.set_normalisation(stats)  # the baseline's weights belong to its statistics
        rank_zero_info(f"HOIDiffusionModule: backbone initialised from the baseline {path}")

    def _freeze_non_adapters(self) -> None:
        from mamihoi.adapters import freeze_base

        adapter_modules = getattr(self.denoiser, "adapter_modules", None)
        keep = adapter_modules() if callable(adapter_modules) else []
        frozen = freeze_base(self.denoiser, keep=keep)
        trainable = sum(p.numel() for p in self.denoiser.parameters() if p.requires_grad)
        if trainable == 0:
            raise ValueError("train_only_adapters=True but the denoiser has no adapter (kha and gapa are None)")
        rank_zero_info(f"HOIDiffusionModule: training adapters only ({trainable:,} trainable, {frozen:,} frozen)")

    def _start_stage(self) -> None:
        """Before evaluating: check the statistics, agree with the datamodule, fetch the objects."""
        datamodule = getattr(self.trainer, "datamodule", None)
        data_rep = datamodule_representation(datamodule)
        if self._stats is None:
            if data_rep is None:
                raise RuntimeError("HOIDiffusionModule: no normalisation statistics (train first, load a checkpoint "
                                   "or use a datamodule with a `representation`)")
            rank_zero_warn("HOIDiffusionModule: evaluating a model that was never fitted; using the datamodule's "
                           "normalisation statistics")
            self.set_normalisation(data_rep.stats)
        else:
            self._agree_with(data_rep)
        library = getattr(datamodule, "object_library", None)
        if self._objects_key != (id(library), str(self.device)):  # move the meshes / SDF grids once per device
            self._objects = datamodule_objects(datamodule, self.device)
            self._objects_key = (id(library), str(self.device))

    def on_validation_start(self) -> None:
        self._start_stage()

    def on_test_start(self) -> None:
        self._start_stage()

    def on_predict_start(self) -> None:
        self._start_stage()

    # ------------------------------------------------------------------------------------------------ steps
    def forward(self, x_t: Tensor, timesteps: Tensor, conditions: dict[str, Tensor]) -> Tensor:
        """The denoiser: ``x_t [B,T,220]``, ``timesteps [B]`` -> ``x0_hat [B,T,220]``."""
        return self.denoiser(x_t, timesteps, conditions)

    def _seed(self, stage: str, batch_idx: int) -> int:
        if is_flat(self.hparams):  # e.g. ``module.hparams.sample_seed = k`` of earlier releases: never read now
            raise RuntimeError("HOIDiffusionModule: flat hparams set after construction are not read; use "
                               "module.sample_seed = k or module.set_options(guidance=..., evaluation=...)")
        epoch = self.current_epoch if stage in ("train", "val") else 0
        return step_seed(self.sample_seed, _STAGE_CODES[stage], epoch, batch_idx, self.global_rank)

    def _loss(self, batch: dict, stage: str, batch_idx: int) -> Tensor:
        with seeded(self._seed(stage, batch_idx), self.device):
            loss = self.objective(self.denoiser, batch, denormalise=self.representation.denormalise)
        size = int(batch["motion"].shape[0])
        on_step = stage == "train"
        self.log(f"{stage}/loss", loss.total, prog_bar=True, on_step=on_step, on_epoch=True, sync_dist=True,
                 batch_size=size)
        for name, value in loss.terms.items():
            self.log(f"{stage}/loss_{name}", value, on_step=False, on_epoch=True, sync_dist=True, batch_size=size)
        return loss.total

    def _common_step(self, batch: dict, stage: str, batch_idx: int = 0) -> Any:
        """Loss for train/val; plus samples scored by the metrics for val (when due) and test (test returns
        the decoded ``{"prediction", "target"}``)."""
        check_batch(self.denoiser, batch)
        loss = self._loss(batch, stage, batch_idx) if stage in ("train", "val") else None
        if stage == "val" and self._sampling_due() and batch_idx < self.options["evaluation"].val_sample_batches:
            prediction, target = self.sample_motion(batch, self.val_sampler, batch_idx=batch_idx, stage="val")
            self.val_metrics.update(prediction, target, objects=self._objects)
            self._val_sampled += int(batch["motion"].shape[0])
        elif stage == "test":
            prediction, target = self.sample_motion(batch, self.test_sampler, batch_idx=batch_idx, stage="test",
                                                    guided=True)
            self.test_metrics.update(prediction, target, objects=self._objects)
            return {"prediction": prediction, "target": target}  # for test callbacks (PerceptualMetrics)
        return loss

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        return self._common_step(batch, "train", batch_idx)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._common_step(batch, "val", batch_idx)

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, HOIMotion]:
        return self._common_step(batch, "test", batch_idx)

    def predict_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> dict[str, Any]:
        """Samples of ``batch`` for the prediction writer: ``prediction`` and ``target`` (HOIMotion, canonical
        frame, on the CPU), the raw normalised ``sample`` [B,T,220], the batch's metadata and the sampler."""
        check_batch(self.denoiser, batch)
        progress = self.options["evaluation"].sampling_progress and self.trainer.is_global_zero and \
            self.trainer.progress_bar_callback is not None
        batch = with_current_keys(batch)
        x0 = self.sample(batch, self.predict_sampler, batch_idx=batch_idx, stage="predict", guided=True,
                         progress=progress)
        prediction = self.representation.decode(x0, batch).to("cpu")
        target = self.representation.decode(batch["motion"], batch).to("cpu")
        keep = ("seq_name", "text", "object_name", "canon_rot", "canon_trans", "window_start", "lengths",
                "rest_offsets", "waypoints", "waypoint_mask", "object_index", "object_scale")
        meta = {k: (v.detach().cpu() if isinstance(v, Tensor) else v) for k, v in batch.items() if k in keep}
        meta["waypoints"] = self.representation.denormalise(batch["waypoints"]).cpu() * batch["waypoint_mask"].cpu()
        return {"prediction": prediction, "target": target, "sample": x0.cpu(), "batch": meta,
                "sampler": {k: v for k, v in self.sampling_settings("predict").items()
                            if k not in ("metric_protocol", "sample_seed")},
                "seed": self._seed("predict", batch_idx)}

    def sampling_settings(self, stage: str = "test") -> dict[str, Any]:
        """What the samples of ``stage`` (``"val"``, ``"test"``, ``"predict"``) are drawn and scored with: the
        sampler's options, the guidance and the metric protocol (written beside results, e.g. ``metrics.json``)."""
        sampler = {"val": self.val_sampler, "test": self.test_sampler, "predict": self.predict_sampler}[stage]
        guidance = self.options["guidance"]
        return {**sampler.options.as_dict(), "guidance": list(guidance.names), "release_guidance": guidance.release,
                "inpaint_conditions": guidance.inpaint_conditions,
                "metric_protocol": self.options["evaluation"].metric_protocol, "sample_seed": self.sample_seed}

    # --------------------------------------------------------------------------------------------- sampling
    def sample(self, batch: dict, sampler: DiffusionSampler, *, batch_idx: int = 0, stage: str = "test",
               guided: bool = False, progress: bool = False,
               generator: torch.Generator | list[torch.Generator] | None = None) -> Tensor:
        """Normalised samples ``[B,T,220]`` for the conditions of ``batch`` (EMA weights when the callback is on).

        ``generator``: the noise source (one, or one per sample); default seeded by the stage and batch index."""
        conditions = conditions_from_batch(batch)
        options: dict[str, Any] = {}
        if sampler.options.guidance_scale != 1.0:
            if not self.objective.cfg_groups:
                raise ValueError("guidance_scale != 1 needs a model trained with condition dropout "
                                 "(objective.text_dropout / geometry_dropout / waypoint_dropout > 0)")
            if sampler.options.cfg_groups is None:
                options["cfg_groups"] = self.objective.cfg_groups
        guidance = self.options["guidance"]
        steering = guidance.build(batch, self.representation.denormalise,
                                  num_train_timesteps=self.objective.num_train_timesteps) if guided else []
        if steering:
            options["guidance"] = steering
        if guidance.inpaint_conditions:
            options["waypoints"], options["waypoint_mask"] = conditions["waypoints"], conditions["waypoint_mask"]
        if generator is None:
            generator = torch.Generator(device=self.device).manual_seed(self._seed(stage, batch_idx))
        was_training = self.denoiser.training
        self.denoiser.eval()
        try:
            x0 = sampler(self.denoiser, conditions, tuple(batch["motion"].shape), generator=generator,
                         device=self.device, progress=progress, **options)
        finally:
            self.denoiser.train(was_training)
        return x0 * batch["mask"][..., None]

    def sample_motion(self, batch: dict, sampler: DiffusionSampler, **kwargs: Any) -> tuple[HOIMotion, HOIMotion]:
        """Decoded (prediction, ground truth) of ``batch`` in the canonical window frame."""
        x0 = self.sample(batch, sampler, **kwargs)
        return self.representation.decode(x0, batch), self.representation.decode(batch["motion"], batch)

    def _sampling_due(self) -> bool:
        every = self.options["evaluation"].sample_every_n_epochs
        if self.trainer.sanity_checking or every == 0:
            return False
        if self.trainer.state.fn == "validate":
            return True  # `mamihoi validate`: always score
        return (self.current_epoch + 1) % every == 0

    # ---------------------------------------------------------------------------------------- epoch ends
    def on_validation_epoch_start(self) -> None:
        self._val_sampled = 0

    def on_validation_epoch_end(self) -> None:
        if not self._sampling_due():
            return
        values = self.val_metrics.compute()  # torchmetrics syncs the states across processes
        self.log_dict(values, sync_dist=True)
        self.log("val/sampled_windows", float(self._val_sampled), reduce_fx="sum", sync_dist=True)
        self.val_metrics.reset()

    def on_test_epoch_end(self) -> None:
        self.log_dict(self.test_metrics.compute(), sync_dist=True)
        self.test_metrics.reset()

    # ----------------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> Any:
        params = [p for p in self.parameters() if p.requires_grad]
        if not params:
            raise ValueError("HOIDiffusionModule: no trainable parameters")
        optimizer = self.optimizer_factory(params) if self.optimizer_factory else torch.optim.Adam(params, lr=2e-4)
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    # ----------------------------------------------------------------------------------------- checkpoints
    @classmethod
    def load_from_checkpoint(cls, checkpoint_path: Any, *args: Any, **kwargs: Any) -> HOIDiffusionModule:
        """Lightning's ``load_from_checkpoint``; a checkpoint of an earlier release, whose module (or denoiser)
        settings were stored as flat keywords, is rebuilt from them translated to the option groups
        (:func:`~mamihoi.lightning.options.upgrade_hparams`, passed on as Lightning's ``hparams_file``)."""
        if kwargs.get("hparams_file") is not None or not isinstance(checkpoint_path, (str, Path)):
            return super().load_from_checkpoint(checkpoint_path, *args, **kwargs)
        payload = torch.load(checkpoint_path, map_location="cpu", weights_only=kwargs.get("weights_only") is not False)
        stored = payload.get(cls.CHECKPOINT_HYPER_PARAMS_KEY) if isinstance(payload, dict) else None
        upgraded = upgrade_hparams(stored) if isinstance(stored, dict) else stored
        if upgraded == stored:
            return super().load_from_checkpoint(checkpoint_path, *args, **kwargs)
        with tempfile.TemporaryDirectory() as folder:
            hparams_file = Path(folder) / "hparams.yaml"
            hparams_file.write_text(yaml.safe_dump(upgraded, sort_keys=False), encoding="utf-8")
            return super().load_from_checkpoint(checkpoint_path, *args, hparams_file=hparams_file, **kwargs)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self._stats is not None:
            checkpoint[CHECKPOINT_KEY] = {"normalisation": self._stats.to_dict()}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        extra = checkpoint.get(CHECKPOINT_KEY, {})
        if "normalisation" in extra:
            self.set_normalisation(MinMaxStats.from_dict(extra["normalisation"]))

