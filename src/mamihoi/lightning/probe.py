"""The feature probe of paper App. E.1 (Table 6) on a trained ``HOIDiffusionModule`` and its test windows.

For each diffusion timestep t asked for, every test window's ground truth is noised to x_t (one seeded
generator per timestep, so every timestep and every checkpoint sees the same noise), the denoiser runs once with
all the batch's conditions (waypoints, BPS, text, mask), and the outputs of the backbone's transformer blocks are
recorded (:class:`mamihoi.analysis.FeatureProbe`: for MaMi-HOI after the KHA and GAPA residuals are added, which
is what the next block reads and what the paper probes). They are mean-pooled over the valid frames (the time/text
token dropped) and probed against

- ``geometry``: the object's BPS offsets the window is conditioned on, flattened ([B, bps_points * 3], metres);
- ``text``: the CLIP text embedding ([B, text_dim]);
- ``bps_code``: the denoiser's own BPS encoding ([B, bps_code_dim]) when it has a ``bps_encoder``: the target of
  the released probe, scored there by a truncated cosine (column ``bps_code_trunc_cos``).

    module, data = load_checkpoint("last.ckpt")
    results = probe_module(module, window_batches(data, batch_size=32), timesteps=(50, 500))
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from mamihoi.analysis import FeatureProbe, Summary
from mamihoi.diffusion import conditions_from_batch
from mamihoi.diffusion.schedule import add_noise
from mamihoi.lightning.module import HOIDiffusionModule

__all__ = ["ProbeResult", "format_rows", "load_checkpoint", "probe_module", "window_batches"]


@dataclass(frozen=True)
class ProbeResult:
    """The probe of one timestep: ``rows`` (one per block, :func:`mamihoi.analysis.probe_table` columns),
    ``calibration`` (random unit-vector cosine in the blocks' width), the number of ``windows``, and what was
    probed: ``hidden`` (per block, pooled [windows, D]) and ``targets`` (name -> [windows, K])."""

    timestep: int
    rows: list[dict[str, Any]]
    calibration: Summary
    windows: int
    hidden: list[Tensor] = field(repr=False, default_factory=list)
    targets: dict[str, Tensor] = field(repr=False, default_factory=dict)


def load_checkpoint(path: str | Path, *, root: str | Path | None = None, stage: str = "test"):
    """``(module, datamodule)`` of a ``HOIDiffusionModule`` checkpoint, in eval mode on the CPU.

    The datamodule is rebuilt from the checkpoint's ``datamodule_hyper_parameters`` (``root`` replaces the stored
    data folder; a relative stored root is read from the working directory), set up for ``stage``, and normalised
    with the model's own statistics. The weights are the checkpoint's state dict (the EMA weights when the
    averaging callback was on).
    """
    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.lightning._cli_support import CheckpointError

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist; give the path of a `mamihoi fit` checkpoint")
    module = HOIDiffusionModule.load_from_checkpoint(path, map_location="cpu").eval()
    saved = torch.load(path, map_location="cpu", weights_only=False)
    accepted = inspect.signature(HOIDataModule).parameters
    settings = {k: v for k, v in (saved.get("datamodule_hyper_parameters") or {}).items() if k in accepted}
    if not settings:
        raise CheckpointError(f"{path} holds no HOIDataModule settings; probe a checkpoint of a `mamihoi fit` "
                              "with mamihoi.data.datamodule.HOIDataModule")
    settings["root"] = Path(root if root is not None else settings["root"])
    if not settings["root"].is_dir():
        raise FileNotFoundError(f"the data folder {settings['root']} of {path} does not exist; pass root=<the "
                                "dataset folder> (benchmarks/probe.py: --root)")
    data = HOIDataModule(**settings)
    data.setup(stage)
    data.representation.set_stats(module.normalisation)
    return module, data


def window_batches(data, *, batch_size: int = 32, max_windows: int | None = None, split: str = "test") -> list[dict]:
    """The first ``max_windows`` windows (all when None) of a set-up datamodule's ``split``, in batches."""
    dataset = data.datasets[split]
    count = len(dataset) if max_windows is None else min(max_windows, len(dataset))
    if count < 1:
        raise ValueError(f"the {split} split has no windows to probe")
    return [dataset.__getitems__(list(range(start, min(start + batch_size, count))))
            for start in range(0, count, batch_size)]


