"""A tiny trained checkpoint (3 steps on 4 synthetic sequences, tiny model and CLIP) shared by the module tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests._tolerance import fan_in
from tests.lightning._lt_fixtures import LT_DATA, register_tiny_clip, tiny_denoiser


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """``tiny.ckpt`` of a HOIDiffusionModule fitted 3 steps with a HOIDataModule (window 32)."""
    import lightning as L

    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.synthetic import generate_dataset
    from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule

    base = tmp_path_factory.mktemp("pipeline_ckpt")
    register_tiny_clip(base / "clip")
    generate_dataset(base / "data", num_sequences=4, seed=3, sdf_grid_dim=16, test_fraction=0.5,
                     objects=("smallbox", "woodchair"))
    trainer = L.Trainer(max_steps=3, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False, default_root_dir=str(base / "run"))
    trainer.fit(HOIDiffusionModule(tiny_denoiser(), evaluation=EvaluationOptions(sample_every_n_epochs=0)),
                datamodule=HOIDataModule(str(base / "data"), **LT_DATA))
    trainer.save_checkpoint(base / "tiny.ckpt")
    return base / "tiny.ckpt"


@pytest.fixture(scope="session")
def pipe(tiny_checkpoint, tmp_path_factory):
    from mamihoi.pipeline import HOIPipeline

    cache = tmp_path_factory.mktemp("pipeline_cache")
    return HOIPipeline.from_checkpoint(tiny_checkpoint, cache_dir=cache / "objects", text_cache_dir=cache / "text")


@pytest.fixture(scope="session")
def sampling_terms(pipe):
    """``n(steps, windows=1)`` for tests/_tolerance.py: the reductions along a sampling chain of ``steps``
    denoiser calls per window (every layer of the denoiser, each attention over the window's tokens, the
    guidance's forward kinematics along <= 24 joints and its sum over frame pairs), ``windows`` windows chained
    through their known frames, then forward kinematics and the canonical-to-world transform of the decoding."""
    from mamihoi.models.denoiser import SelfAttention

    denoiser, frames = pipe.module.denoiser, pipe.window
    attentions = sum(isinstance(m, SelfAttention) for m in denoiser.modules())
    per_step = fan_in(denoiser) + attentions * (frames + 1) + 3 * 24 + frames * frames
    return lambda steps, windows=1: windows * steps * per_step + 3 * 24 + 3
