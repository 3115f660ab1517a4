"""Input checks shared by the functional metrics: shapes, dtypes, prefix masks, finiteness on valid frames.

Every check raises a ``ValueError`` (or ``TypeError`` for dtypes) naming the argument, the expected and the
received value, so a bad batch fails at the metric's door instead of producing a silently wrong number.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor


def check_float(name: str, x: Tensor, trailing: Sequence[int | None], *, batch_dims: int) -> None:
    """Check that ``x`` is a floating tensor with ``batch_dims`` leading dims and the given trailing shape.

    ``None`` in ``trailing`` accepts any size there.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    want = batch_dims + len(trailing)
    if x.dim() != want or any(t is not None and s != t for s, t in zip(x.shape[batch_dims:], trailing)):
        shape = ["B", "T"][:batch_dims] + ["*" if t is None else str(t) for t in trailing]
        raise ValueError(f"{name}: expected shape [{', '.join(shape)}], got {list(x.shape)}")


def check_same_shape(name_a: str, a: Tensor, name_b: str, b: Tensor) -> None:
    """Check that two tensors have identical shapes."""
    if a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {list(a.shape)} and {list(b.shape)}")


def check_mask(mask: Tensor, batch: int, frames: int, *, name: str = "mask") -> Tensor:
    """Check a ``[B, T]`` boolean validity mask that is a prefix (padding at the end); return lengths ``[B]``."""
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
        got = mask.dtype if isinstance(mask, Tensor) else type(mask).__name__
        raise TypeError(f"{name}: expected a bool tensor, got {got}")
    if tuple(mask.shape) != (batch, frames):
        raise ValueError(f"{name}: expected shape [{batch}, {frames}], got {list(mask.shape)}")
    lengths = mask.sum(dim=1)
    prefix = torch.arange(frames, device=mask.device)[None, :] < lengths[:, None]
    if not torch.equal(prefix, mask):
        raise ValueError(f"{name}: valid frames must form a prefix of each sequence (padding only at the end)")
    if frames > 0 and bool((lengths == 0).any()):
        bad = torch.nonzero(lengths == 0).flatten().tolist()
        raise ValueError(f"{name}: every sequence needs at least one valid frame; sequences {bad} have none")
    return lengths


def check_finite(name: str, x: Tensor, mask: Tensor) -> None:
    """Raise when ``x [B, T, ...]`` holds NaN or inf on a valid frame (padding may hold anything)."""
    # NaN / inf propagate into a frame's sum; a per-frame sum reads the tensor once and allocates only [B, T]
    suspect = ~torch.isfinite(x.reshape(x.shape[0], x.shape[1], -1).sum(dim=-1)) & mask
    if not bool(suspect.any()):
        return
    rows, frames = torch.nonzero(suspect, as_tuple=True)
    bad = ~torch.isfinite(x[rows, frames]).reshape(len(rows), -1).all(dim=-1)  # not just an overflowing sum
    if bool(bad.any()):
        first = int(torch.nonzero(bad)[0])
        raise ValueError(
            f"{name}: non-finite values on valid frame {int(frames[first])} of sequence {int(rows[first])}"
        )


def zero_padding(x: Tensor, mask: Tensor) -> Tensor:
    """``x [B, T, ...]`` with padded frames set to 0, so padding values (even NaN) can never leak into sums."""
    if bool(mask.all()):
        return x
    view = mask.reshape(*mask.shape, *([1] * (x.dim() - 2)))
    return torch.where(view, x, torch.zeros((), dtype=x.dtype, device=x.device))


def check_scale(name: str, scale: Tensor, batch: int) -> None:
    """Check a positive per-sequence object scale ``[B]``."""
    check_float(name, scale, (), batch_dims=1)
    if scale.shape[0] != batch:
        raise ValueError(f"{name}: expected shape [{batch}], got {list(scale.shape)}")
    if not bool((scale > 0).all()) or not bool(torch.isfinite(scale).all()):
        raise ValueError(f"{name}: object scales must be finite and > 0, got {scale.tolist()}")
