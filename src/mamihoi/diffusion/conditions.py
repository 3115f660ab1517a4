"""Conditions passed to the denoiser, and classifier-free-guidance dropout of condition groups.

The denoiser's forward contract is ``model(x_t [B,T,220], timesteps [B] long, conditions) -> x0_hat [B,T,220]``
with ``conditions`` a mapping holding (some of) :data:`CONDITION_KEYS`. For classifier-free guidance the
conditions are grouped; *dropping* a group for a sample sets that sample's tensors of the group to zero
(``False`` for boolean masks), which is also what the unconditional branch sees at sampling time.
The geometry group is everything that describes the object: the BPS offsets and the object centre that dense
GAPA tokens read (``bps_centre``), so the unconditional branch sees no object at all.

The waypoint condition's batch keys were ``cond`` / ``cond_mask`` in earlier releases
(:data:`mamihoi.format.batch.RENAMED_BATCH_KEYS`); :func:`conditions_from_batch` is the one place that still reads
them, with a ``DeprecationWarning``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import warnings

import torch
from torch import Tensor

from mamihoi.format.batch import RENAMED_BATCH_KEYS

CONDITION_KEYS: tuple[str, ...] = ("waypoints", "waypoint_mask", "bps", "bps_centre", "text_embedding", "mask")
CONDITION_GROUPS: dict[str, tuple[str, ...]] = {
    "text": ("text_embedding",),
    "geometry": ("bps", "bps_centre"),
    "waypoints": ("waypoints", "waypoint_mask"),
}


def with_current_keys(batch: Mapping[str, object]) -> Mapping[str, object]:
    """``batch`` itself, or a shallow copy with the keys of earlier releases (``cond``, ``cond_mask``) renamed to
    today's (``waypoints``, ``waypoint_mask``) and a DeprecationWarning. Raises ValueError if it has both names."""
    old = [key for key in RENAMED_BATCH_KEYS if key in batch]
    if not old:
        return batch
    both = [key for key in old if RENAMED_BATCH_KEYS[key] in batch]
    if both:
        raise ValueError(f"the batch has both {both} and their new names {[RENAMED_BATCH_KEYS[k] for k in both]}; "
                         "keep the new names only")
    names = ", ".join(f"{key!r} -> {RENAMED_BATCH_KEYS[key]!r}" for key in old)
    warnings.warn(f"conditions_from_batch: batch keys {names} (their earlier names) are deprecated; build the batch "
                  "with the new names", DeprecationWarning, stacklevel=3)
    return {RENAMED_BATCH_KEYS.get(key, key): value for key, value in batch.items()}


def conditions_from_batch(batch: Mapping[str, object]) -> dict[str, Tensor]:
    """The denoiser conditions held by a batch (the keys of :data:`CONDITION_KEYS` that it has; earlier key names
    are renamed by :func:`with_current_keys`)."""
    batch = with_current_keys(batch)
    if "mask" not in batch:
        raise KeyError(f"batch lacks the condition key 'mask' (valid frames); it has {sorted(batch)}")
    return {k: batch[k] for k in CONDITION_KEYS if k in batch}  # type: ignore[misc]


def check_groups(groups: Iterable[str]) -> tuple[str, ...]:
    groups = tuple(groups)
    unknown = [g for g in groups if g not in CONDITION_GROUPS]
    if unknown:
        raise ValueError(f"unknown condition group(s) {unknown}; expected a subset of {tuple(CONDITION_GROUPS)}")
    return groups


def drop_conditions(conditions: Mapping[str, Tensor], dropped: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Zero the chosen samples of each chosen group.

    Args:
        conditions: condition tensors, batch-first ``[B, ...]``.
        dropped: ``{group: [B] bool}``, True where that sample's group is dropped. Groups whose keys are
            absent from ``conditions`` are ignored (nothing to drop).

    Returns:
        A new dict (inputs are not modified).
    """
    out = dict(conditions)
    for group, which in dropped.items():
        check_groups([group])
        if which.dtype != torch.bool or which.ndim != 1:
            raise ValueError(f"dropped[{group!r}] must be a [B] bool tensor, got {which.dtype} {tuple(which.shape)}")
        for key in CONDITION_GROUPS[group]:
            if key not in out:
                continue
            value = out[key]
            if value.shape[0] != which.shape[0]:
                raise ValueError(
                    f"conditions[{key!r}] has batch size {value.shape[0]}, dropped[{group!r}] has {which.shape[0]}"
                )
            keep = ~which.to(value.device).reshape(-1, *([1] * (value.ndim - 1)))
            out[key] = value & keep if value.dtype == torch.bool else value * keep.to(value.dtype)
    return out


def null_conditions(conditions: Mapping[str, Tensor], groups: Iterable[str]) -> dict[str, Tensor]:
    """The unconditional branch of classifier-free guidance: ``groups`` dropped for every sample."""
    groups = check_groups(groups)
    batch = next(iter(conditions.values())).shape[0]
    device = next(iter(conditions.values())).device
    all_true = torch.ones(batch, dtype=torch.bool, device=device)
    return drop_conditions(conditions, {g: all_true for g in groups})


def sample_dropout(
    batch_size: int,
    probabilities: Mapping[str, float],
    *,
    device: torch.device | str = "cpu",
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """Independent Bernoulli draws per sample and group: ``{group: [B] bool}`` for groups with p > 0."""
    out: dict[str, Tensor] = {}
    for group, p in probabilities.items():
        check_groups([group])
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability of {group!r} must be in [0, 1], got {p}")
        if p == 0.0:
            continue
        gen_device = generator.device if generator is not None else device
        u = torch.rand(batch_size, generator=generator, device=gen_device)
        out[group] = (u < p).to(device)
    return out
