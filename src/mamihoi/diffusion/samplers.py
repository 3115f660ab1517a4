"""Sampling: ancestral DDPM, DDIM and DPM-Solver++ on diffusers schedulers, all with x0 prediction.

One entry point, :func:`sample` (and :class:`DiffusionSampler`, the same with its :class:`SamplerOptions` stored,
for configs).
At every step, with x_t the current sample at timestep t:

1. inpainting: the ``waypoint_mask`` entries of x_t are replaced by
   ``sqrt(alpha_bar_t) waypoints + sqrt(1 - alpha_bar_t) eps`` (fresh eps each step);
2. x0 = model(x_t, t, c); with classifier-free guidance (scale w != 1)
   ``x0 = x0(x_t, t, null(c)) + w (x0(x_t, t, c) - x0(x_t, t, null(c)))``, null(c) = c with the chosen
   condition groups zeroed (one batched forward of size 2B); w = 1 is plain conditional sampling (one forward);
3. clamp x0 to [-1, 1] on the clamped channels (default: the min-max normalised COM and joint positions);
4. in the last ``guidance_last_k`` steps, each reconstruction-guidance callable maps x0 -> x0
   (see :mod:`mamihoi.diffusion.guidance`), or (x0, t) -> x0 when its ``timestep_aware`` is True (the
   release's guidance, :mod:`mamihoi.diffusion.release_guidance`);
5. the ``waypoint_mask`` entries of x0 are set to the waypoints (at the last step only with
   ``impose_last_step``); the scheduler steps x_t -> x_{t-1} from x0.

The entries under ``waypoint_mask`` are the *imposed entries* (docs/glossary.md): in MaMi-HOI the waypoint
condition, in a long sequence also the overlap frames a window shares with the previous one. The result is the last
step's x0 (which each scheduler's last update returns, up to rounding), so its imposed entries equal ``waypoints``
exactly, unless ``impose_last_step=False``: then they are the model's own last prediction (x_t was inpainted), as
CHOIS leaves the overlap frames of a sliding window before its crossfade. Earlier keyword names (``known``,
``known_mask``, ``impose_known_last_step``) still work with a ``DeprecationWarning`` (:data:`RENAMED_KEYWORDS`).
Call ``model.eval()`` first (dropout).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import torch
from torch import Tensor

from mamihoi.format.representation import FEATURE_DIM, NORMALISED_CHANNELS
from mamihoi.diffusion._renamed import renamed_keywords
from mamihoi.diffusion.conditions import CONDITION_GROUPS, check_groups, null_conditions
from mamihoi.diffusion.schedule import NUM_TRAIN_TIMESTEPS, SAMPLERS, add_noise, make_sampling_scheduler
from mamihoi.diffusion.schedule import make_train_scheduler

Denoiser = Callable[[Tensor, Tensor, Mapping[str, Tensor]], Tensor]
GuidanceFn = Callable[[Tensor], Tensor]
StepCallback = Callable[[int, int, Tensor], None]

DEFAULT_STEPS: dict[str, int] = {"ddpm": NUM_TRAIN_TIMESTEPS, "ddim": 50, "dpmpp": 20}
ChannelSpec = slice | Sequence[int] | Sequence[slice] | Tensor | None


def channel_mask(channels: ChannelSpec, dim: int = FEATURE_DIM) -> Tensor:
    """A ``[dim]`` bool mask from a slice, indices, a list of slices, a bool/index tensor, or None (all)."""
    if channels is None:
        return torch.ones(dim, dtype=torch.bool)
    if isinstance(channels, Tensor) and channels.dtype == torch.bool:
        if channels.shape != (dim,):
            raise ValueError(f"clamp_channels bool mask must be [{dim}], got {list(channels.shape)}")
        return channels.clone()
    mask = torch.zeros(dim, dtype=torch.bool)
    if isinstance(channels, slice):
        mask[channels] = True
    elif isinstance(channels, Tensor) or all(isinstance(c, int) for c in channels):
        index = torch.as_tensor(channels, dtype=torch.long)
        if index.numel() and (int(index.min()) < -dim or int(index.max()) >= dim):
            raise ValueError(f"clamp_channels indices must be in [0, {dim}), got {index.tolist()}")
        mask[index] = True
    else:
        for s in channels:
            if not isinstance(s, slice):
                raise TypeError(f"clamp_channels: expected slices or ints, got {type(s).__name__}")
            mask[s] = True
    return mask


@dataclass(frozen=True)
class SamplerOptions:
    """The options a :class:`DiffusionSampler` stores (the keywords of :func:`sample` that configs set).

    Its field defaults are the one declaration of the defaults of :func:`sample`, :func:`guided_x0` and
    :class:`DiffusionSampler` (their signatures read ``SamplerOptions.<field>``).

    Attributes:
        sampler: ``"ddpm"``, ``"ddim"`` or ``"dpmpp"``. steps: denoising steps (None = the sampler's default).
        eta: DDIM eta. guidance_scale: classifier-free guidance scale w. cfg_groups: condition groups dropped in
        the unconditional branch (None = all). guidance_last_k: steps with reconstruction guidance.
        clamp: clamp x0 on the normalised channels. num_train_timesteps: T of the training schedule.
    """

    sampler: str = "ddpm"
    steps: int | None = None
    eta: float = 0.0
    guidance_scale: float = 1.0
    cfg_groups: tuple[str, ...] | None = None
    guidance_last_k: int = 10
    clamp: bool = True
    num_train_timesteps: int = NUM_TRAIN_TIMESTEPS

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.cfg_groups is not None:
            object.__setattr__(self, "cfg_groups", check_groups(self.cfg_groups))

    def as_dict(self) -> dict[str, Any]:
        """``{name: value}`` in declaration order: the keywords of :func:`sample` (and of a config's init_args)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __getitem__(self, name: str) -> Any:
        """``options["steps"]``, the access of earlier releases (when ``options`` was a dict); deprecated."""
        warnings.warn(f"SamplerOptions: options[{name!r}] is deprecated, use options.{name}", DeprecationWarning,
                      stacklevel=2)
        if name not in self.as_dict():
            raise KeyError(name)
        return getattr(self, name)


def guided_x0(
    model: Denoiser,
    x_t: Tensor,
    timesteps: Tensor,
    conditions: Mapping[str, Tensor],
    *,
    guidance_scale: float = SamplerOptions.guidance_scale,
    null: Mapping[str, Tensor] | None = None,
) -> Tensor:
    """x0 prediction with classifier-free guidance: ``x0_u + w (x0_c - x0_u)``; w == 1 calls the model once.

    ``x_t``: [B,T,D]; ``timesteps``: [B] long; ``null``: the unconditional conditions (required when w != 1).
    """
    if guidance_scale == 1.0:
        return model(x_t, timesteps, conditions)
    if null is None:
        raise ValueError("guided_x0: null conditions are required when guidance_scale != 1")
    both = {k: torch.cat([conditions[k], null[k]], dim=0) for k in conditions}
    out = model(torch.cat([x_t, x_t], dim=0), torch.cat([timesteps, timesteps], dim=0), both)
    x0_cond, x0_uncond = out.chunk(2, dim=0)
    return x0_uncond + guidance_scale * (x0_cond - x0_uncond)


#: keyword names of earlier releases -> today's (accepted with a DeprecationWarning)
RENAMED_KEYWORDS: dict[str, str] = {"known": "waypoints", "known_mask": "waypoint_mask",
                                    "impose_known_last_step": "impose_last_step"}


def _check_inputs(
    conditions: Mapping[str, Tensor], shape: Sequence[int], imposed: Tensor | None, imposed_mask: Tensor | None
) -> tuple[int, int, int]:
    if len(shape) != 3 or any(int(s) <= 0 for s in shape):
        raise ValueError(f"shape must be (B, T, D) with positive sizes, got {tuple(shape)}")
    bsz, frames, dim = (int(s) for s in shape)
    for key, value in conditions.items():
        if not isinstance(value, Tensor) or value.shape[0] != bsz:
            got = list(value.shape) if isinstance(value, Tensor) else type(value).__name__
            raise ValueError(f"conditions[{key!r}] must be a batch-first tensor with B={bsz}, got {got}")
    if (imposed is None) != (imposed_mask is None):
        raise ValueError("waypoints and waypoint_mask must be given together")
    if imposed is not None and imposed_mask is not None:
        if tuple(imposed.shape) != (bsz, frames, dim) or tuple(imposed_mask.shape) != (bsz, frames, dim):
            raise ValueError(
                f"waypoints and waypoint_mask must have shape {[bsz, frames, dim]}, "
                f"got {list(imposed.shape)} and {list(imposed_mask.shape)}"
            )
        if imposed_mask.dtype != torch.bool:
            raise TypeError(f"waypoint_mask must be a bool tensor, got {imposed_mask.dtype}")
    return bsz, frames, dim


@renamed_keywords("sample()", **RENAMED_KEYWORDS)
def sample(
    model: Denoiser,
    conditions: Mapping[str, Tensor],
    shape: Sequence[int],
    *,
    sampler: str = SamplerOptions.sampler,
    steps: int | None = SamplerOptions.steps,
    eta: float = SamplerOptions.eta,
    guidance_scale: float = SamplerOptions.guidance_scale,
    cfg_groups: Iterable[str] | None = SamplerOptions.cfg_groups,
    guidance: Sequence[GuidanceFn] | None = None,
    guidance_last_k: int = SamplerOptions.guidance_last_k,
    waypoints: Tensor | None = None,
    waypoint_mask: Tensor | None = None,
    generator: torch.Generator | Sequence[torch.Generator] | None = None,
    clamp: bool = SamplerOptions.clamp,
    clamp_channels: ChannelSpec = NORMALISED_CHANNELS,
    num_train_timesteps: int = SamplerOptions.num_train_timesteps,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
    progress: bool = False,
    callback: StepCallback | None = None,
    impose_last_step: bool = True,
) -> Tensor:
    """Draw samples x0 ``[B, T, D]`` (normalised representation) from the denoiser.

    Args:
        model: ``model(x_t [B,T,D], timesteps [B] long, conditions) -> x0_hat [B,T,D]``.
        conditions: batch-first condition tensors (see :mod:`mamihoi.diffusion.conditions`).
        shape: ``(B, T, D)``.
        sampler: ``"ddpm"`` (ancestral; 1000 steps = the paper's protocol), ``"ddim"`` or ``"dpmpp"``
            (DPM-Solver++ 2M).
        steps: number of denoising steps (= model evaluations); default 1000 / 50 / 20 for ddpm / ddim / dpmpp;
            for DDIM a divisor of ``num_train_timesteps``.
        eta: DDIM stochasticity (0 = deterministic DDIM, 1 = DDPM-like variance); only for ``"ddim"``.
        guidance_scale: classifier-free guidance scale w (1 = conditional sampling, 0 = unconditional).
        cfg_groups: condition groups dropped in the unconditional branch (``"text"``, ``"geometry"``,
            ``"waypoints"``); default all groups. Pass ``DiffusionObjective.cfg_groups`` to drop exactly the
            groups trained with dropout.
        guidance: reconstruction-guidance callables ``x0 -> x0`` (``(x0, t) -> x0`` when ``fn.timestep_aware``)
            applied in the last ``guidance_last_k`` steps.
        waypoints, waypoint_mask: ``[B,T,D]`` values (normalised units) and bool mask of the imposed entries
            (inpainted into x_t, set on x0; both or neither); in MaMi-HOI the batch's waypoint condition.
        generator: random source (initial noise, ancestral noise, inpainting noise): same seed, same sample.
            A sequence of B generators seeds each sample on its own, so a sample does not depend on its batch.
        clamp: clamp x0 to [-1, 1] on ``clamp_channels`` (None = all channels, as the reference code) each step.
        num_train_timesteps: T of the training schedule.
        device, dtype: of the sample; device defaults to that of the first condition tensor.
        progress: show a tqdm bar. callback: ``callback(step_index, timestep, x0)`` after each step.
        impose_last_step: set the imposed entries of the last step's x0 too (False: x_t is still inpainted
            at every step, the returned x0 is the model's there).

    ``known=`` / ``known_mask=`` / ``impose_known_last_step=``, the earlier names of ``waypoints`` /
    ``waypoint_mask`` / ``impose_last_step``, still work (deprecated).
    """
    bsz, frames, dim = _check_inputs(conditions, shape, waypoints, waypoint_mask)
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if eta != 0.0 and sampler != "ddim":
        raise ValueError(f"eta applies to sampler='ddim' only, got eta={eta} with sampler={sampler!r}")
    if guidance_last_k < 0:
        raise ValueError(f"guidance_last_k must be >= 0, got {guidance_last_k}")
    steps = DEFAULT_STEPS[sampler] if steps is None else steps
    if device is None:
        device = next(iter(conditions.values())).device if conditions else torch.device("cpu")
    scheduler = make_sampling_scheduler(sampler, steps, num_train_timesteps=num_train_timesteps, device=device)
    noiser = make_train_scheduler(num_train_timesteps)
    groups = tuple(CONDITION_GROUPS) if cfg_groups is None else check_groups(cfg_groups)
    if guidance_scale != 1.0 and not groups:
        raise ValueError("guidance_scale != 1 needs at least one condition group in cfg_groups to drop, got none "
                         "(a model trained without condition dropout has no unconditional branch)")
    null = null_conditions(conditions, groups) if guidance_scale != 1.0 else None
    clamp_mask = channel_mask(clamp_channels, dim).to(device) if clamp else None
    if waypoints is not None and waypoint_mask is not None:
        waypoints, waypoint_mask = waypoints.to(device=device, dtype=dtype), waypoint_mask.to(device)

    per_sample = isinstance(generator, Sequence)
    if per_sample and len(generator) != bsz:
        raise ValueError(f"generator: got {len(generator)} generators for a batch of {bsz}; pass one per sample")
    if per_sample:
        generator = list(generator)  # diffusers' schedulers take a list of per-sample generators

    def randn() -> Tensor:
        if per_sample:
            return torch.cat([torch.randn((1, frames, dim), generator=g, device=g.device, dtype=dtype).to(device)
                              for g in generator])
        gen_device = generator.device if generator is not None else device
        return torch.randn((bsz, frames, dim), generator=generator, device=gen_device, dtype=dtype).to(device)

    x = randn() * scheduler.init_noise_sigma
    timesteps = scheduler.timesteps
    step_kwargs: dict[str, object] = {"generator": generator}
    if sampler == "ddim":
        step_kwargs["eta"] = eta
    iterator = enumerate(timesteps)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, total=len(timesteps), desc=f"sampling ({sampler})")
    for i, t_tensor in iterator:
        t = int(t_tensor)  # plain ints index the schedulers' CPU tables on any device
        t_batch = torch.full((bsz,), t, dtype=torch.long, device=device)
        if waypoints is not None:
            x = torch.where(waypoint_mask, add_noise(noiser, waypoints, randn(), t_batch), x)
        with torch.no_grad():
            x_in = scheduler.scale_model_input(x, t)
            x0 = guided_x0(model, x_in, t_batch, conditions, guidance_scale=guidance_scale, null=null)
        if x0.shape != x.shape:
            raise ValueError(f"model output must have shape {list(x.shape)}, got {list(x0.shape)}")
        if clamp_mask is not None:
            x0 = torch.where(clamp_mask, x0.clamp(-1.0, 1.0), x0)
        if guidance and i >= len(timesteps) - guidance_last_k:
            for fn in guidance:
                x0 = (fn(x0, t) if getattr(fn, "timestep_aware", False) else fn(x0)).detach()
        if waypoints is not None and (impose_last_step or i < len(timesteps) - 1):
            x0 = torch.where(waypoint_mask, waypoints, x0)
        x = scheduler.step(x0, t, x, **step_kwargs).prev_sample
        if callback is not None:
            callback(i, t, x0)
    # The last update of each scheduler returns x0 (up to rounding); return x0 itself so that clamping,
    # guidance and the imposed waypoint entries hold exactly.
    return x0


class DiffusionSampler:
    """:func:`sample` with its options stored (for configs); ``sampler(model, conditions, shape, **overrides)``.

    The keywords are those of :class:`SamplerOptions`, held as ``.options`` (a config writes them under
    ``init_args:``).
    """

    def __init__(
        self,
        *,
        sampler: str = SamplerOptions.sampler,
        steps: int | None = SamplerOptions.steps,
        eta: float = SamplerOptions.eta,
        guidance_scale: float = SamplerOptions.guidance_scale,
        cfg_groups: Sequence[str] | None = SamplerOptions.cfg_groups,
        guidance_last_k: int = SamplerOptions.guidance_last_k,
        clamp: bool = SamplerOptions.clamp,
        num_train_timesteps: int = SamplerOptions.num_train_timesteps,
    ) -> None:
        self.options = SamplerOptions(
            sampler=sampler, steps=steps, eta=eta, guidance_scale=guidance_scale,
            cfg_groups=None if cfg_groups is None else tuple(cfg_groups), guidance_last_k=guidance_last_k,
            clamp=clamp, num_train_timesteps=num_train_timesteps)

    @classmethod
    def from_options(cls, options: SamplerOptions) -> DiffusionSampler:
        """The sampler of ``options``."""
        return cls(**options.as_dict())

    def __call__(
        self, model: Denoiser, conditions: Mapping[str, Tensor], shape: Sequence[int], **overrides: object
    ) -> Tensor:
        return sample(model, conditions, shape, **{**self.options.as_dict(), **overrides})  # type: ignore[arg-type]

    def __repr__(self) -> str:
        return f"DiffusionSampler({', '.join(f'{k}={v!r}' for k, v in self.options.as_dict().items())})"
