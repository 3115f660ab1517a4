"""A real learning test: a tiny denoiser overfits 4 sequences with the full objective, then samples them back.

Measured (CPU, one thread, seed 0): evaluation loss 1.39 -> 0.067 (about 20x) in 300 Adam steps (about 5 s);
mean absolute error of the samples against the batch 0.016 (DDIM 20 steps, DPM-Solver++ 10, DDPM 1000).
Run with ``-s`` to print the figures.
"""

from __future__ import annotations

import pytest
import torch

from tests.diffusion._diffusion_toys import TinyDenoiser, condition_keys, make_batch
from mamihoi.diffusion import DiffusionObjective, sample

STEPS = 300


@pytest.fixture(scope="module")
def trained():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # module-scoped: set here too, before the autouse fixture of conftest.py runs
    try:
        torch.manual_seed(0)
        batch, rep = make_batch(4, 16, seed=11)
        model = TinyDenoiser(frames=16, hidden=256)
        objective = DiffusionObjective()

        def evaluation_loss() -> float:
            g = torch.Generator().manual_seed(123)  # the same 8 (t, noise) draws before and after
            with torch.no_grad():
                return sum(objective(model, batch, denormalise=rep.denormalise, generator=g).total.item()
                           for _ in range(8)) / 8

        before = evaluation_loss()
        optimiser = torch.optim.Adam(model.parameters(), lr=5e-3, foreach=True)
        schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=5e-3, total_steps=STEPS, pct_start=0.1)
        g = torch.Generator().manual_seed(0)
        for _ in range(STEPS):
            loss = objective(model, batch, denormalise=rep.denormalise, generator=g).total
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
        model.eval()
        after = evaluation_loss()
        print(f"\nlearning test: evaluation loss {before:.4f} -> {after:.4f} ({before / after:.1f}x), {STEPS} steps")
        yield model, batch, before, after
    finally:
        torch.set_num_threads(threads)


def test_the_loss_falls_tenfold(trained) -> None:
    _, _, before, after = trained
    assert after * 10 <= before, (before, after)


@pytest.mark.parametrize(("sampler", "steps"), [("ddim", 20), ("dpmpp", 10), ("ddpm", 1000)])
def test_samples_reproduce_the_training_batch(trained, sampler: str, steps: int) -> None:
    model, batch, _, _ = trained
    x = sample(model, condition_keys(batch), batch["motion"].shape, sampler=sampler, steps=steps,
               generator=torch.Generator().manual_seed(0))
    error = (x - batch["motion"]).abs().mean().item()
    assert error < 0.04, error
    # the conditions select the sequence: each sample is far from the other sequences
    others = (x - batch["motion"].roll(1, dims=0)).abs().mean().item()
    assert others > 5 * error, (error, others)
