"""Perceptual metrics over evaluator features (paper App. B.3): FID, R-precision, MM-Dist, Diversity, MultiModality.

Every function takes feature tensors already produced by a text-motion evaluator (``[N, D]`` co-embeddings, see
:mod:`mamihoi.models.evaluator`) and computes in float64. The definitions follow the text-to-motion evaluation that
CHOIS ships (lijiaman/chois_release ``t2m_eval/utils/metrics.py``: ``calculate_frechet_distance``,
``calculate_R_precision`` / ``calculate_top_k``, ``calculate_matching_score``, ``calculate_diversity``,
``calculate_multimodality``; protocol in ``t2m_eval/final_evaluations.py``: pools of 32 and 300 diversity pairs).

Differences from those functions, all deliberate:

- The covariance square root is eigen-based: ``tr((S1 S2)^(1/2)) = sum_i sqrt(lambda_i)`` with ``lambda_i`` the
  eigenvalues of the symmetric PSD matrix ``S1^(1/2) S2 S1^(1/2)`` (``torch.linalg.eigh``, negative round-off
  clamped to 0), which equals the trace of ``scipy.linalg.sqrtm(S1 @ S2)`` that the reference uses, never
  produces an imaginary part and needs no ``eps`` fallback.
- Ranks break distance ties in favour of the matched item (the reference's ``np.argsort`` order is arbitrary
  on ties).
- Random draws (pools, diversity pairs) come from a seeded ``torch.Generator`` instead of the global NumPy state.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

__all__ = [
    "R_PRECISION_POOL_SIZE", "DIVERSITY_TIMES", "MULTIMODALITY_TIMES", "feature_statistics",
    "frechet_distance_from_statistics", "frechet_distance", "euclidean_distance_matrix", "r_precision_pools",
    "r_precision", "matching_distance", "diversity", "multimodality",
]

#: 1 matched + 31 mismatched candidates (paper App. B.3; the reference's evaluation batch size)
R_PRECISION_POOL_SIZE = 32
#: number of random pairs of the Diversity metric (reference ``final_evaluations.py``: ``diversity_times``)
DIVERSITY_TIMES = 300
#: pairs per text of MultiModality (the text-to-motion protocol's ``mm_num_times``)
MULTIMODALITY_TIMES = 10

Direction = Literal["text_to_motion", "motion_to_text"]


def _features(name: str, x: Tensor, dims: int = 2) -> Tensor:
    if not isinstance(x, Tensor) or not x.is_floating_point():
        got = x.dtype if isinstance(x, Tensor) else type(x).__name__
        raise TypeError(f"{name}: expected a floating-point tensor, got {got}")
    if x.dim() != dims:
        want = "[N, D]" if dims == 2 else "[C, R, D]"
        raise ValueError(f"{name}: expected shape {want}, got {list(x.shape)}")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN/inf features; check the evaluator's inputs")
    return x.to(torch.float64)


def feature_statistics(features: Tensor) -> tuple[Tensor, Tensor]:
    """Mean ``[D]`` and unbiased covariance ``[D, D]`` (``np.cov(rowvar=False)``) of ``features [N, D]``, float64."""
    x = _features("features", features)
    if x.shape[0] < 2:
        raise ValueError(f"features: a covariance needs at least 2 samples, got {x.shape[0]}")
    mu = x.mean(0)
    centred = x - mu
    return mu, centred.T @ centred / (x.shape[0] - 1)


def _psd_sqrt(matrix: Tensor) -> Tensor:
    """Symmetric square root of a symmetric PSD matrix (eigen-decomposition, negative round-off clamped)."""
    values, vectors = torch.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * values.clamp_min(0).sqrt()) @ vectors.T


def frechet_distance_from_statistics(mu1: Tensor, sigma1: Tensor, mu2: Tensor, sigma2: Tensor) -> Tensor:
    """``||mu1 - mu2||^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2))`` of two Gaussians (means ``[D]``, covariances ``[D, D]``).

    Returns a float64 scalar, clamped at 0 (round-off can make equal distributions give -1e-12).
    """
    mu1, mu2, sigma1, sigma2 = (t.to(torch.float64) for t in (mu1, mu2, sigma1, sigma2))
    d = mu1.shape[-1]
    if mu1.shape != (d,) or mu2.shape != (d,) or sigma1.shape != (d, d) or sigma2.shape != (d, d):
        raise ValueError(f"frechet_distance: expected means [D] and covariances [D, D] of one D, got "
                         f"{list(mu1.shape)}, {list(sigma1.shape)}, {list(mu2.shape)}, {list(sigma2.shape)}")
    root1 = _psd_sqrt(sigma1)
    inner = root1 @ sigma2 @ root1
    tr_covmean = torch.linalg.eigvalsh((inner + inner.T) / 2).clamp_min(0).sqrt().sum()
    diff = mu1 - mu2
    value = diff @ diff + torch.trace(sigma1) + torch.trace(sigma2) - 2 * tr_covmean
    return value.clamp_min(0)


def frechet_distance(features1: Tensor, features2: Tensor) -> Tensor:
    """FID between two feature sets ``[N1, D]`` and ``[N2, D]`` (e.g. generated vs ground-truth motions)."""
    a, b = _features("features1", features1), _features("features2", features2)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"frechet_distance: feature sizes differ, {a.shape[1]} and {b.shape[1]}")
    return frechet_distance_from_statistics(*feature_statistics(a), *feature_statistics(b))


def euclidean_distance_matrix(a: Tensor, b: Tensor) -> Tensor:
    """``dist[..., i, j] = ||a[..., i, :] - b[..., j, :]||`` for ``a [..., N1, D]``, ``b [..., N2, D]`` (float64)."""
    return torch.cdist(a.to(torch.float64), b.to(torch.float64), compute_mode="donot_use_mm_for_euclid_dist")


def r_precision_pools(num_samples: int, pool_size: int = R_PRECISION_POOL_SIZE, *,
                      generator: torch.Generator | None = None, shuffle: bool = True) -> Tensor:
    """Indices ``[P, pool_size]`` splitting ``num_samples`` items into ``P = num_samples // pool_size`` pools.

    Each item is in at most one pool; the remainder is left out (the reference evaluates batches of 32 with
    ``drop_last=True``). ``shuffle=False`` keeps the given order (consecutive blocks, as the reference's loader);
    ``shuffle=True`` draws the assignment with ``generator``.
    """
    if pool_size < 2:
        raise ValueError(f"pool_size: expected at least 2 (1 matched + mismatched), got {pool_size}")
    if num_samples < pool_size:
        raise ValueError(f"R-precision needs at least pool_size={pool_size} samples, got {num_samples}; "
                         "evaluate more windows or lower pool_size")
    pools = num_samples // pool_size
    order = torch.randperm(num_samples, generator=generator) if shuffle else torch.arange(num_samples)
    return order[: pools * pool_size].reshape(pools, pool_size)


def r_precision(text: Tensor, motion: Tensor, pools: Tensor, top_k: int = 3,
                direction: Direction = "text_to_motion") -> Tensor:
    """Top-1..``top_k`` R-precision: the fraction of items whose match ranks within the k nearest of its pool.

    Args:
        text, motion: ``[N, D]`` co-embeddings; row i of each is a matched pair.
        pools: ``[P, S]`` long indices into the rows (:func:`r_precision_pools`): inside a pool every item is
            ranked against the S candidates of the other modality (1 matched + S - 1 mismatched).
        top_k: largest k reported.
        direction: ``"text_to_motion"`` (each text ranks the pool's motions: the reference code,
            ``calculate_R_precision(text_embeddings, motion_embeddings)``) or ``"motion_to_text"`` (each motion
            ranks the texts, the wording of paper App. B.3).

    Returns:
        ``[top_k]`` float64, entry k-1 = top-k precision (non-decreasing in k).
    """
    t, m = _features("text", text), _features("motion", motion)
    if t.shape != m.shape:
        raise ValueError(f"text and motion must have the same shape, got {list(t.shape)} and {list(m.shape)}")
    if direction not in ("text_to_motion", "motion_to_text"):
        raise ValueError(f"direction: expected 'text_to_motion' or 'motion_to_text', got {direction!r}")
    if pools.dim() != 2 or pools.dtype not in (torch.int32, torch.int64) or pools.numel() == 0:
        raise ValueError(f"pools: expected a non-empty [P, S] integer tensor, got {list(pools.shape)} {pools.dtype}")
    if not 1 <= top_k <= pools.shape[1]:
        raise ValueError(f"top_k: expected 1..{pools.shape[1]} (the pool size), got {top_k}")
    pools = pools.to(t.device, torch.long)
    queries, candidates = (t, m) if direction == "text_to_motion" else (m, t)
    dist = euclidean_distance_matrix(queries[pools], candidates[pools])  # [P, S, S]
    matched = dist.diagonal(dim1=1, dim2=2)  # [P, S]
    rank = (dist < matched[..., None]).sum(-1)  # candidates strictly closer than the match
    hits = rank.reshape(-1, 1) < torch.arange(1, top_k + 1, device=rank.device)  # [P*S, top_k]
    return hits.to(torch.float64).mean(0)


def matching_distance(text: Tensor, motion: Tensor) -> Tensor:
    """MM-Dist (the reference's "Matching Score"): mean ``||text_i - motion_i||`` over matched pairs ``[N, D]``."""
    t, m = _features("text", text), _features("motion", motion)
    if t.shape != m.shape:
        raise ValueError(f"text and motion must have the same shape, got {list(t.shape)} and {list(m.shape)}")
    return (t - m).norm(dim=-1).mean()


def diversity(features: Tensor, times: int = DIVERSITY_TIMES, *, generator: torch.Generator | None = None) -> Tensor:
    """Mean distance between ``times`` random pairs of ``features [N, D]``.

    The two index lists are drawn independently, each without replacement (reference ``calculate_diversity``),
    so a pair may pair an item with itself. Needs ``N > times``.
    """
    x = _features("features", features)
    n = x.shape[0]
    if not 0 < times < n:
        raise ValueError(f"diversity: needs more samples than pairs, got {n} samples for times={times}; "
                         "evaluate more windows or lower times")
    first = torch.randperm(n, generator=generator)[:times].to(x.device)
    second = torch.randperm(n, generator=generator)[:times].to(x.device)
    return (x[first] - x[second]).norm(dim=-1).mean()


def multimodality(features: Tensor, times: int = MULTIMODALITY_TIMES, *,
                  generator: torch.Generator | None = None) -> Tensor:
    """Mean distance between ``times`` random pairs of motions generated for the same text.

    Args:
        features: ``[C, R, D]``: R generated motions for each of C texts. The same two index lists (each drawn
            without replacement from ``range(R)``) are used for every text (reference ``calculate_multimodality``).
        times: pairs per text; needs ``R > times``.
    """
    x = _features("features", features, dims=3)
    r = x.shape[1]
    if not 0 < times < r:
        raise ValueError(f"multimodality: needs more repeats per text than pairs, got R={r} for times={times}")
    first = torch.randperm(r, generator=generator)[:times].to(x.device)
    second = torch.randperm(r, generator=generator)[:times].to(x.device)
    return (x[:, first] - x[:, second]).norm(dim=-1).mean()
