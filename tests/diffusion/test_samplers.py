"""Samplers: exactness on Gaussian data, reference update rules, determinism, CFG, clamping, inpainting."""

from __future__ import annotations

import pytest
import torch

from tests._tolerance import assert_rounding_close, fan_in
from tests.diffusion._diffusion_toys import RecordingModel, TinyDenoiser, condition_keys, make_batch
from mamihoi.format.representation import NORMALISED_CHANNELS
from mamihoi.diffusion.conditions import null_conditions
from mamihoi.diffusion.samplers import DiffusionSampler, channel_mask, guided_x0, sample
from mamihoi.diffusion.schedule import make_sampling_scheduler, make_train_scheduler

ALPHAS_CUMPROD = make_train_scheduler().alphas_cumprod.double()
SHAPE = (2, 6, 220)
NORMALISED_CHANNELS_MASK = channel_mask(NORMALISED_CHANNELS)


def gaussian_oracle(mean: float, std: float):
    """The exact x0 predictor E[x0 | x_t] for data x0 ~ N(mean, std^2) per entry."""

    def model(x_t, timesteps, conditions):
        ab = ALPHAS_CUMPROD[timesteps].float()[:, None, None]
        gain = ab.sqrt() * std**2 / (ab * std**2 + 1 - ab)
        return mean + gain * (x_t - ab.sqrt() * mean)

    return model


def nonlinear_model(x_t, timesteps, conditions):
    return torch.tanh(0.7 * x_t) + 0.001 * timesteps[:, None, None].float()


@pytest.fixture(scope="module")
def setup():
    batch, _ = make_batch(*SHAPE[:2])
    return TinyDenoiser(frames=SHAPE[1]).eval(), condition_keys(batch)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize(("sampler", "steps", "tolerance"), [("ddpm", 1000, 0.02), ("ddim", 200, 0.02),
                                                            ("dpmpp", 50, 0.01)])
def test_exact_denoiser_of_gaussian_data_samples_that_gaussian(sampler: str, steps: int, tolerance: float) -> None:
    """With the exact E[x0 | x_t] of N(0.2, 0.3^2) data, samples have that mean and standard deviation.

    The deterministic samplers map the noise's own empirical spread, so their std is compared to 0.3 times it.
    """
    mean, std = 0.2, 0.3
    shape = (4, 8, 220)
    conditions = {"mask": torch.ones(shape[:2], dtype=torch.bool)}
    x = sample(gaussian_oracle(mean, std), conditions, shape, sampler=sampler, steps=steps, generator=gen(1),
               clamp=False)
    spread = 1.0 if sampler == "ddpm" else torch.randn(shape, generator=gen(1)).std().item()
    assert abs(x.mean().item() - mean) < 0.01
    assert abs(x.std().item() / (std * spread) - 1) < tolerance


def test_few_step_dpmpp_beats_few_step_ddim_on_gaussian_data() -> None:
    shape = (4, 8, 220)
    conditions = {"mask": torch.ones(shape[:2], dtype=torch.bool)}
    spread = torch.randn(shape, generator=gen(1)).std().item()
    error = {}
    for sampler in ("ddim", "dpmpp"):
        x = sample(gaussian_oracle(0.2, 0.3), conditions, shape, sampler=sampler, steps=20, generator=gen(1),
                   clamp=False)
        error[sampler] = abs(x.std().item() / (0.3 * spread) - 1)
    assert error["dpmpp"] < error["ddim"]


def test_ddim_matches_the_closed_form_update() -> None:
    conditions = {"mask": torch.ones(SHAPE[:2], dtype=torch.bool)}
    out = sample(nonlinear_model, conditions, SHAPE, sampler="ddim", steps=8, generator=gen(2), clamp=False)
    x = torch.randn(SHAPE, generator=gen(2)).double()
    timesteps = make_sampling_scheduler("ddim", 8).timesteps.tolist()
    for i, t in enumerate(timesteps):
        x0 = nonlinear_model(x.float(), torch.full((2,), t), None).double()
        ab, ab_prev = ALPHAS_CUMPROD[t], ALPHAS_CUMPROD[timesteps[i + 1]] if i + 1 < len(timesteps) else 1.0
        eps = (x - ab.sqrt() * x0) / (1 - ab).sqrt()
        x = ab_prev**0.5 * x0 + (1 - ab_prev) ** 0.5 * eps
    # float32 sampler against the float64 recurrence: about six operations per step
    assert_rounding_close(out.double(), x, n=6 * len(timesteps), dtype=torch.float32)


