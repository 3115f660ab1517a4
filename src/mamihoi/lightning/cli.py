"""``mamihoi fit|validate|test|predict --config configs/<name>.yaml``: LightningCLI on HOIDiffusionModule and
HOIDataModule.

Arguments that the data determine are linked, so a config states them once: ``data.windows.waypoint_frames`` sets
the model's Txy frames (``model.evaluation.waypoint_frames``) and ``data.windows.length`` the denoiser's position table (``backbone.max_frames``). Every run saves its full
config beside its logs (``config.yaml``, overwritten on a rerun in the same folder); ``--print_config`` shows it.

What a command takes from where:

- ``--ckpt_path``: the weights, the normalisation statistics and the architecture (``model.denoiser`` and
  ``model.objective.num_train_timesteps``, which the weights only fit). Every other model option (samplers, guidance,
  metric protocol, seeds, loss weights) comes from the config and the command line, as without a checkpoint, and
  the saved ``config.yaml`` (and ``metrics.json``) record what was used. (Plain LightningCLI restores all of a
  checkpoint's hyperparameters over the command line.)
- Checkpoints go to ``<trainer.default_root_dir>/checkpoints/`` unless a ``ModelCheckpoint`` names its
  ``dirpath``; a fresh ``fit`` refuses a folder that already holds checkpoints (resume it with ``--ckpt_path``).
- ``validate``/``test``/``predict`` refuse to run without ``--ckpt_path`` (an untrained model) unless
  ``--allow_untrained true``.
- Errors before anything runs (arguments, checkpoint, data folder) are one or two lines and leave no folder
  behind; a run that fails before writing anything but its config removes the log folder it created.
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.utilities import rank_zero_warn

from mamihoi.config_files import check_overlays
from mamihoi.data.datamodule import HOIDataModule
from mamihoi.lightning._cli_support import (
    LINKED_DENOISER_KEYS, SPECIAL_CKPT_PATHS, CheckpointError, MaMiHOIArgumentParser, as_plain,
    architecture_differences, architecture_settings, read_checkpoint, remove_stray_folder,
)
from mamihoi.lightning.module import HOIDiffusionModule
from mamihoi.lightning.options import upgrade_hparams

__all__ = ["MaMiHOICLI", "ModelChoiceCLI", "cli_main", "config_model_class", "EVALUATION_SUBCOMMANDS"]

#: stands for ``trainer.default_root_dir`` in a callback's ``output_dir`` (configs/base.yaml), so an overlay
#: moves every output of a run by setting the root alone
ROOT_PLACEHOLDER = "{default_root_dir}"
#: subcommands that need a trained model (``--ckpt_path``) unless ``--allow_untrained true``
EVALUATION_SUBCOMMANDS: tuple[str, ...] = ("validate", "test", "predict")


class MaMiHOICLI(LightningCLI):
    """LightningCLI with the data -> model links, checkpoint-aware options and early, readable checks."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("data.windows.waypoint_frames", "model.evaluation.waypoint_frames")
        parser.link_arguments("data.windows.length", "model.denoiser.init_args.backbone.max_frames")

    def _prepare_subcommand_parser(self, klass: type, subcommand: str, **kwargs: Any) -> LightningArgumentParser:
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand in EVALUATION_SUBCOMMANDS:
            parser.add_argument("--allow_untrained", type=bool, default=False,
                                help="run without --ckpt_path, i.e. on the untrained initialisation")
        return parser

    def _subcommand_error(self, message: str) -> None:
        self._parser(self.config.get("subcommand")).error(message)

    def _parse_ckpt_path(self) -> None:
        """Check ``--ckpt_path`` and take the architecture from it (only that: see the module docstring)."""
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        ckpt_path = self.config[subcommand].get("ckpt_path")
        if not ckpt_path or str(ckpt_path) in SPECIAL_CKPT_PATHS or str(ckpt_path).startswith("registry:"):
            return
        try:
            weights_only = self.config[subcommand].get("weights_only") is not False
            stored = read_checkpoint(ckpt_path, weights_only=weights_only).get("hyper_parameters") or {}
        except CheckpointError as error:
            self._subcommand_error(str(error))
        model = self.config[subcommand].get("model")
        stored = upgrade_hparams(stored)  # earlier releases' flat keys on today's groups
        architecture = architecture_settings(stored)
        if not architecture or model is None:
            return  # not a HOIDiffusionModule saved with a rebuildable denoiser: the config's architecture
        differences = architecture_differences(stored, model)
        if differences:
            rank_zero_warn(f"mamihoi {subcommand}: {ckpt_path} was trained with " + ", ".join(differences)
                           + "; the checkpoint's architecture is used")
        denoiser = architecture.get("denoiser")
        if isinstance(denoiser, dict) and isinstance(denoiser.get("init_args"), dict):
            init_args = copy.deepcopy(denoiser["init_args"])
            current = as_plain(model.get("denoiser")) or {}
            for key in LINKED_DENOISER_KEYS:  # set from the data by the links ("backbone.max_frames")
                group, _, name = key.rpartition(".")
                linked = (current.get("init_args") or {}).get(group) or {}
                if linked.get(name) is not None and isinstance(init_args.get(group), dict):
                    init_args[group][name] = linked[name]
            architecture["denoiser"] = {**denoiser, "init_args": init_args}
        self.config = self.parser.parse_object({subcommand: {"model": architecture}}, self.config)

    def before_instantiate_classes(self) -> None:
        subcommand = self.config.get("subcommand")
        config = self.config.get(subcommand) if subcommand else self.config
        if config is None:
            return
        if subcommand in EVALUATION_SUBCOMMANDS and not config.get("ckpt_path") and not config.get("allow_untrained"):
            self._subcommand_error(
                f"no --ckpt_path: {subcommand} would run a model that was never trained. Give the checkpoint of a "
                "fit (<trainer.default_root_dir>/checkpoints/last.ckpt), or --allow_untrained true to run the "
                "untrained initialisation anyway")
        data = config.get("data")
        if data is None:
            return
        root = Path(str(data.get("root"))).expanduser()
        empty = not root.is_dir() or not any(root.iterdir())
        if empty:
            self._subcommand_error(
                f"data.root: the dataset folder {root} is missing or empty. Point --data.root at the "
                f"FullBodyManipulation download, write synthetic data there with `python -m mamihoi.synthetic "
                f"--root {root} --sequences 64`.")

    def after_instantiate_classes(self) -> None:
        """Checkpoints without a ``dirpath`` go to ``<default_root_dir>/checkpoints`` (not the logger's version);
        ``{default_root_dir}`` in a callback's ``output_dir`` is replaced by ``trainer.default_root_dir``."""
        folder = Path(self.trainer.default_root_dir).expanduser().resolve() / "checkpoints"
        for callback in self.trainer.callbacks:
            output_dir = getattr(callback, "output_dir", None)
            if output_dir is not None and ROOT_PLACEHOLDER in str(output_dir):
                root = str(self.trainer.default_root_dir)
                callback.output_dir = Path(str(output_dir).replace(ROOT_PLACEHOLDER, root))
            if isinstance(callback, ModelCheckpoint) and callback.dirpath is None:
                callback.dirpath = str(folder)
        if self.subcommand == "fit" and not self.config["fit"].get("ckpt_path"):
            for callback in self.trainer.callbacks:
                found = sorted(Path(callback.dirpath).glob("*.ckpt")) if isinstance(callback, ModelCheckpoint) else []
                if found:
                    self._subcommand_error(
                        f"{callback.dirpath} already holds {found[-1].name} from an earlier fit: resume it with "
                        f"--ckpt_path {found[-1]}, write this run elsewhere with --trainer.default_root_dir, "
                        "or delete that folder")

    def _run_subcommand(self, subcommand: str) -> None:
        """Run it; when it fails, remove the log folder it created if that holds nothing but its config."""
        log_dir = Path(self.trainer.log_dir) if self.trainer.log_dir else None
        existed = log_dir is None or log_dir.exists()
        try:
            super()._run_subcommand(subcommand)
        except BaseException:
            if not existed and self.trainer.is_global_zero:
                remove_stray_folder(log_dir)
            raise


