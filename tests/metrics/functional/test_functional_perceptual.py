"""FID, R-precision, MM-Dist, Diversity and MultiModality against closed forms and slow loop references.

The slow references re-derive the formulas of lijiaman/chois_release ``t2m_eval/utils/metrics.py``
(``calculate_frechet_distance`` with ``scipy.linalg.sqrtm``, ``calculate_R_precision`` / ``calculate_top_k`` by
``np.argsort`` per query, ``calculate_diversity``, ``calculate_multimodality``) in NumPy loops. The metric classes
built on these functions run on the shared harness (tests/metrics/test_metrics_perceptual.py).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.metrics.functional.perceptual import (
    diversity, feature_statistics, frechet_distance, frechet_distance_from_statistics, matching_distance,
    multimodality, r_precision, r_precision_pools,
)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_fid_of_a_set_with_itself_is_zero() -> None:
    x = torch.randn(300, 16, generator=_gen(0), dtype=torch.float64) @ torch.randn(16, 16, generator=_gen(1),
                                                                                  dtype=torch.float64)
    assert frechet_distance(x, x).item() == pytest.approx(0.0, abs=1e-6)
    assert frechet_distance(x.float(), x.float()).item() == pytest.approx(0.0, abs=1e-6)


def test_fid_of_two_diagonal_gaussians_matches_the_closed_form() -> None:
    rng = np.random.default_rng(2)
    mu1, mu2 = rng.normal(size=6), rng.normal(size=6)
    a, b = rng.uniform(0.1, 3.0, size=6), rng.uniform(0.1, 3.0, size=6)  # variances
    expected = np.sum((mu1 - mu2) ** 2) + np.sum((np.sqrt(a) - np.sqrt(b)) ** 2)
    got = frechet_distance_from_statistics(*(torch.from_numpy(v) for v in (mu1, np.diag(a), mu2, np.diag(b))))
    assert got.item() == pytest.approx(expected, rel=1e-12)


def test_fid_of_sample_sets_matches_the_scipy_sqrtm_formula() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(400, 10)) @ rng.normal(size=(10, 10))
    y = rng.normal(size=(250, 10)) @ rng.normal(size=(10, 10)) + 0.7
    mu1, mu2 = x.mean(0), y.mean(0)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    covmean = scipy.linalg.sqrtm(s1 @ s2).real  # S1 S2 is not symmetric: the general square root
    expected = np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean)
    assert frechet_distance(torch.from_numpy(x), torch.from_numpy(y)).item() == pytest.approx(expected, rel=1e-9)
    mu, cov = feature_statistics(torch.from_numpy(x))
    # torch against NumPy: means and covariances are sums over the samples (covariance: of products of
    # centred values, whose rounding is relative to the features' size)
    assert_rounding_close(cov, s1, n=2 * len(x) + 2, scale=float(np.abs(x).max()) ** 2)
    assert_rounding_close(mu, mu1, n=len(x), scale=float(np.abs(x).max()))


def _slow_r_precision(queries: np.ndarray, candidates: np.ndarray, pools: np.ndarray, top_k: int) -> np.ndarray:
    hits = np.zeros(top_k)
    for pool in pools:
        for i, q in enumerate(pool):
            dists = [np.sqrt(np.sum((queries[q] - candidates[c]) ** 2)) for c in pool]
            ranked = list(np.argsort(dists))
            hits += [i in ranked[: k + 1] for k in range(top_k)]
    return hits / pools.size


@pytest.mark.parametrize("direction", ["text_to_motion", "motion_to_text"])
def test_r_precision_matches_a_loop_over_pools(direction: str) -> None:
    text = torch.randn(100, 8, generator=_gen(4), dtype=torch.float64)
    motion = text + 1.2 * torch.randn(100, 8, generator=_gen(5), dtype=torch.float64)
    pools = r_precision_pools(100, 32, generator=_gen(6))
    assert pools.shape == (3, 32) and len(set(pools.flatten().tolist())) == 96
    queries, candidates = (text, motion) if direction == "text_to_motion" else (motion, text)
    expected = _slow_r_precision(queries.numpy(), candidates.numpy(), pools.numpy(), 3)
    got = r_precision(text, motion, pools, 3, direction)
    np.testing.assert_allclose(got.numpy(), expected, rtol=0, atol=1e-12)
    assert 0 < got[0] < got[2] < 1  # informative case: neither chance nor perfect


def test_r_precision_of_random_features_is_at_chance() -> None:
    n = 32 * 400
    text = torch.randn(n, 16, generator=_gen(7))
    motion = torch.randn(n, 16, generator=_gen(8))
    got = r_precision(text, motion, r_precision_pools(n, generator=_gen(9)), 3)
    # k / 32 within ~4 standard deviations of a mean of 12800 Bernoulli(k/32) draws
    np.testing.assert_allclose(got.numpy(), np.arange(1, 4) / 32, atol=0.01)


def test_r_precision_of_identical_features_is_one() -> None:
    x = torch.randn(64, 12, generator=_gen(10))
    got = r_precision(x, x.clone(), r_precision_pools(64, generator=_gen(11)), 3)
    torch.testing.assert_close(got, torch.ones(3, dtype=torch.float64))


def test_r_precision_pools_in_order_are_consecutive_blocks() -> None:
    pools = r_precision_pools(70, 32, shuffle=False)
    torch.testing.assert_close(pools, torch.arange(64).reshape(2, 32))
    with pytest.raises(ValueError, match="at least pool_size=32"):
        r_precision_pools(31)


def test_matching_distance_is_the_mean_matched_distance() -> None:
    text = torch.zeros(3, 2, dtype=torch.float64)
    motion = torch.tensor([[3.0, 4.0], [0.0, 1.0], [0.0, 0.0]], dtype=torch.float64)
    assert matching_distance(text, motion).item() == pytest.approx(2.0)


def test_diversity_matches_a_loop_over_the_same_draws() -> None:
    x = torch.randn(50, 5, generator=_gen(12), dtype=torch.float64)
    draws = _gen(13)
    first, second = torch.randperm(50, generator=draws)[:20], torch.randperm(50, generator=draws)[:20]
    expected = np.mean([np.linalg.norm(x[i].numpy() - x[j].numpy()) for i, j in zip(first, second)])
    assert diversity(x, 20, generator=_gen(13)).item() == pytest.approx(expected, rel=1e-12)
    assert diversity(3 * x, 20, generator=_gen(13)).item() == pytest.approx(3 * expected, rel=1e-12)
    assert diversity(torch.ones(50, 5), 20).item() == 0.0
    with pytest.raises(ValueError, match="more samples than pairs"):
        diversity(x, 50)


def test_multimodality_matches_a_loop_over_the_same_draws() -> None:
    x = torch.randn(4, 12, 3, generator=_gen(14), dtype=torch.float64)
    draws = _gen(15)
    first, second = torch.randperm(12, generator=draws)[:5], torch.randperm(12, generator=draws)[:5]
    expected = np.mean([np.linalg.norm(x[c, i].numpy() - x[c, j].numpy())
                        for c in range(4) for i, j in zip(first, second)])
    assert multimodality(x, 5, generator=_gen(15)).item() == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="repeats per text"):
        multimodality(x, 12)


def test_bad_features_fail_with_a_clear_message() -> None:
    with pytest.raises(ValueError, match=r"features1: expected shape \[N, D\]"):
        frechet_distance(torch.randn(5), torch.randn(5, 2))
    with pytest.raises(ValueError, match="NaN"):
        frechet_distance(torch.full((4, 2), float("nan")), torch.randn(4, 2))
    with pytest.raises(ValueError, match="same shape"):
        r_precision(torch.randn(32, 3), torch.randn(32, 4), torch.arange(32)[None])
