"""HOIDiffusionModule: fit/validate/test, checkpoints (EMA, normalisation), fine-tuning adapters, sampling options."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from lightning.pytorch.callbacks import EMAWeightAveraging, ModelCheckpoint

from tests._tolerance import assert_rounding_close, fan_in
from tests.lightning._lt_fixtures import datamodule, tiny_denoiser
from mamihoi.diffusion import DiffusionSampler, GuidanceOptions, ObjectiveOptions
from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule
from mamihoi.lightning._support import check_batch
from mamihoi.metrics import COLUMNS

FAST = DiffusionSampler(sampler="dpmpp", steps=3)


def _trainer(tmp_path, **kwargs) -> L.Trainer:
    options = {"accelerator": "cpu", "logger": False, "enable_progress_bar": False, "enable_model_summary": False,
               "enable_checkpointing": False, "default_root_dir": str(tmp_path), "limit_val_batches": 2,
               "callbacks": [EMAWeightAveraging(decay=0.9, use_buffers=False)], "num_sanity_val_steps": 0}
    return L.Trainer(**{**options, **kwargs})


def _module(variant: str = "full", sample_every_n_epochs: int = 1, **kwargs) -> HOIDiffusionModule:
    evaluation = EvaluationOptions(sample_every_n_epochs=sample_every_n_epochs, waypoint_frames=(8, 16, 24))
    return HOIDiffusionModule(tiny_denoiser(variant), val_sampler=FAST, test_sampler=FAST, evaluation=evaluation,
                              **kwargs)


@pytest.fixture(scope="module")
def fitted(lt_root, tmp_path_factory):
    """(module, datamodule, checkpoint path) after one short epoch with EMA and validation sampling."""
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("fitted")
    dm, module = datamodule(lt_root), _module()
    during = ModelCheckpoint(dirpath=folder, filename="during", every_n_train_steps=3, save_top_k=-1)
    trainer = _trainer(folder, max_epochs=1, limit_train_batches=3, enable_checkpointing=True,
                       callbacks=[EMAWeightAveraging(decay=0.9, use_buffers=False), during])
    trainer.fit(module, dm)
    path = folder / "model.ckpt"
    trainer.save_checkpoint(path)
    return module, dm, path, dict(trainer.callback_metrics)


def test_validation_logs_losses_and_sampled_metrics(fitted) -> None:
    _, dm, _, metrics = fitted
    assert {"val/loss", "val/loss_simple", "val/loss_contact", "val/loss_fk", "val/loss_object_points"} <= set(metrics)
    assert all(f"val/{column}" in metrics for column in COLUMNS)
    assert all(torch.isfinite(metrics[f"val/{column}"]) for column in COLUMNS)
    assert metrics["val/sampled_windows"] == min(len(dm.datasets["val"]), dm.eval_batch_size)


def test_checkpoint_holds_ema_weights_and_statistics(fitted) -> None:
    module, dm, path, _ = fitted
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    stats = dm.representation.stats
    saved = checkpoint["mamihoi"]["normalisation"]
    assert torch.equal(torch.tensor(saved["min"]), stats.min) and torch.equal(torch.tensor(saved["max"]), stats.max)
    # saved during training (step 3, the last): the EMA weights differ from the raw ones, and after fit the
    # module holds the EMA weights (what validation, test and predict use)
    during = torch.load(path.parent / "during.ckpt", map_location="cpu", weights_only=True)
    ema, raw = during["state_dict"], during["current_model_state"]
    assert any(not torch.equal(ema[k], raw[k]) for k in ema)
    for key, value in module.state_dict().items():
        assert torch.equal(value, ema[key]), key


def test_load_from_checkpoint_rebuilds_and_samples_identically(fitted) -> None:
    module, dm, path, _ = fitted
    loaded = HOIDiffusionModule.load_from_checkpoint(path, map_location="cpu")
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    for key, value in loaded.state_dict().items():
        assert torch.equal(value, checkpoint["state_dict"][key]), key
    assert loaded.denoiser.hparams == module.denoiser.hparams
    assert loaded.val_sampler.options == module.val_sampler.options
    assert torch.equal(loaded.normalisation.max, dm.representation.stats.max)
    batch = next(iter(dm.test_dataloader()))
    module.load_state_dict(loaded.state_dict())
    torch.testing.assert_close(loaded.sample(batch, FAST, batch_idx=3), module.sample(batch, FAST, batch_idx=3),
                               rtol=0, atol=0)


def test_test_logs_every_paper_column(fitted, tmp_path) -> None:
    module, dm, _, _ = fitted
    trainer = _trainer(tmp_path, callbacks=[])
    results = trainer.test(module, dm, verbose=False)[0]
    assert [k for k in results if k.startswith("test/")] == [f"test/{c}" for c in COLUMNS]


def test_inpainting_imposes_the_conditions(fitted) -> None:
    module, dm, _, _ = fitted
    module.set_options(guidance={"inpaint_conditions": True})
    try:
        batch = next(iter(dm.test_dataloader()))
        x0 = module.sample(batch, FAST)
    finally:
        module.set_options(guidance=GuidanceOptions())
    given = batch["waypoint_mask"] & batch["mask"][..., None]
    assert given.any()
    torch.testing.assert_close(x0[given], batch["waypoints"][given], rtol=0, atol=0)


def test_guidance_reaches_the_sampler(fitted, monkeypatch) -> None:
    from mamihoi.diffusion import FeetOnFloorGuidance, HandObjectContactGuidance

    module, dm, _, _ = fitted
    seen = {}

    def spy(model, conditions, shape, **kwargs):
        seen.update(kwargs)
        return torch.zeros(shape)

    monkeypatch.setattr(DiffusionSampler, "__call__", lambda self, *a, **k: spy(*a, **{**self.options.as_dict(), **k}))
    module.set_options(guidance={"names": ("hand_contact", "feet_on_floor")})
    try:
        module.sample(next(iter(dm.test_dataloader())), FAST, guided=True)
    finally:
        module.set_options(guidance=GuidanceOptions())
    assert [type(g) for g in seen["guidance"]] == [HandObjectContactGuidance, FeetOnFloorGuidance]


def test_finetune_adapters_from_a_baseline(lt_root, tmp_path) -> None:
    dm = datamodule(lt_root)
    baseline = _module("baseline", sample_every_n_epochs=0)
    _trainer(tmp_path / "base", max_steps=2, limit_val_batches=0).fit(baseline, dm)
    checkpoint = tmp_path / "baseline.ckpt"
    torch.save({"state_dict": baseline.state_dict(), "mamihoi": {"normalisation": baseline.normalisation.to_dict()}},
               checkpoint)
    full = _module("full", sample_every_n_epochs=0, init_from_baseline=str(checkpoint), train_only_adapters=True)
    initial_adapters = {k: v.clone() for k, v in full.denoiser.state_dict().items() if k.startswith(("kha", "gapa"))}
    _trainer(tmp_path / "full", max_steps=3, limit_val_batches=0, callbacks=[]).fit(full, dm)
    base_state = baseline.denoiser.state_dict()
    for key, value in full.denoiser.state_dict().items():
        if key.startswith(("kha.", "kha_input_proj.", "gapa.", "bps_to_geometry.")):
            continue
        assert torch.equal(value, base_state[key]), f"{key} changed although the backbone is frozen"
    assert not any(p.requires_grad for n, p in full.denoiser.named_parameters() if n.startswith("backbone."))
    changed = [k for k, v in full.denoiser.state_dict().items() if k in initial_adapters
               and not torch.equal(v, initial_adapters[k])]
    assert any(k.startswith("kha.zero_linears") for k in changed)


def test_release_guidance_reaches_the_sampler(fitted, monkeypatch) -> None:
    from mamihoi.diffusion import ReleaseReconstructionGuidance

    module, dm, _, _ = fitted
    seen = {}
    monkeypatch.setattr(DiffusionSampler, "__call__", lambda self, model, conditions, shape, **k:
                        seen.update(k) or torch.zeros(shape))
    module.set_options(guidance={"release": True})
    try:
        module.sample(next(iter(dm.test_dataloader())), FAST, guided=True)
        assert [type(g) for g in seen["guidance"]] == [ReleaseReconstructionGuidance]
        seen.clear()
        module.sample(next(iter(dm.test_dataloader())), FAST, guided=False)
        assert "guidance" not in seen
    finally:
        module.set_options(guidance=GuidanceOptions())


def test_init_from_baseline_refuses_a_different_activation(lt_root, tmp_path) -> None:
    """The checkpoint stores the baseline's hyperparameters; a GELU adapter model on a ReLU baseline would load
    (same shapes) and compute something else, so fit refuses it."""
    dm = datamodule(lt_root)
    baseline = _module("baseline", sample_every_n_epochs=0)
    checkpoint = tmp_path / "baseline.ckpt"
    _trainer(tmp_path / "base", max_steps=1, limit_val_batches=0, callbacks=[]).fit(baseline, dm)
    torch.save({"state_dict": baseline.state_dict(), "hyper_parameters": dict(baseline.hparams),
                "mamihoi": {"normalisation": baseline.normalisation.to_dict()}}, checkpoint)
    full = HOIDiffusionModule(tiny_denoiser("full", activation="gelu"), init_from_baseline=str(checkpoint),
                              evaluation=EvaluationOptions(sample_every_n_epochs=0))
    with pytest.raises(ValueError, match="activation='gelu' but the baseline was trained with activation='relu'"):
        _trainer(tmp_path / "full", max_steps=1, limit_val_batches=0, callbacks=[]).fit(full, dm)


def test_bad_arguments_and_mismatched_data_are_named(lt_root) -> None:
    with pytest.raises(ValueError, match="guidance: unknown"):
        HOIDiffusionModule(tiny_denoiser(), guidance=GuidanceOptions(names=("gravity",)))
    with pytest.raises(ValueError, match="num_train_timesteps"):
        HOIDiffusionModule(tiny_denoiser(), objective=ObjectiveOptions(num_train_timesteps=100))
    module = HOIDiffusionModule(tiny_denoiser(text_dim=16))
    batch = next(iter(datamodule(lt_root).test_dataloader()))
    with pytest.raises(ValueError, match="text_dim=16"):
        check_batch(module.denoiser, batch)
    with pytest.raises(RuntimeError, match="normalisation"):
        _ = module.representation


class _PlainDenoiser(torch.nn.Module):
    """A denoiser without a ``hparams`` dict (not rebuildable from a checkpoint's config)."""

    def __init__(self) -> None:
        super().__init__()
        self.inner = tiny_denoiser("baseline")

    def forward(self, x_t, timesteps, conditions):
        return self.inner(x_t, timesteps, conditions)


def test_a_denoiser_without_config_is_passed_again_when_loading(lt_root, tmp_path) -> None:
    with pytest.warns(UserWarning, match="load_from_checkpoint"):
        module = HOIDiffusionModule(_PlainDenoiser(), val_sampler=FAST,
                                    evaluation=EvaluationOptions(sample_every_n_epochs=0))
    trainer = _trainer(tmp_path, max_steps=1, limit_val_batches=0, callbacks=[])
    trainer.fit(module, datamodule(lt_root))
    trainer.save_checkpoint(tmp_path / "plain.ckpt")
    loaded = HOIDiffusionModule.load_from_checkpoint(tmp_path / "plain.ckpt", denoiser=_PlainDenoiser())
    assert loaded.val_sampler.options == FAST.options
    for key, value in module.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)


