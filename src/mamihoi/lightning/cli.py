"""``mamihoi fit|validate|test|predict --config configs/<name>.yaml``: LightningCLI on HOIDiffusionModule and
HOIDataModule.

Arguments that the data determine are linked, so a config states them once: ``data.waypoint_frames`` sets the
model's Txy frames and ``data.window`` the denoiser's position table (``max_frames``). Every run saves its full
config beside its logs (``config.yaml``, overwritten on a rerun in the same folder); ``--print_config`` shows it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from mamihoi.data.datamodule import HOIDataModule
from mamihoi.lightning.module import HOIDiffusionModule

__all__ = ["MaMiHOICLI", "cli_main"]


class MaMiHOICLI(LightningCLI):
    """LightningCLI with the data -> model links and an early, readable check of the dataset folder."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.link_arguments("data.waypoint_frames", "model.waypoint_frames")
        parser.link_arguments("data.window", "model.denoiser.init_args.max_frames")

    def before_instantiate_classes(self) -> None:
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        data = config.get("data") if config is not None else None
        if data is None:
            return
        root = Path(str(data.get("root"))).expanduser()
        empty = not root.is_dir() or not any(root.iterdir())
        if empty and not data.get("generate_synthetic"):
            self.parser.error(
                f"data.root: the dataset folder {root} is missing or empty. Point --data.root at the "
                f"FullBodyManipulation download, write synthetic data there with `python -m mamihoi.data.synthetic "
                f"--root {root}`, or add --data.generate_synthetic 64 to generate it on first use.")


def cli_main(args: Sequence[str] | None = None, *, run: bool = True) -> MaMiHOICLI:
    """Build (and with ``run``, execute) the CLI on ``args`` (default: ``sys.argv[1:]``)."""
    return MaMiHOICLI(
        HOIDiffusionModule,
        HOIDataModule,
        args=None if args is None else list(args),  # None: LightningCLI reads sys.argv itself
        run=run,
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        parser_kwargs={"prog": "mamihoi"} if run else {"prog": "mamihoi", "exit_on_error": False},
    )


if __name__ == "__main__":
    cli_main()
