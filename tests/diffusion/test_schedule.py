"""The cosine schedule against its closed form, and the scheduler factory's choices."""

from __future__ import annotations

import math

import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.diffusion.schedule import (
    NUM_TRAIN_TIMESTEPS,
    add_noise,
    make_sampling_scheduler,
    make_train_scheduler,
)


def reference_alphas_cumprod(steps: int, s: float = 0.008) -> torch.Tensor:
    """alpha_bar(t) = cos^2(((t/T)+s)/(1+s) pi/2); beta_i = min(1 - alpha_bar(i+1)/alpha_bar(i), 0.999)."""

    def alpha_bar(t: float) -> float:
        return math.cos(((t / steps) + s) / (1 + s) * math.pi / 2) ** 2

    betas = torch.tensor([min(1 - alpha_bar(i + 1) / alpha_bar(i), 0.999) for i in range(steps)],
                         dtype=torch.float64)
    return torch.cumprod(1 - betas, dim=0)


@pytest.mark.parametrize("steps", [NUM_TRAIN_TIMESTEPS, 100])
def test_alphas_cumprod_match_the_cosine_formula(steps: int) -> None:
    scheduler = make_train_scheduler(steps)
    # diffusers' float32 cumulative product of `steps` factors against the float64 formula
    assert_rounding_close(scheduler.alphas_cumprod.double(), reference_alphas_cumprod(steps), n=steps + 4,
                          dtype=torch.float32)
    assert scheduler.config.prediction_type == "sample"
    assert not scheduler.config.clip_sample


def test_the_last_beta_is_capped() -> None:
    betas = make_train_scheduler().betas
    assert betas.max().item() == pytest.approx(0.999, abs=1e-6)
    assert betas[-1].item() == pytest.approx(0.999, abs=1e-6)


def test_add_noise_is_the_closed_form_forward_process() -> None:
    scheduler = make_train_scheduler()
    x0, noise = torch.randn(3, 5, 7), torch.randn(3, 5, 7)
    t = torch.tensor([0, 500, 999])
    ab = reference_alphas_cumprod(NUM_TRAIN_TIMESTEPS).float()[t][:, None, None]
    # the scheduler's float32 alpha_bar (a product of up to 1000 factors) against the float64 one, rounded
    assert_rounding_close(add_noise(scheduler, x0, noise, t), ab.sqrt() * x0 + (1 - ab).sqrt() * noise,
                          n=NUM_TRAIN_TIMESTEPS + 8)
    with pytest.raises(ValueError, match="timesteps must be"):
        add_noise(scheduler, x0, noise, t[:2])
    with pytest.raises(ValueError, match="noise must have the shape"):
        add_noise(scheduler, x0, noise[:, :2], t)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpmpp"])
def test_sampling_schedules_start_at_pure_noise_and_end_at_zero(sampler: str) -> None:
    """Start: the first step is t = 999, where the signal left is sqrt(alpha_bar) < 1e-2 (pure noise, unit
    sigma). End: the last step lands on noise level zero, so a model that always predicts x0 turns pure noise
    into exactly x0 (a chain stopping at t > 0 would keep sqrt(1 - alpha_bar) of the noise, or add fresh noise)."""
    scheduler = make_sampling_scheduler(sampler, 10)
    timesteps = scheduler.timesteps.tolist()
    assert len(timesteps) == 10 and timesteps[0] == 999
    assert timesteps == sorted(timesteps, reverse=True)
    assert scheduler.config.prediction_type == "sample"
    assert scheduler.init_noise_sigma == 1.0
    assert scheduler.alphas_cumprod[999].sqrt().item() < 1e-2
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randn(2, 5, 7, generator=gen)
    x = torch.randn(2, 5, 7, generator=gen)
    for t in scheduler.timesteps:
        x = scheduler.step(x0, t, x, generator=gen).prev_sample
    torch.testing.assert_close(x, x0, atol=1e-5, rtol=1e-5)


def test_full_ddpm_is_every_training_step() -> None:
    assert make_sampling_scheduler("ddpm", 1000).timesteps.tolist() == list(range(999, -1, -1))


def test_dpmpp_is_second_order_dpm_solver_plus_plus() -> None:
    config = make_sampling_scheduler("dpmpp", 10).config
    assert config.algorithm_type == "dpmsolver++" and config.solver_order == 2


def test_bad_scheduler_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="sampler must be one of"):
        make_sampling_scheduler("euler", 10)
    with pytest.raises(ValueError, match="steps must be an int in"):
        make_sampling_scheduler("ddim", 0)
    with pytest.raises(ValueError, match="steps must be an int in"):
        make_sampling_scheduler("ddim", 2000)
    with pytest.raises(ValueError, match="num_train_timesteps"):
        make_train_scheduler(1)
