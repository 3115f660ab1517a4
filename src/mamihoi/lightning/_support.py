"""Glue of the LightningModule: step-seeded randomness, datamodule look-ups, baseline checkpoints, configs.

Kept apart from :mod:`mamihoi.lightning.module` so that file reads as the training/evaluation story only.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from mamihoi.diffusion.guidance import GUIDANCE_NAMES, GuidanceName  # their earlier home
from mamihoi.format.representation import MinMaxStats
from mamihoi.models.options import is_flat, upgrade_init_args

__all__ = [
    "GUIDANCE_NAMES", "GuidanceName", "step_seed", "seeded", "read_baseline_checkpoint",
    "datamodule_objects", "datamodule_representation", "to_plain_config", "check_batch", "same_stats",
    "as_sampler", "denoiser_config", "stored_denoiser_hparams", "upgrade_denoiser_config",
]

#: where the module keeps its own entries in a Lightning checkpoint
CHECKPOINT_KEY = "mamihoi"


def step_seed(*parts: int) -> int:
    """A 63-bit seed from integers (seed, stage, epoch, batch index, rank...): stable across runs and resumes."""
    digest = hashlib.blake2b(",".join(str(int(p)) for p in parts).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & ((1 << 63) - 1)


@contextlib.contextmanager
def seeded(seed: int, device: torch.device) -> Iterator[None]:
    """Run the body with the global CPU (and current CUDA device) RNG seeded by ``seed``, then restore it.

    Timesteps, noise, condition dropout and network dropout of a step then depend on the step only, so a run
    resumed from a checkpoint draws exactly what the uninterrupted run drew.
    """
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices, device_type="cuda"):
        torch.manual_seed(seed)
        yield


def read_baseline_checkpoint(path: str | Path) -> tuple[dict[str, Tensor], MinMaxStats | None]:
    """The denoiser weights (and normalisation statistics, when stored) of a trained baseline.

    Accepts a Lightning checkpoint of :class:`~mamihoi.lightning.HOIDiffusionModule` (its ``state_dict`` holds
    the EMA weights when training used ``EMAWeightAveraging``) or a plain ``MaMiHOI.state_dict()`` file.
    """
    file = Path(path).expanduser()
    if not file.is_file():
        raise FileNotFoundError(f"init_from_baseline: no checkpoint at {file}")
    payload = torch.load(file, map_location="cpu", weights_only=True)
    if not isinstance(payload, Mapping):
        raise TypeError(f"init_from_baseline: {file} holds a {type(payload).__name__}, expected a checkpoint dict")
    stats = None
    if "state_dict" in payload:
        state = {k[len("denoiser."):]: v for k, v in payload["state_dict"].items() if k.startswith("denoiser.")}
        if not state:
            raise KeyError(f"init_from_baseline: {file} has no 'denoiser.*' weights (not a HOIDiffusionModule "
                           "checkpoint?)")
        extra = payload.get(CHECKPOINT_KEY, {})
        if "normalisation" in extra:
            stats = MinMaxStats.from_dict(extra["normalisation"])
    else:
        state = dict(payload)
    return state, stats


def datamodule_representation(datamodule: Any):
    """The datamodule's ``Representation`` (what its batches are normalised with), or None."""
    return getattr(datamodule, "representation", None) if datamodule is not None else None


def datamodule_objects(datamodule: Any, device: torch.device):
    """A copy of the datamodule's ``ObjectLibrary`` on ``device`` (the datamodule's own stays where it is)."""
    library = getattr(datamodule, "object_library", None) if datamodule is not None else None
    if library is None:
        return None
    if device.type == "cpu":
        return library
    return copy.copy(library).to(device)


