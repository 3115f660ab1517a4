"""Callbacks: the prediction writer (npz, PLY, GIF per sequence) and a metrics-table writer.

Files appear complete or not at all: each is written under a temporary name and renamed
(:func:`mamihoi._io.atomic_write`), so interrupting ``predict`` (Ctrl-C, an error, a lost machine) never leaves a
half-written output behind.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import BasePredictionWriter, Callback

from mamihoi._io import atomic_write
from mamihoi.lightning.legend import metrics_legend

__all__ = ["HOIPredictionWriter", "MetricsWriter", "metrics_markdown", "metrics_legend"]


class HOIPredictionWriter(BasePredictionWriter):
    """Write every predicted window to ``output_dir``: ``{seq}.npz`` (keys: ``mamihoi.viz.export``), and optionally
    ``{seq}_ply/`` (per-frame object meshes) and ``{seq}.gif`` (sample beside the ground truth).

    Args:
        output_dir: destination folder (created). A window not at frame 0 of its sequence is named
            ``{seq}_from{start}``.
        write_ply: also write the posed object mesh of every ``ply_every``-th frame as PLY.
        ply_every: frame step of the PLY export.
        preview: also render a GIF preview.
        max_previews: render at most this many previews per process (None: all).
        preview_fps: GIF frame rate. preview_stride: draw every n-th frame.
        body_model_folder: SMPL-X model folder (``smplx/SMPLX_NEUTRAL.npz``): previews draw the body mesh instead
            of the skeleton. None: the datamodule's ``body_model_folder`` when it has one, else skeletons.
    """

    def __init__(
        self,
        output_dir: str = "outputs/predict",
        *,
        write_ply: bool = False,
        ply_every: int = 1,
        preview: bool = False,
        max_previews: int | None = 8,
        preview_fps: int = 15,
        preview_stride: int = 2,
        body_model_folder: str | None = None,
    ) -> None:
        super().__init__(write_interval="batch")
        if ply_every < 1 or preview_stride < 1 or preview_fps < 1:
            raise ValueError(f"ply_every, preview_stride and preview_fps must be >= 1, got {ply_every}, "
                             f"{preview_stride}, {preview_fps}")
        self.output_dir = Path(output_dir)
        self.write_ply, self.ply_every = write_ply, ply_every
        self.preview, self.max_previews = preview, max_previews
        self.preview_fps, self.preview_stride = preview_fps, preview_stride
        self.body_model_folder = body_model_folder
        self.written: list[Path] = []
        self._previews = 0

    def on_predict_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.written, self._previews = [], 0

    def write_on_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, prediction: Any,
                           batch_indices: Sequence[int] | None, batch: Any, batch_idx: int,
                           dataloader_idx: int = 0) -> None:
        self.write_prediction(prediction, getattr(trainer, "datamodule", None))

    def write_prediction(self, prediction: Mapping[str, Any], datamodule: Any = None) -> list[Path]:
        """Write the files of one ``predict_step`` output; returns the paths written."""
        from mamihoi.viz.export import sequence_arrays, sequence_file_stem, write_npz

        library = getattr(datamodule, "object_library", None)
        paths = []
        for index in range(len(prediction["batch"]["seq_name"])):
            arrays = sequence_arrays(prediction, index)
            stem = sequence_file_stem(str(arrays["seq_name"]), int(arrays["window_start"]))
            paths.append(write_npz(self.output_dir / f"{stem}.npz", arrays))
            mesh = self._mesh(library, int(prediction["batch"]["object_index"][index]))
            if self.write_ply and mesh is not None:
                paths.append(self._write_ply(stem, arrays, *mesh))
            if self.preview and (self.max_previews is None or self._previews < self.max_previews):
                body = self.body_model_folder or getattr(datamodule, "body_model_folder", None)
                paths.append(self._write_preview(stem, arrays, mesh, body))
                self._previews += 1
        self.written.extend(paths)
        return paths

    @staticmethod
    def _mesh(library: Any, object_index: int) -> tuple[Any, Any] | None:
        if library is None:
            return None
        return library.vertices[object_index].cpu().numpy(), library.faces[object_index].cpu().numpy()

    def _write_ply(self, stem: str, arrays: Mapping[str, Any], rest_vertices: Any, faces: Any) -> Path:
        from mamihoi.viz.export import object_vertices, write_ply_sequence

        verts = object_vertices(rest_vertices, arrays["obj_com"], arrays["obj_rot"], float(arrays["obj_scale"]))
        return write_ply_sequence(self.output_dir / f"{stem}_ply", verts, faces, every=self.ply_every,
                                  prefix="object")

    def _write_preview(self, stem: str, arrays: Mapping[str, Any], mesh: tuple[Any, Any] | None,
                       body_model_folder: Any = None) -> Path:
        from mamihoi.viz.preview import panels_from_arrays, render_preview

        rest, faces = mesh if mesh is not None else (None, None)
        panels, drawn = panels_from_arrays(arrays, rest, faces, body_model_folder=body_model_folder)
        title = f"{arrays['seq_name']}: {arrays['text']}"  # wrapped to the figure width by render_preview
        return render_preview(self.output_dir / f"{stem}.gif", panels, faces=drawn, waypoints=arrays["waypoints"],
                              title=title, fps=self.preview_fps, stride=self.preview_stride)


def metrics_markdown(rows: Mapping[str, Mapping[str, float]], columns: Sequence[str] | None = None, *,
                     legend: bool = True) -> str:
    """A Markdown table: one row per entry of ``rows`` (name -> {column: value}), columns in ``columns`` order.

    With ``legend`` the table is followed by :func:`mamihoi.lightning.legend.metrics_legend`: each column's
    unit, direction and meaning (from the metric classes), and, for a row named ``"ground truth"``, why the
    ground truth scores what it does against itself.
    """
    if columns is None:
        columns = list(dict.fromkeys(key for values in rows.values() for key in values))
    header = "| | " + " | ".join(columns) + " |\n|---|" + "---:|" * len(columns) + "\n"
    body = ""
    for name, values in rows.items():
        cells = [_format(values.get(column)) for column in columns]
        body += f"| {name} | " + " | ".join(cells) + " |\n"
    if not legend:
        return header + body
    ground_truth = any(name.strip().lower() == "ground truth" for name in rows)
    return header + body + "\n" + metrics_legend(columns, ground_truth_row=ground_truth)


def _format(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.3f}" if abs(value) < 100 else f"{value:.1f}"


class MetricsWriter(Callback):
    """Write the logged metrics of ``test`` (and optionally of every validation) to ``metrics.json`` and
    ``metrics.md`` in ``output_dir`` (default: the trainer's log folder).

    ``metrics.json`` maps each logged key (``"test/Te_cm"``...) to its value and, for a module with
    ``sampling_settings`` (HOIDiffusionModule), ``"settings"`` to what the samples were drawn and scored with (the
    sampler and its steps, guidance, metric protocol, seed) and the ``ckpt_path`` they came from; ``metrics.md``
    states the same under its table.

    Args:
        output_dir: destination folder; None uses ``trainer.log_dir``.
        prefixes: logged keys starting with one of these are written (``"test/"``, ``"val/"``).
        on_validation: also write after every validation run (``metrics_val.json``).
        all_ranks: every process writes its own file (``metrics_rank{r}.json``), e.g. to check DDP syncing.
    """

    def __init__(self, output_dir: str | None = None, *, prefixes: Sequence[str] = ("test/",),
                 on_validation: bool = False, all_ranks: bool = False) -> None:
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.prefixes, self.on_validation, self.all_ranks = tuple(prefixes), on_validation, all_ranks

    def _write(self, trainer: L.Trainer, name: str, pl_module: Any = None, stage: str = "test") -> None:
        if not (trainer.is_global_zero or self.all_ranks):
            return
        values: dict[str, Any] = {k: float(v) for k, v in trainer.callback_metrics.items()
                                  if k.startswith(self.prefixes)}
        settings = getattr(pl_module, "sampling_settings", None)
        note = ""
        if callable(settings):
            used = {**settings(stage), "ckpt_path": getattr(trainer, "ckpt_path", None)}
            values["settings"] = used
            note = (f"\nSampled with {used['sampler']} ({used['steps']} steps), guidance {used['guidance'] or 'none'}"
                    f"{' + release guidance' if used['release_guidance'] else ''}, {used['metric_protocol']} metric "
                    f"protocol, seed {used['sample_seed']}; checkpoint {used['ckpt_path']}.\n")
        folder = self.output_dir or Path(trainer.log_dir or ".")
        folder.mkdir(parents=True, exist_ok=True)
        suffix = f"_rank{trainer.global_rank}" if self.all_ranks else ""
        atomic_write(folder / f"{name}{suffix}.json", json.dumps(values, indent=2, sort_keys=True))
        if not self.all_ranks:
            table = {k: v for k, v in values.items() if k != "settings"}
            atomic_write(folder / f"{name}.md", metrics_markdown({"model": table}) + note)

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._write(trainer, "metrics", pl_module, "test")

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.on_validation and not trainer.sanity_checking:
            self._write(trainer, "metrics_val", pl_module, "val")