class ModelChoiceCLI(MaMiHOICLI):
    """The CLI for a config whose ``model`` names another LightningModule by ``class_path`` (e.g. the evaluator,
    ``configs/evaluator.yaml``): subclass mode, without the diffusion model's data -> model links."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        pass

    def _parse_ckpt_path(self) -> None:
        """Take the module's ``ARCHITECTURE_KEYS`` (the sizes its weights fit) from ``--ckpt_path``'s hparams."""
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        model = self.config[subcommand].get("model") if subcommand else None
        if not ckpt_path or str(ckpt_path) in SPECIAL_CKPT_PATHS or model is None:
            return
        try:
            stored = read_checkpoint(ckpt_path, weights_only=True).get("hyper_parameters") or {}
        except CheckpointError as error:
            self._subcommand_error(str(error))
        keys = getattr(self.model_class, "ARCHITECTURE_KEYS", ())
        sizes = {k: stored[k] for k in keys if k in stored}
        if sizes:
            current = model.get("init_args")
            current = dict(vars(current)) if current is not None and not isinstance(current, dict) else current
            update = {"class_path": model["class_path"], "init_args": {**(current or {}), **sizes}}
            self.config = self.parser.parse_object({subcommand: {"model": update}}, self.config)


def config_model_class(args: Sequence[str]) -> type | None:
    """The LightningModule that the last ``--config`` of ``args`` names as ``model.class_path``, when it is not a
    ``HOIDiffusionModule``; None otherwise (the default CLI)."""
    import importlib

    import yaml

    paths = [a.split("=", 1)[1] for a in args if a.startswith("--config=")]
    paths += [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--config"]
    class_path = None
    for path in paths:
        try:
            model = (yaml.safe_load(Path(path).expanduser().read_text(encoding="utf-8")) or {}).get("model")
        except (OSError, yaml.YAMLError, AttributeError):
            continue  # the CLI itself reports an unreadable config
        if isinstance(model, dict) and isinstance(model.get("class_path"), str):
            class_path = model["class_path"]
    if class_path is None:
        return None
    module_name, _, name = class_path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError, ValueError):
        return None  # let jsonargparse report the bad class_path
    return None if isinstance(cls, type) and issubclass(cls, HOIDiffusionModule) else cls


def cli_main(args: Sequence[str] | None = None, *, run: bool = True) -> MaMiHOICLI:
    """Build (and with ``run``, execute) the CLI on ``args`` (default: ``sys.argv[1:]``).

    An overlay config given without its base (``--config configs/chois.yaml`` alone) is refused with one line.
    A config whose ``model`` has a ``class_path`` of another LightningModule (``configs/evaluator.yaml``) runs
    that module through :class:`ModelChoiceCLI`; every other config the ``HOIDiffusionModule``.
    """
    overlay_error = check_overlays(sys.argv[1:] if args is None else list(args))
    if overlay_error is not None:
        if not run:
            raise ValueError(overlay_error)
        sys.stderr.write(f"mamihoi: error: {overlay_error}\n")
        raise SystemExit(2)
    kwargs: dict[str, Any] = dict(
        args=None if args is None else list(args),  # None: LightningCLI reads sys.argv itself
        run=run,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        parser_class=MaMiHOIArgumentParser,
        parser_kwargs={"prog": "mamihoi"} if run else {"prog": "mamihoi", "exit_on_error": False},
    )
    chosen = config_model_class(list(sys.argv[1:] if args is None else args))
    if chosen is not None:
        return ModelChoiceCLI(chosen, HOIDataModule, subclass_mode_model=True, **kwargs)
    return MaMiHOICLI(HOIDiffusionModule, HOIDataModule, **kwargs)


if __name__ == "__main__":
    cli_main()
