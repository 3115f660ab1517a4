"""Tiny model sizes and random inputs for the model tests (imported by the test files and conftest)."""

from __future__ import annotations

import torch

FEATURES = 220
TINY = {
    "dim": 32,
    "depth": 2,
    "heads": 2,
    "dim_head": 16,
    "ff_dim": 32,
    "bps_points": 16,
    "bps_hidden": 32,
    "bps_code_dim": 8,
    "text_dim": 16,
    "time_sinusoid_dim": 8,
    "time_hidden_dim": 16,
    "gapa_geometry_dim": 24,
    "gapa_heads": 2,
    "gapa_dim_head": 8,
    "gapa_psi_hidden": 8,
    "dense_hidden_dim": 16,
    "max_frames": 32,
}


def make_conditions(batch: int = 3, frames: int = 10, *, seed: int = 0, padded_from: int | None = 7) -> dict:
    """Conditions with the batch contract's keys; sample 1 is padded from frame ``padded_from`` on."""
    generator = torch.Generator().manual_seed(seed)
    given = torch.rand(batch, frames, FEATURES, generator=generator) < 0.3
    mask = torch.ones(batch, frames, dtype=torch.bool)
    if padded_from is not None:
        mask[1, padded_from:] = False
    return {
        "waypoints": torch.randn(batch, frames, FEATURES, generator=generator) * given,
        "waypoint_mask": given,
        "bps": torch.randn(batch, TINY["bps_points"], 3, generator=generator) * 0.3,
        "bps_centre": torch.randn(batch, 3, generator=generator),
        "text_embedding": torch.randn(batch, TINY["text_dim"], generator=generator),
        "mask": mask,
    }


def make_inputs(batch: int = 3, frames: int = 10, *, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, dict]:
    generator = torch.Generator().manual_seed(seed + 1)
    x_t = torch.randn(batch, frames, FEATURES, generator=generator)
    timesteps = torch.randint(0, 1000, (batch,), generator=generator)
    return x_t, timesteps, make_conditions(batch, frames, seed=seed)


def tiny_basis() -> torch.Tensor:
    return torch.randn(TINY["bps_points"], 3, generator=torch.Generator().manual_seed(5)) * 0.5
