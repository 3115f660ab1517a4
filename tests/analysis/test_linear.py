"""Values of the closed-form read-outs in mamihoi.analysis.linear (ridge R^2, cosine alignment, calibration)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mamihoi.analysis import (
    geometry_alignment, kfold_indices, linear_probe_r2, random_cosine_calibration, truncated_cosine,
)


def _data(n: int, d: int, k: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, d, generator=g, dtype=torch.float64), torch.randn(n, k, generator=g, dtype=torch.float64)


def test_folds_partition_the_samples():
    folds = kfold_indices(23, 5, seed=4)
    joined = torch.cat(folds)
    assert sorted(joined.tolist()) == list(range(23))
    assert {len(f) for f in folds} <= {4, 5}


def test_r2_is_one_for_an_exact_linear_target():
    hidden, _ = _data(200, 12, 1)
    weights = torch.randn(12, 5, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    target = hidden @ weights + 3.0
    result = linear_probe_r2(hidden, target, ridge=1e-12)
    assert abs(result.mean - 1.0) < 1e-6 and result.std < 1e-6


def test_r2_is_near_zero_for_independent_noise():
    hidden, target = _data(4000, 8, 4)
    assert abs(linear_probe_r2(hidden, target).mean) < 0.05


def test_r2_of_a_constant_prediction_is_not_positive():
    """SST is about the training-fold mean: a read-out of a feature with no signal cannot beat it."""
    hidden = torch.zeros(50, 3, dtype=torch.float64)
    _, target = _data(50, 1, 2, seed=5)
    assert linear_probe_r2(hidden, target).mean <= 0.0


def _numpy_r2(x: np.ndarray, y: np.ndarray, folds: list[np.ndarray], ridge: float,
              components: int | None) -> list[float]:
    """Slow reference: augmented least squares per fold, [Xc; sqrt(lam) I] W = [Yc; 0]; PCA by numpy SVD."""
    out = []
    for held in folds:
        train = np.setdiff1d(np.arange(len(x)), held)
        xt, yt, xv, yv = x[train], y[train], x[held], y[held]
        if components is not None:
            mu = yt.mean(0)
            basis = np.linalg.svd(yt - mu, full_matrices=False)[2][:components].T
            yt, yv = (yt - mu) @ basis, (yv - mu) @ basis
        mx, my = xt.mean(0), yt.mean(0)
        xc, yc = xt - mx, yt - my
        lam = ridge * (xc ** 2).sum() / x.shape[1]
        a = np.vstack([xc, math.sqrt(lam) * np.eye(x.shape[1])])
        b = np.vstack([yc, np.zeros((x.shape[1], y.shape[1] if components is None else components))])
        w = np.linalg.lstsq(a, b, rcond=None)[0]
        pred = (xv - mx) @ w + my
        out.append(1 - ((yv - pred) ** 2).sum() / ((yv - my) ** 2).sum())
    return out


@pytest.mark.parametrize("n, d, components", [(60, 7, None), (30, 50, None), (40, 9, 3)])
def test_r2_equals_a_numpy_least_squares_reference(n, d, components):
    hidden, noise = _data(n, d, 6, seed=2)
    target = hidden[:, :6] * 0.5 + noise  # partly predictable
    folds = [f.numpy() for f in kfold_indices(n, 4, seed=9)]
    expected = _numpy_r2(hidden.numpy(), target.numpy(), folds, 0.3, components)
    result = linear_probe_r2(hidden, target, folds=4, ridge=0.3, components=components, seed=9)
    assert result.mean == pytest.approx(np.mean(expected), abs=1e-9)
    assert result.std == pytest.approx(np.std(expected, ddof=1), abs=1e-9)


def test_alignment_is_one_for_a_linear_image_of_the_target():
    _, target = _data(120, 1, 6, seed=3)
    mixing = torch.randn(6, 32, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    hidden = target @ mixing + 5.0
    result = geometry_alignment(hidden, target, ridge=1e-10)
    assert result.fitted.mean > 1 - 1e-6
    assert abs(result.random.mean) < 0.5  # a random projection is not the mixing


def test_alignment_is_near_zero_for_independent_data_even_with_a_shared_offset():
    hidden, target = _data(600, 32, 16, seed=6)
    hidden = hidden + 4.0 * torch.linspace(-1, 1, 32, dtype=torch.float64)  # a dataset-wide common direction
    assert abs(geometry_alignment(hidden, target).fitted.mean) < 0.05
    # without centring the fitted intercept alone aligns every window with the shared direction
    assert geometry_alignment(hidden, target, center=False).fitted.mean > 0.9


def test_truncated_cosine_matches_a_direct_formula():
    hidden, target = _data(10, 8, 3, seed=7)
    a = hidden[:, :3].numpy()
    b = target.numpy()
    expected = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    result = truncated_cosine(hidden, target)
    assert result.mean == pytest.approx(expected.mean(), abs=1e-12)
    with pytest.raises(ValueError, match="more than the hidden"):
        truncated_cosine(target, hidden)


@pytest.mark.parametrize("dim", [64, 512])
def test_random_calibration_std_is_one_over_sqrt_dim(dim):
    result = random_cosine_calibration(dim, pairs=20_000)
    assert abs(result.std * math.sqrt(dim) - 1.0) < 0.1
    assert abs(result.mean) < 3 * result.std / math.sqrt(20_000) + 1e-3


def test_bad_shapes_name_the_argument():
    with pytest.raises(ValueError, match="target must be a \\[N=5, K\\]"):
        linear_probe_r2(torch.zeros(5, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="too few"):
        linear_probe_r2(torch.zeros(5, 2), torch.zeros(5, 2))