def to_plain_config(value: Any, name: str) -> Any:
    """Turn an argument object into what a checkpoint can store and jsonargparse can rebuild.

    ``nn.Module`` s exposing a ``hparams`` dict (``MaMiHOI``) and ``DiffusionSampler`` s become
    ``{"class_path", "init_args"}`` (a sampler's init_args: its ``SamplerOptions.as_dict()``); plain data passes
    through; anything else raises.
    """
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [to_plain_config(v, name) for v in value]
    if isinstance(value, Mapping):
        return {str(k): to_plain_config(v, name) for k, v in value.items()}
    options = getattr(value, "options", None) if not isinstance(value, nn.Module) else None
    if callable(getattr(options, "as_dict", None)):  # a DiffusionSampler's SamplerOptions
        options = options.as_dict()
    init_args = getattr(value, "hparams", None) if isinstance(value, nn.Module) else options
    if isinstance(init_args, Mapping):
        cls = type(value)
        return {"class_path": f"{cls.__module__}.{cls.__qualname__}",
                "init_args": to_plain_config(dict(init_args), name)}
    raise TypeError(f"{name}: a {type(value).__name__} cannot be stored as a hyperparameter; pass an object with "
                    "a `hparams` dict (nn.Module) or `options` dict, or build the module through the CLI config")


def denoiser_config(denoiser: nn.Module | None) -> dict[str, Any] | None:
    """The denoiser as a ``class_path`` config a checkpoint can rebuild (None, with a warning, if it cannot)."""
    try:
        return to_plain_config(denoiser, "denoiser")
    except TypeError:
        from lightning.pytorch.utilities import rank_zero_warn

        rank_zero_warn(f"HOIDiffusionModule: the {type(denoiser).__name__} denoiser has no `hparams` dict, so "
                       "checkpoints cannot rebuild it: pass it again, load_from_checkpoint(path, denoiser=...)")
        return None


def same_stats(a: MinMaxStats, b: MinMaxStats) -> bool:
    """Whether two sets of min-max statistics agree (to 1e-6 m)."""
    return torch.allclose(a.min, b.min, atol=1e-6, rtol=0) and torch.allclose(a.max, b.max, atol=1e-6, rtol=0)


def check_batch(denoiser: nn.Module, batch: Mapping[str, Any]) -> None:
    """The batch's text and BPS sizes are what the denoiser was built for (a readable error otherwise)."""
    text_dim = getattr(denoiser, "text_dim", None)
    if text_dim is not None and batch["text_embedding"].shape[-1] != text_dim:
        raise ValueError(f"the data's text embeddings have {batch['text_embedding'].shape[-1]} dims but the "
                         f"denoiser expects text_dim={text_dim}: set model.denoiser.init_args.backbone.text_dim")
    bps_points = getattr(denoiser, "bps_points", None)
    if bps_points is not None and batch["bps"].shape[1] != bps_points:
        raise ValueError(f"the data's BPS has {batch['bps'].shape[1]} points but the denoiser expects "
                         f"bps_points={bps_points}: set model.denoiser.init_args.backbone.bps_points")


def as_sampler(value: Any, name: str):
    """A ``DiffusionSampler`` from itself, None, or its stored config ``{"class_path", "init_args"}``."""
    from mamihoi.diffusion import DiffusionSampler

    if value is None or isinstance(value, DiffusionSampler):
        return value
    if isinstance(value, Mapping) and str(value.get("class_path", "")).rsplit(".", 1)[-1] == "DiffusionSampler":
        return DiffusionSampler(**dict(value.get("init_args", {})))
    raise TypeError(f"{name}: expected a mamihoi.diffusion.DiffusionSampler, got {type(value).__name__}")


def stored_denoiser_hparams(path: str) -> dict[str, Any] | None:
    """The denoiser's constructor arguments stored in a HOIDiffusionModule checkpoint (None for a bare state dict)."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    config = payload.get("hyper_parameters", {}).get("denoiser") if isinstance(payload, dict) else None
    init_args = config.get("init_args") if isinstance(config, dict) else None
    return upgrade_init_args(init_args) if isinstance(init_args, dict) else None


def upgrade_denoiser_config(config: Any) -> Any:
    """A stored ``denoiser`` hyperparameter ``{"class_path", "init_args"}`` with flat ``MaMiHOI`` keywords of
    earlier releases translated to the option groups (anything else is returned as it is)."""
    if not isinstance(config, dict) or not isinstance(config.get("init_args"), dict):
        return config
    if not str(config.get("class_path", "")).endswith(".MaMiHOI") or not is_flat(config["init_args"]):
        return config
    return {**config, "init_args": upgrade_init_args(config["init_args"])}