def test_classifier_free_guidance_through_the_module(lt_root) -> None:
    """``HOIDiffusionModule.sample`` with guidance scale w, by hand: one DDIM step from t = 999 lands on noise
    level zero, so the sample is that step's guided x0, ``x0_u + w (x0_c - x0_u)`` (the formula of
    ``mamihoi.diffusion.samplers.guided_x0``), clamped to [-1, 1] on the min-max normalised channels (object COM
    0:3, joint positions 12:84; step 3 of the sampler's documented loop), times the frame mask. x0_c is the
    denoiser on the sampler's x_T with the batch's conditions, x0_u with the dropped group (text, the only one
    trained with dropout) zeroed, each computed here in its own call."""
    dm = datamodule(lt_root, shuffle=False)
    module = _module(objective=ObjectiveOptions(text_dropout=0.2), sample_every_n_epochs=0)
    batch = next(iter(dm.train_dataloader()))
    for scale in (0.0, 2.5):
        _check_guided_sample(module, batch, scale)


def _check_guided_sample(module: HOIDiffusionModule, batch: dict, scale: float) -> None:
    seen = []
    handle = module.denoiser.register_forward_pre_hook(lambda _, args: seen.append((args[0], args[1])))
    try:
        got = module.sample(batch, DiffusionSampler(sampler="ddim", steps=1, guidance_scale=scale))
    finally:
        handle.remove()
    assert len(seen) == 1 and seen[0][0].shape[0] == 2 * batch["motion"].shape[0]  # one call, both branches
    half = batch["motion"].shape[0]
    x_t, t = seen[0][0][:half], seen[0][1][:half]
    assert t.tolist() == [999] * half
    conditions = {k: batch[k] for k in ("waypoints", "waypoint_mask", "bps", "bps_centre", "text_embedding", "mask")
                  if k in batch}
    module.denoiser.eval()
    with torch.no_grad():
        x0_c = module.denoiser(x_t, t, conditions)
        x0_u = module.denoiser(x_t, t, {**conditions, "text_embedding": torch.zeros_like(batch["text_embedding"])})
    assert (x0_c - x0_u).abs().max() > 1e-3  # the text matters, so w is visible in the result
    expected = x0_u + scale * (x0_c - x0_u)
    for channels in (slice(0, 3), slice(12, 84)):
        expected[..., channels] = expected[..., channels].clamp(-1.0, 1.0)
    expected = expected * batch["mask"][..., None]
    # one batched call with both branches against two calls; the attention layers add the window's tokens
    from mamihoi.models.denoiser import SelfAttention

    attentions = sum(isinstance(m, SelfAttention) for m in module.denoiser.modules())
    assert_rounding_close(got, expected, n=fan_in(module.denoiser) + attentions * (1 + x_t.shape[1]) + 3)