def test_respaced_ddpm_matches_the_posterior_mean_and_variance() -> None:
    conditions = {"mask": torch.ones(SHAPE[:2], dtype=torch.bool)}
    out = sample(nonlinear_model, conditions, SHAPE, sampler="ddpm", steps=5, generator=gen(3), clamp=False)
    g = gen(3)
    x = torch.randn(SHAPE, generator=g).double()
    timesteps = make_sampling_scheduler("ddpm", 5).timesteps.tolist()
    for i, t in enumerate(timesteps):
        x0 = nonlinear_model(x.float(), torch.full((2,), t), None).double()
        ab = ALPHAS_CUMPROD[t]
        ab_prev = ALPHAS_CUMPROD[timesteps[i + 1]] if i + 1 < len(timesteps) else torch.tensor(1.0).double()
        beta = 1 - ab / ab_prev
        mean = ab_prev.sqrt() * beta / (1 - ab) * x0 + (1 - beta).sqrt() * (1 - ab_prev) / (1 - ab) * x
        x = mean
        if t > 0:
            x = x + ((1 - ab_prev) / (1 - ab) * beta).sqrt() * torch.randn(SHAPE, generator=g).double()
    assert_rounding_close(out.double(), x, n=10 * len(timesteps), dtype=torch.float32)  # ~10 operations a step


@pytest.mark.parametrize(("sampler", "kwargs"), [("ddpm", {"steps": 10}), ("ddim", {"steps": 5, "eta": 0.5}),
                                                 ("dpmpp", {"steps": 6})])
def test_same_seed_same_sample(setup, sampler: str, kwargs: dict) -> None:
    model, conditions = setup
    a = sample(model, conditions, SHAPE, sampler=sampler, generator=gen(7), **kwargs)
    b = sample(model, conditions, SHAPE, sampler=sampler, generator=gen(7), **kwargs)
    c = sample(model, conditions, SHAPE, sampler=sampler, generator=gen(8), **kwargs)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_guidance_scale_one_is_plain_conditional_sampling(setup) -> None:
    model, conditions = setup
    plain = sample(model, conditions, SHAPE, sampler="ddim", steps=5, generator=gen(0))
    cfg = sample(model, conditions, SHAPE, sampler="ddim", steps=5, generator=gen(0), guidance_scale=1.0,
                 cfg_groups=["text", "geometry"])
    assert torch.equal(plain, cfg)


def test_guided_x0_is_the_cfg_combination(setup) -> None:
    model, conditions = setup
    x_t, t = torch.randn(SHAPE, generator=gen(4)), torch.tensor([900, 20])
    null = null_conditions(conditions, ["text", "waypoints"])
    with torch.no_grad():
        got = guided_x0(model, x_t, t, conditions, guidance_scale=2.5, null=null)
        cond, uncond = model(x_t, t, conditions), model(x_t, t, null)
        one = guided_x0(model, x_t, t, conditions, guidance_scale=1.0, null=null)
    # one batched call (conditional and null halves together) against two calls, then the combination
    assert_rounding_close(got, uncond + 2.5 * (cond - uncond), n=fan_in(model) + 3)
    assert torch.equal(one, cond)


def test_guidance_scale_zero_is_unconditional_sampling(setup) -> None:
    model, conditions = setup
    null = null_conditions(conditions, ["geometry"])
    zero = sample(model, conditions, SHAPE, sampler="dpmpp", steps=5, generator=gen(0), guidance_scale=0.0,
                  cfg_groups=["geometry"])
    uncond = sample(model, null, SHAPE, sampler="dpmpp", steps=5, generator=gen(0))
    assert_rounding_close(zero, uncond, n=5 * (fan_in(model) + 10))  # batched CFG calls against plain ones


