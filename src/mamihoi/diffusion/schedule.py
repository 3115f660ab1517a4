"""Noise schedule: the cosine schedule of Nichol & Dhariwal on diffusers schedulers, x0 prediction.

alpha_bar(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2), s = 0.008, and
beta_i = min(1 - alpha_bar(i + 1) / alpha_bar(i), 0.999) for i = 0 .. T - 1 (diffusers' ``squaredcos_cap_v2``).
The network predicts the clean sample x0 (``prediction_type="sample"``). Clamping of x0 is done by the
sampler (only on chosen channels), so every scheduler here is built with ``clip_sample=False``.
"""

from __future__ import annotations

from typing import Literal

import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler
from torch import Tensor

NUM_TRAIN_TIMESTEPS = 1000
BETA_SCHEDULE = "squaredcos_cap_v2"
PREDICTION_TYPE = "sample"

SamplerName = Literal["ddpm", "ddim", "dpmpp"]
SAMPLERS: tuple[str, ...] = ("ddpm", "ddim", "dpmpp")

_COMMON = {"beta_schedule": BETA_SCHEDULE, "prediction_type": PREDICTION_TYPE}


def _check_timesteps(num_train_timesteps: int) -> None:
    if not isinstance(num_train_timesteps, int) or num_train_timesteps < 2:
        raise ValueError(f"num_train_timesteps must be an int >= 2, got {num_train_timesteps!r}")


def make_train_scheduler(num_train_timesteps: int = NUM_TRAIN_TIMESTEPS) -> DDPMScheduler:
    """The training-time scheduler (forward process ``add_noise`` and the schedule's ``alphas_cumprod``)."""
    _check_timesteps(num_train_timesteps)
    return DDPMScheduler(
        num_train_timesteps=num_train_timesteps, clip_sample=False, variance_type="fixed_small", **_COMMON
    )


def make_sampling_scheduler(
    sampler: str,
    num_inference_steps: int,
    *,
    num_train_timesteps: int = NUM_TRAIN_TIMESTEPS,
    device: torch.device | str | None = None,
) -> DDPMScheduler | DDIMScheduler | DPMSolverMultistepScheduler:
    """A fresh scheduler of the named kind with its timesteps set.

    - ``"ddpm"``: ancestral sampling with the posterior variance (``fixed_small``); with
      ``num_inference_steps == num_train_timesteps`` this is the paper's 1000-step protocol.
      Fewer steps respace the chain (``trailing`` spacing, so the first step is at t = T - 1).
    - ``"ddim"``: DDIM, ``trailing`` spacing, final alpha_bar set to one; ``eta`` is given per step.
      ``num_inference_steps`` must divide ``num_train_timesteps`` (diffusers' DDIM steps back by T // steps).
    - ``"dpmpp"``: DPM-Solver++ (multistep, ``solver_order=2``), deterministic, last step to sigma = 0.

    Schedulers carry per-run state (the solver's history), so build one per sampling call.
    """
    _check_timesteps(num_train_timesteps)
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if not isinstance(num_inference_steps, int) or not 1 <= num_inference_steps <= num_train_timesteps:
        raise ValueError(
            f"steps must be an int in [1, {num_train_timesteps}] for sampler {sampler!r}, got {num_inference_steps!r}"
        )
    if sampler == "ddim" and num_train_timesteps % num_inference_steps:
        # diffusers' DDIM steps back by T // steps, which skips or repeats timesteps otherwise
        raise ValueError(
            f"DDIM steps must divide num_train_timesteps={num_train_timesteps} (e.g. 10, 20, 25, 50, 100), "
            f"got {num_inference_steps}"
        )
    scheduler: DDPMScheduler | DDIMScheduler | DPMSolverMultistepScheduler
    if sampler == "ddpm":
        scheduler = DDPMScheduler(
            num_train_timesteps=num_train_timesteps,
            clip_sample=False,
            variance_type="fixed_small",
            timestep_spacing="trailing",
            **_COMMON,
        )
    elif sampler == "ddim":
        scheduler = DDIMScheduler(
            num_train_timesteps=num_train_timesteps,
            clip_sample=False,
            set_alpha_to_one=True,
            timestep_spacing="trailing",
            **_COMMON,
        )
    else:
        scheduler = DPMSolverMultistepScheduler(
            num_train_timesteps=num_train_timesteps,
            algorithm_type="dpmsolver++",
            solver_order=2,
            thresholding=False,
            **_COMMON,
        )
    scheduler.set_timesteps(num_inference_steps, device=device)
    return scheduler


def add_noise(scheduler: DDPMScheduler, x0: Tensor, noise: Tensor, timesteps: Tensor) -> Tensor:
    """Forward process q(x_t | x0): ``sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise``.

    ``x0``, ``noise``: [B, T, D]; ``timesteps``: [B] long in [0, num_train_timesteps).
    """
    if noise.shape != x0.shape:
        raise ValueError(f"noise must have the shape of x0 {tuple(x0.shape)}, got {tuple(noise.shape)}")
    if timesteps.ndim != 1 or timesteps.shape[0] != x0.shape[0]:
        raise ValueError(f"timesteps must be [B={x0.shape[0]}], got shape {tuple(timesteps.shape)}")
    return scheduler.add_noise(x0, noise, timesteps.to(device=x0.device, dtype=torch.long))