def _targets(denoiser: Any, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    targets = {"geometry": batch["bps"].flatten(1), "text": batch["text_embedding"]}
    encoder = getattr(denoiser, "bps_encoder", None)
    if encoder is not None:
        targets["bps_code"] = encoder(batch["bps"])
    return targets


@torch.no_grad()
def probe_module(module: HOIDiffusionModule, batches: Iterable[Mapping[str, Any]], *,
                 timesteps: Sequence[int] = (50, 500), seed: int = 0, blocks: Any = None, layout: str = "btd",
                 prefix_tokens: int | None = None, folds: int = 5, ridge: float = 1e-2,
                 components: int | None = None) -> dict[int, ProbeResult]:
    """Probe the denoiser's blocks at each of ``timesteps`` (see the module docstring).

    Args:
        module: a trained module (eval mode; its ``objective.scheduler`` noises the windows).
        batches: test batches (``motion`` [B, T, 220] normalised, ``mask`` [B, T] and the conditions).
        timesteps: diffusion steps t in [0, num_train_timesteps).
        seed: seed of the noise (the same for every timestep).
        blocks, layout, prefix_tokens: the blocks to probe; default the backbone's (``denoiser.backbone.blocks``,
            batch-first, ``backbone.prefix_tokens``), for another denoiser pass them.
        folds, ridge, components: of :func:`mamihoi.analysis.probe_table`.
    Returns:
        timestep -> :class:`ProbeResult`.
    """
    denoiser = module.denoiser
    if blocks is None:
        backbone = getattr(denoiser, "backbone", None)
        if backbone is None or not hasattr(backbone, "blocks"):
            raise ValueError(f"probe_module: {type(denoiser).__name__} has no backbone.blocks; pass blocks=<its "
                             "transformer blocks> (and layout=, prefix_tokens=)")
        blocks = backbone.blocks
        prefix_tokens = backbone.prefix_tokens if prefix_tokens is None else prefix_tokens
    total = module.objective.num_train_timesteps
    bad = [t for t in timesteps if not 0 <= int(t) < total]
    if bad or not timesteps:
        raise ValueError(f"timesteps must be non-empty, each in [0, {total}), got {list(timesteps)}")
    batches = [{k: v.to(module.device) if isinstance(v, Tensor) else v for k, v in batch.items()}
               for batch in batches]
    was_training = denoiser.training
    denoiser.eval()
    results = {}
    try:
        for step in (int(t) for t in timesteps):
            probe = FeatureProbe(blocks, layout=layout, prefix_tokens=prefix_tokens or 0)
            generator = torch.Generator().manual_seed(seed)
            for batch in batches:
                x0 = batch["motion"]
                noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device)
                t = torch.full((x0.shape[0],), step, dtype=torch.long, device=x0.device)
                x_t = add_noise(module.objective.scheduler, x0, noise, t)
                conditions = conditions_from_batch(batch)
                probe.add(lambda: denoiser(x_t, t, conditions), _targets(denoiser, batch), mask=batch["mask"])
            hidden, targets = probe.features()
            width = hidden[0].shape[1]
            truncate = [name for name in ("bps_code", "text") if name in targets and targets[name].shape[1] <= width]
            rows = probe.table(folds=folds, ridge=ridge, components=components, truncate=truncate, seed=seed)
            results[step] = ProbeResult(step, rows, probe.calibration(seed=seed), len(probe), hidden, targets)
    finally:
        denoiser.train(was_training)
    return results


def format_rows(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> list[dict[str, Any]]:
    """Rows with ``<c>`` and ``<c>_std`` merged into one ``"mean +- std"`` string per column ``c``."""
    out = []
    for row in rows:
        merged: dict[str, Any] = {"layer": f"Layer_{row['layer']}"}
        for column in columns:
            mean, std = row.get(column), row.get(f"{column}_std")
            merged[column] = "-" if mean is None or not math.isfinite(mean) else f"{mean:.3f} +- {std:.3f}"
        out.append(merged)
    return out