def test_cfg_drops_the_chosen_groups_in_the_second_half_of_the_batch(setup) -> None:
    model, conditions = setup
    recorder = RecordingModel(model)
    sample(recorder, conditions, SHAPE, sampler="ddim", steps=2, guidance_scale=3.0, cfg_groups=["text"])
    x_t, t, seen = recorder.calls[0]
    assert x_t.shape[0] == 4 and torch.equal(x_t[:2], x_t[2:])
    assert torch.equal(seen["text_embedding"][:2], conditions["text_embedding"])
    assert not seen["text_embedding"][2:].any()
    assert torch.equal(seen["bps"][2:], conditions["bps"])


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpmpp"])
def test_a_constant_prediction_is_returned_and_clamped_on_the_normalised_channels(sampler: str) -> None:
    conditions = {"mask": torch.ones(SHAPE[:2], dtype=torch.bool)}
    five = lambda x_t, t, c: torch.full_like(x_t, 5.0)  # noqa: E731
    normalised = torch.zeros(220, dtype=torch.bool)
    normalised[list(NORMALISED_CHANNELS)] = True
    clamped = sample(five, conditions, SHAPE, sampler=sampler, steps=4, generator=gen(0))
    torch.testing.assert_close(clamped[..., normalised], torch.ones(2, 6, 75), atol=1e-4, rtol=0)
    torch.testing.assert_close(clamped[..., ~normalised], torch.full((2, 6, 145), 5.0), atol=1e-4, rtol=0)
    everything = sample(five, conditions, SHAPE, sampler=sampler, steps=4, generator=gen(0), clamp_channels=None)
    torch.testing.assert_close(everything, torch.ones(SHAPE), atol=1e-4, rtol=0)
    free = sample(five, conditions, SHAPE, sampler=sampler, steps=4, generator=gen(0), clamp=False)
    torch.testing.assert_close(free, torch.full(SHAPE, 5.0), atol=1e-4, rtol=0)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpmpp"])
def test_inpainted_entries_equal_their_values_exactly(setup, sampler: str) -> None:
    model, conditions = setup
    known = torch.randn(SHAPE, generator=gen(5))
    known_mask = torch.rand(SHAPE, generator=gen(6)) > 0.7
    known_mask[:, :2] = True  # whole frames too, as in window overlaps
    out = sample(model, conditions, SHAPE, sampler=sampler, steps=5, waypoints=known, waypoint_mask=known_mask,
                 generator=gen(0))
    assert torch.equal(out[known_mask], known[known_mask])
    assert not torch.equal(out[~known_mask], known[~known_mask])


def test_inpainting_feeds_the_model_noised_known_values(setup) -> None:
    model, conditions = setup
    recorder = RecordingModel(model)
    known = torch.randn((8, 6, 220), generator=gen(5))
    conditions8 = {k: v.repeat(4, *([1] * (v.ndim - 1))) for k, v in conditions.items()}
    with pytest.warns(DeprecationWarning, match="known= is deprecated, use waypoints="):  # the earlier names
        sample(recorder, conditions8, (8, 6, 220), sampler="ddim", steps=4, known=known,
               known_mask=torch.ones_like(known, dtype=torch.bool), generator=gen(0))
    for x_t, t, _ in recorder.calls:
        ab = ALPHAS_CUMPROD[int(t[0])].float()
        eps = (x_t - ab.sqrt() * known) / (1 - ab).sqrt()
        assert abs(eps.mean().item()) < 0.03 and abs(eps.std().item() - 1) < 0.03


def test_guidance_runs_in_the_last_k_steps_only(setup) -> None:
    model, conditions = setup
    seen: list[int] = []
    timesteps: list[int] = []

    def tracer(x0):
        seen.append(len(timesteps))
        return x0 + 0.5

    sample(model, conditions, SHAPE, sampler="ddim", steps=5, guidance=[tracer], guidance_last_k=2,
           callback=lambda i, t, x0: timesteps.append(t))
    assert seen == [3, 4]
    assert timesteps == make_sampling_scheduler("ddim", 5).timesteps.tolist()
    shifted = sample(model, conditions, SHAPE, sampler="ddim", steps=5, guidance=[lambda x0: x0 + 0.5],
                     guidance_last_k=1, generator=gen(0), clamp=False)
    plain = sample(model, conditions, SHAPE, sampler="ddim", steps=5, generator=gen(0), clamp=False)
    assert_rounding_close(shifted, plain + 0.5, n=2)  # final DDIM step returns x0; + 0.5 inside or outside


