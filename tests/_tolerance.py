"""The tests' one tolerance policy for float comparisons (``from tests._tolerance import assert_rounding_close``).

Which assertion:

- **Bit identity** (``torch.equal``) where it is guaranteed: the same inputs through the same kernels in the same
  order (an adapter at its zero init, a state dict round trip, the same call twice, a model after ``remove()``).
  Tests assert those exactly and do not use this module.
- **This module** where the two sides legitimately round differently: another dtype (float32 against a float64
  reference, bfloat16 autocast against float32), another kernel (fused against unfused attention, compiled
  against eager, nested against dense tensors, chunked against unchunked, batched against per-sample, a SIMD
  width chosen by ``ATEN_CPU_CAPABILITY``, one thread against two) or another reduction order (a DDP all-reduce
  against one process, a vectorised formula against a hand-written reference).

The tolerance. A sum of n floating-point terms, in *any* order or blocking (sequential, pairwise, SIMD lanes,
fused multiply-adds or not), is within gamma_n * sum|x_i| of the exact sum, gamma_n = n u / (1 - n u) ~ n u, with
u = eps / 2 the unit roundoff (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., Sec. 4.2). Two
evaluations are each that close to the exact value, so they differ by at most 2 gamma_n sum|x_i| ~ n eps sum|x_i|.
Dot products, matrix multiplies, softmax normalisers, means and norms are such sums, and along a chain of
operations the first-order bounds add (gamma_a + gamma_b <= gamma_(a+b)). Hence

    rtol = n * eps(dtype)          atol = rtol * scale

- ``n``: the number of terms accumulated along the deepest path from the inputs to a compared element: the sum
  of the reduction lengths on the way (each linear layer's fan-in, a normalisation's width, an attention's key
  count, a loss's element count, the items summed by an all-reduce). :func:`fan_in` adds up a module's layers:
  every branch counted, an upper bound of the deepest path. Operations that amplify relative error (a softmax
  turns its logits' absolute error into relative error of the weights; a normalisation divides by a spread) are
  not sums; in the models tested here the slack of the worst-case n covers them (GAPA: float32 against float64,
  checked on many seeds), and a test whose inputs are ill-conditioned says so and passes ``scale``.
- Linear in n, not sqrt(n): sqrt(n) u is the *typical* error of independent random roundings (a rule of thumb, not
  a bound). Two kernels differ systematically (another blocking, FMA contraction), and a test on another CPU must
  not flake, so the worst-case bound is used. It still catches bugs: wrong code is off by O(1) relative amounts,
  and n eps is 1.2e-4 for n = 1000 in float32 (2.2e-13 in float64).
- ``scale``: the bound is relative to sum|x_i|, the size of the *terms*, not of the result. An element that is a
  small result of large cancelling terms (a gradient entry near zero, a residual after a normalisation) can be
  off by far more than rtol times itself, so atol = rtol * scale with scale the largest magnitude of the two
  compared tensors (the norm-wise form of the bound); a test passes ``scale`` where it knows the terms are larger.
- Across dtypes, the eps of the lower-precision one (the higher-precision side is exact by comparison).

What this module is not for: tolerances that are a property of the thing tested rather than of rounding (a
physical error bound in metres, a voxel size, an analytic or interpolation approximation error, a statistical
margin on a sampled quantity, an optimiser's stopping criterion) stay where they are, stated in their own units;
so do comparisons with a closed form (an identity matrix, a constant, a rotation-conversion round trip), whose
error is the accuracy of an algorithm near its ill-conditioned inputs rather than a sum's rounding.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn


def eps(*dtypes: torch.dtype) -> float:
    """Machine epsilon of the lowest-precision floating dtype among ``dtypes``."""
    if not dtypes:
        raise ValueError("eps: give at least one dtype")
    return max(torch.finfo(d).eps for d in dtypes)


def tolerances(*dtypes: torch.dtype, n: int, scale: float = 1.0) -> dict[str, float]:
    """``{"rtol": n * eps, "atol": n * eps * scale}`` for ``torch.testing.assert_close(..., **tolerances(...))``,
    eps of the lowest precision among ``dtypes``; ``n`` terms accumulated, terms of magnitude ``scale``."""
    if n < 1:
        raise ValueError(f"tolerances: n (terms accumulated) must be >= 1, got {n}")
    if not math.isfinite(scale) or scale < 0:
        raise ValueError(f"tolerances: scale must be finite and >= 0, got {scale}")
    rtol = n * eps(*dtypes)
    return {"rtol": rtol, "atol": rtol * float(scale)}


def fan_in(module: nn.Module) -> int:
    """The summed reduction lengths of ``module``'s layers: ``in_features`` of every ``nn.Linear``, the kernel
    volume times input channels per group of every convolution, the width of every normalisation (twice where it
    takes a mean and a variance) and the
    embedding width of every ``nn.MultiheadAttention``'s packed input projection. Token counts (attention over
    T keys, a mean over frames) are not in the modules; add them at the call site."""
    total = 0
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            total += layer.in_features
        elif isinstance(layer, nn.modules.conv._ConvNd):
            total += layer.in_channels // layer.groups * math.prod(layer.kernel_size)
        elif isinstance(layer, nn.LayerNorm):
            total += 2 * math.prod(layer.normalized_shape)  # a mean and a variance
        elif isinstance(layer, nn.RMSNorm):
            total += math.prod(layer.normalized_shape)
        elif isinstance(layer, nn.GroupNorm):
            total += 2 * layer.num_channels // layer.num_groups
        elif isinstance(layer, nn.MultiheadAttention) and layer.in_proj_weight is not None:
            total += layer.embed_dim  # its out_proj is an nn.Linear, counted above
    return total


def assert_rounding_close(actual: Any, expected: Any, *, n: int, dtype: torch.dtype | None = None,
                 scale: float | None = None, msg: str | None = None) -> None:
    """``torch.testing.assert_close`` with the policy's tolerances (tensors or arrays of one dtype, as there).

    Args:
        actual, expected: the two sides (torch tensors, NumPy arrays or numbers).
        n: terms accumulated along the deepest path to a compared element (see the module docstring).
        dtype: the lowest precision either side was *computed* in, when the compared tensors were cast after the
            fact (a float32 result compared as float64); default: the tensors' own dtype.
        scale: magnitude of the summed terms; default: the largest magnitude among both sides.
        msg: passed on to ``torch.testing.assert_close``.
    """
    a, e = torch.as_tensor(actual), torch.as_tensor(expected)
    if not (a.is_floating_point() and e.is_floating_point()):
        raise TypeError(f"assert_rounding_close: floating-point values expected, got {a.dtype} and {e.dtype}; compare "
                        "integers with torch.equal")
    if scale is None:  # NaN and inf are compared by assert_close itself; they set no scale
        finite = [t.detach().abs().nan_to_num(0.0, posinf=0.0) for t in (a, e) if t.numel()]
        scale = max((t.max().item() for t in finite), default=0.0)
    options = tolerances(*((dtype,) if dtype is not None else (a.dtype, e.dtype)), n=n, scale=scale)
    torch.testing.assert_close(a, e, **options, msg=msg)