def test_progress_bar_and_sampler_object(setup) -> None:
    model, conditions = setup
    configured = DiffusionSampler(sampler="dpmpp", steps=3)
    out = configured(model, conditions, SHAPE, generator=gen(0), progress=True)
    assert torch.equal(out, sample(model, conditions, SHAPE, sampler="dpmpp", steps=3, generator=gen(0)))
    assert "dpmpp" in repr(configured)


def test_sampler_options_are_one_typed_record() -> None:
    """``DiffusionSampler.options`` is a frozen ``SamplerOptions``: its fields are the constructor's keywords, it
    round-trips through ``as_dict`` (what configs and checkpoints store), bad values are refused, and the dict access
    of earlier releases still reads the value (deprecated)."""
    import dataclasses

    from mamihoi.diffusion import SamplerOptions

    configured = DiffusionSampler(sampler="ddim", steps=10, eta=0.5, guidance_scale=2.0, cfg_groups=["text"],
                                  guidance_last_k=3, clamp=False, num_train_timesteps=500)
    options = configured.options
    assert isinstance(options, SamplerOptions)
    assert options.as_dict() == {"sampler": "ddim", "steps": 10, "eta": 0.5, "guidance_scale": 2.0,
                                 "cfg_groups": ("text",), "guidance_last_k": 3, "clamp": False,
                                 "num_train_timesteps": 500}
    assert list(options.as_dict()) == [f.name for f in dataclasses.fields(SamplerOptions)]
    assert DiffusionSampler(**options.as_dict()).options == options
    assert DiffusionSampler.from_options(options).options == options
    assert DiffusionSampler().options == SamplerOptions()  # the same defaults, declared once
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.steps = 20  # type: ignore[misc]
    with pytest.raises(ValueError, match="sampler must be one of"):
        SamplerOptions(sampler="heun")
    with pytest.raises(ValueError, match="unknown condition group"):
        DiffusionSampler(cfg_groups=["objects"])
    with pytest.warns(DeprecationWarning, match=r"SamplerOptions: options\['steps'\] is deprecated"):
        assert options["steps"] == 10


def test_bad_sampling_input_is_named(setup) -> None:
    model, conditions = setup
    with pytest.raises(ValueError, match="eta applies to sampler='ddim'"):
        sample(model, conditions, SHAPE, sampler="ddpm", eta=0.5)
    with pytest.raises(ValueError, match="sampler must be one of"):
        sample(model, conditions, SHAPE, sampler="heun")
    with pytest.raises(ValueError, match="DDIM steps must divide"):
        sample(model, conditions, SHAPE, sampler="ddim", steps=30)
    with pytest.raises(ValueError, match="batch-first tensor with B=3"):
        sample(model, conditions, (3, 6, 220))
    with pytest.raises(ValueError, match="waypoints and waypoint_mask must be given together"):
        sample(model, conditions, SHAPE, waypoints=torch.zeros(SHAPE))
    with pytest.raises(TypeError, match="waypoint_mask must be a bool"):
        sample(model, conditions, SHAPE, waypoints=torch.zeros(SHAPE), waypoint_mask=torch.zeros(SHAPE))
    with pytest.raises(TypeError, match="pass waypoints= only"):
        sample(model, conditions, SHAPE, waypoints=torch.zeros(SHAPE), known=torch.zeros(SHAPE))
    with pytest.raises(TypeError, match="unexpected keyword argument 'knwon'"):
        sample(model, conditions, SHAPE, knwon=torch.zeros(SHAPE))
    with pytest.raises(ValueError, match="unknown condition group"):
        sample(model, conditions, SHAPE, guidance_scale=2.0, cfg_groups=["style"])
    with pytest.raises(ValueError, match="needs at least one condition group"):
        sample(model, conditions, SHAPE, guidance_scale=2.0, cfg_groups=())


@pytest.mark.parametrize("sampler, steps", [("ddpm", 8), ("dpmpp", 4)])
def test_per_sample_generators_make_a_sample_independent_of_its_batch(sampler: str, steps: int) -> None:
    """One generator per sample: row b of a batch equals that sample drawn alone with the same seed (the
    ancestral noise of DDPM included), and a wrong generator count is refused."""
    rows = [torch.zeros(1, 6, 220), torch.ones(1, 6, 220)]
    conditions = {"mask": torch.ones(2, 6, dtype=torch.bool)}
    both = sample(nonlinear_model, conditions, (2, 6, 220), sampler=sampler, steps=steps,
                  generator=[gen(11), gen(12)])
    for b, seed in enumerate((11, 12)):
        alone = sample(nonlinear_model, {"mask": conditions["mask"][b:b + 1]}, tuple(rows[b].shape), sampler=sampler,
                       steps=steps, generator=[gen(seed)])
        assert_rounding_close(both[b:b + 1], alone, n=10 * steps)  # batched against per-sample
    assert not torch.allclose(both[0], both[1])
    with pytest.raises(ValueError, match="got 1 generators for a batch of 2"):
        sample(nonlinear_model, conditions, (2, 6, 220), sampler=sampler, steps=steps, generator=[gen(1)])


@pytest.mark.parametrize("sampler", ["ddim", "dpmpp"])
def test_imposed_entries_left_to_the_model_at_the_last_step_only(setup, sampler: str) -> None:
    """``impose_last_step=False`` (CHOIS's sliding window, lijiaman/chois_release
    p_sample_loop_sliding_window_w_canonical: the previous frames overwrite x_t after every step but the last):
    every step is bit-identical to the default run but the last, whose x0 keeps the model's own (clamped)
    prediction on the imposed entries; the default still returns the imposed values exactly."""
    model, conditions = setup
    imposed = torch.randn(SHAPE, generator=gen(5))
    imposed_mask = torch.zeros(SHAPE, dtype=torch.bool)
    imposed_mask[:, :2] = True
    runs = {}
    for impose in (True, False):
        steps, recorder = [], RecordingModel(model)
        out = sample(recorder, conditions, SHAPE, sampler=sampler, steps=4, waypoints=imposed,
                     waypoint_mask=imposed_mask, generator=gen(0), callback=lambda i, t, x0: steps.append(x0.clone()),
                     impose_last_step=impose)
        runs[impose] = (out, steps, recorder.calls)
    (fixed, fixed_steps, fixed_calls), (free, free_steps, free_calls) = runs[True], runs[False]
    assert torch.equal(fixed[imposed_mask], imposed[imposed_mask])
    for a, b in zip(fixed_steps[:-1], free_steps[:-1]):
        assert torch.equal(a, b)
    for (xa, ta, _), (xb, tb, _) in zip(fixed_calls, free_calls):  # the model saw the same x_t every step
        assert torch.equal(xa, xb) and torch.equal(ta, tb)
    assert torch.equal(free[~imposed_mask], fixed[~imposed_mask])
    x_t, t, _ = free_calls[-1]
    own = model(x_t, t, conditions)
    own = torch.where(NORMALISED_CHANNELS_MASK, own.clamp(-1.0, 1.0), own)
    assert torch.equal(free[imposed_mask], own[imposed_mask])
    assert not torch.equal(free[imposed_mask], imposed[imposed_mask])


def test_the_earlier_impose_keyword_gives_the_same_sample(setup) -> None:
    """``impose_known_last_step=`` (the earlier name of ``impose_last_step=``) warns and draws the same sample."""
    model, conditions = setup
    imposed = torch.randn(SHAPE, generator=gen(5))
    imposed_mask = torch.zeros(SHAPE, dtype=torch.bool)
    imposed_mask[:, :2] = True
    common = dict(sampler="ddim", steps=4, waypoints=imposed, waypoint_mask=imposed_mask)
    new = sample(model, conditions, SHAPE, generator=gen(0), impose_last_step=False, **common)
    with pytest.warns(DeprecationWarning, match="impose_known_last_step= is deprecated, use impose_last_step="):
        old = sample(model, conditions, SHAPE, generator=gen(0), impose_known_last_step=False, **common)
    assert torch.equal(old, new)
    assert not torch.equal(new[imposed_mask], imposed[imposed_mask])  # the keyword reached the sampler
