"""Closed-form linear read-outs of pooled hidden states: ridge regression, held-out R^2 and cosine alignment.

Everything runs in float64 torch on the CPU or the tensors' device, without sklearn. Samples are rows (windows),
features are columns. Folds are a seeded permutation of the rows split into ``folds`` near-equal parts, so every
window is held out exactly once.

Ridge strength is relative: ``ridge`` times the mean eigenvalue of the centred training Gram matrix
(``trace(X^T X) / D``), so the same value means the same shrinkage whatever the scale of the features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Alignment", "Summary", "kfold_indices", "linear_probe_r2", "geometry_alignment", "layer_norm_rows",
           "random_cosine_calibration", "truncated_cosine"]


@dataclass(frozen=True)
class Summary:
    """Mean and standard deviation of a set of values (``count`` of them; std with Bessel's correction)."""

    mean: float
    std: float
    count: int

    @classmethod
    def of(cls, values: Tensor) -> Summary:
        values = values.detach().double().flatten()
        std = float(values.std()) if values.numel() > 1 else 0.0
        return cls(float(values.mean()), std, int(values.numel()))

    def __str__(self) -> str:
        return f"{self.mean:.3f} +- {self.std:.3f}"


def _check_pair(hidden: Tensor, target: Tensor, what: str) -> tuple[Tensor, Tensor]:
    if not isinstance(hidden, Tensor) or hidden.dim() != 2:
        raise ValueError(f"{what}: hidden must be a [N, D] tensor, got "
                         f"{tuple(hidden.shape) if isinstance(hidden, Tensor) else type(hidden).__name__}")
    if not isinstance(target, Tensor) or target.dim() != 2 or target.shape[0] != hidden.shape[0]:
        got = tuple(target.shape) if isinstance(target, Tensor) else type(target).__name__
        raise ValueError(f"{what}: target must be a [N={hidden.shape[0]}, K] tensor (one row per hidden row), "
                         f"got {got}")
    return hidden.detach().double(), target.detach().double().to(hidden.device)


def kfold_indices(count: int, folds: int, *, seed: int = 0) -> list[Tensor]:
    """``folds`` disjoint index tensors covering ``range(count)`` (a seeded permutation, near-equal sizes)."""
    if folds < 2:
        raise ValueError(f"folds must be >= 2 (one held-out fold and at least one to fit on), got {folds}")
    if count < 2 * folds:
        raise ValueError(f"{count} samples are too few for {folds} folds: give at least {2 * folds} windows "
                         "or fewer folds")
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed))
    return list(torch.tensor_split(order, folds))


def _strength(trace: float, dim: int, ridge: float) -> float:
    if ridge < 0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    scale = trace / max(dim, 1)
    return ridge * scale if scale > 0 else ridge


@dataclass(frozen=True)
class _Fold:
    """One fold's ridge read-out in kernel form: held-out predictions are ``smoother @ (out[train] - mean) + mean``
    with ``smoother = Kc[held, train] (Kc[train, train] + lam I)^-1`` (Kc: the Gram matrix centred on the training
    rows), exactly the ridge regression with an intercept fitted on the training rows."""

    train: Tensor
    held: Tensor
    smoother: Tensor

    def predict(self, outputs: Tensor) -> tuple[Tensor, Tensor]:
        """(held-out predictions [n_held, K], training mean [K]) of the read-out onto ``outputs`` [N, K]."""
        mean = outputs[self.train].mean(0)
        return self.smoother @ (outputs[self.train] - mean) + mean, mean


def _solve(system: Tensor, rhs: Tensor, lam: float) -> Tensor:
    """system^-1 rhs for a symmetric system (positive definite when lam > 0; least squares otherwise)."""
    return torch.linalg.solve(system, rhs) if lam > 0 else torch.linalg.lstsq(system, rhs).solution


def _folds(inputs: Tensor, folds: int, ridge: float, seed: int) -> list[_Fold]:
    """The ridge read-outs from ``inputs`` [N, D] of every fold: primal (a D x D system) when D is below the
    training size, else kernel form from one N x N Gram matrix (memory O(N^2))."""
    count, dim = inputs.shape
    gram = inputs @ inputs.T if dim >= count - count // folds else None
    out = []
    for held in kfold_indices(count, folds, seed=seed):
        held = held.to(inputs.device)
        keep = torch.ones(count, dtype=torch.bool, device=inputs.device)
        keep[held] = False
        train = keep.nonzero().squeeze(1)
        if gram is None:
            mean = inputs[train].mean(0)
            centred, centred_v = inputs[train] - mean, inputs[held] - mean
            lam = _strength(float((centred * centred).sum()), dim, ridge)
            system = centred.T @ centred + lam * torch.eye(dim, dtype=inputs.dtype, device=inputs.device)
            smoother = centred_v @ _solve(system, centred.T, lam)
        else:
            k_tt, k_vt = gram[train][:, train], gram[held][:, train]
            row_t, row_v, total = k_tt.mean(1), k_vt.mean(1), k_tt.mean()
            centred_tt = k_tt - row_t[:, None] - row_t[None, :] + total
            centred_vt = k_vt - row_v[:, None] - row_t[None, :] + total
            lam = _strength(float(centred_tt.diagonal().sum()), dim, ridge)
            system = centred_tt + lam * torch.eye(train.numel(), dtype=inputs.dtype, device=inputs.device)
            smoother = _solve(system, centred_vt.T, lam).T  # the system is symmetric
        out.append(_Fold(train, held, smoother))
    return out


def _pca_basis(y_train: Tensor, components: int | None) -> Tensor | None:
    """[K, k] top principal directions of the centred training targets (None: keep the targets as they are)."""
    if components is None:
        return None
    if components < 1:
        raise ValueError(f"components must be >= 1 or None, got {components}")
    centred = y_train - y_train.mean(0)
    _, _, vh = torch.linalg.svd(centred, full_matrices=False)
    return vh[: min(components, vh.shape[0])].T


def _r2(folds: list[_Fold], target: Tensor, components: int | None) -> Summary:
    scores = []
    for fold in folds:
        predicted, mean = fold.predict(target)
        actual = target[fold.held]
        basis = _pca_basis(target[fold.train], components)
        if basis is not None:  # the projection is linear, so project the full prediction
            predicted, actual, mean = (predicted - mean) @ basis, (actual - mean) @ basis, mean.new_zeros(())
        sst = ((actual - mean) ** 2).sum()
        sse = ((actual - predicted) ** 2).sum()
        scores.append(1.0 - sse / sst if sst > 0 else torch.zeros((), dtype=target.dtype, device=target.device))
    return Summary.of(torch.stack(scores))


def linear_probe_r2(hidden: Tensor, target: Tensor, *, folds: int = 5, ridge: float = 1e-2,
                    components: int | None = None, seed: int = 0) -> Summary:
    """Held-out R^2 of a ridge read-out hidden -> target, mean +- std over ``folds`` folds.

    Per fold: fit on the other folds (``ridge`` relative, see the module docstring); when ``components`` is given,
    the targets are first reduced to their top ``components`` principal directions fitted on the training fold.
    ``R^2 = 1 - SSE / SST`` pooled over target dimensions, with SST about the TRAINING-fold target mean (so a
    read-out no better than predicting that mean scores 0 or below). Solved in kernel form (one N x N Gram).

    Args:
        hidden: [N, D] pooled hidden states (one row per window).
        target: [N, K] what the hidden states should carry (flattened BPS offsets, text embeddings...).
    """
    x, y = _check_pair(hidden, target, "linear_probe_r2")
    return _r2(_folds(x, folds, ridge, seed), y, components)


def layer_norm_rows(rows: Tensor, eps: float = 1e-5) -> Tensor:
    """Layer Normalization without affine parameters over the last dimension: ``(v - mean) / sqrt(var + eps)``."""
    return torch.nn.functional.layer_norm(rows, rows.shape[-1:], eps=eps)


def _row_cosine(a: Tensor, b: Tensor) -> Tensor:
    return torch.nn.functional.cosine_similarity(layer_norm_rows(a), layer_norm_rows(b), dim=-1, eps=1e-12)


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`geometry_alignment`: ``fitted`` (the probe), ``random`` (a seeded random projection,
    the control), both over held-out windows."""

    fitted: Summary
    random: Summary


def geometry_alignment(hidden: Tensor, target: Tensor, *, folds: int = 5, ridge: float = 1e-2,
                       center: bool = True, seed: int = 0) -> Alignment:
    """The paper's layer-wise cosine alignment (App. E.1) of hidden states with a condition, per held-out window.

    App. E.1: "project all compared representations to matched dimensions and apply independent Layer
    Normalization ... before computing cosine similarity". The paper does not say how it projects; our reading
    is a projection FITTED on the training folds (ridge regression target -> hidden space, ``ridge`` relative),
    then on every held-out window ``cosine(LN(hidden), LN(projected target))``. As a control the same cosine with
    a fixed random Gaussian projection (``seed``) instead of the fitted one, which carries no learnt alignment.

    ``center`` (default) subtracts the training-fold mean of the hidden states from both the hidden states and
    the projection (and the target mean before the random projection): pooled hidden states share a large
    dataset-wide component, and without centring the fitted intercept alone gives a high cosine whatever the
    hidden states know about the condition.

    Args:
        hidden: [N, D] pooled hidden states.
        target: [N, K] condition per window (flattened BPS, text embedding).
    Returns:
        :class:`Alignment` of the N held-out cosines (each window is held out once).
    """
    x, y = _check_pair(hidden, target, "geometry_alignment")
    return _alignment(_folds(y, folds, ridge, seed), _random_projection(y, x.shape[1], seed), x, center)


def _random_projection(target: Tensor, dim: int, seed: int) -> Tensor:
    """target [N, K] times a fixed seeded Gaussian [K, dim] / sqrt(K)."""
    generator = torch.Generator().manual_seed(seed)
    projection = torch.randn(target.shape[1], dim, generator=generator, dtype=target.dtype) / math.sqrt(target.shape[1])
    return target @ projection.to(target.device)


def _alignment(folds: list[_Fold], projected: Tensor, hidden: Tensor, center: bool) -> Alignment:
    """Held-out cosines from the target's read-outs ``folds`` (target -> hidden) and its random image ``projected``."""
    fitted = torch.empty(hidden.shape[0], dtype=hidden.dtype, device=hidden.device)
    random = torch.empty_like(fitted)
    for fold in folds:
        predicted, hidden_mean = fold.predict(hidden)
        offset = hidden_mean if center else torch.zeros_like(hidden_mean)
        actual = hidden[fold.held] - offset
        fitted[fold.held] = _row_cosine(actual, predicted - offset)
        random_image = projected[fold.held] - (projected[fold.train].mean(0) if center else 0.0)
        random[fold.held] = _row_cosine(actual, random_image)
    return Alignment(Summary.of(fitted), Summary.of(random))


def truncated_cosine(hidden: Tensor, target: Tensor, *, layer_norm: bool = False) -> Summary:
    """The released probe's cosine (DON738110198/MaMi-HOI train/trainer_chois.py, the feature-correlation probe in
    its sampling loop): ``cosine(hidden[:, :K], target)`` per window, the hidden state truncated to the target's
    K dims, no projection (``layer_norm`` adds the paper's LN). Requires K <= D."""
    x, y = _check_pair(hidden, target, "truncated_cosine")
    if y.shape[1] > x.shape[1]:
        raise ValueError(f"truncated_cosine: the target has {y.shape[1]} dims, more than the hidden states' "
                         f"{x.shape[1]}; use geometry_alignment (a fitted projection) instead")
    a = x[:, : y.shape[1]]
    if layer_norm:
        return Summary.of(_row_cosine(a, y))
    return Summary.of(torch.nn.functional.cosine_similarity(a, y, dim=-1, eps=1e-12))


def random_cosine_calibration(dim: int, *, pairs: int = 10_000, seed: int = 0) -> Summary:
    """Cosine of ``pairs`` pairs of uniformly random unit vectors in ``dim`` dims (the paper's calibration).

    Analytically the mean is 0 and the std is 1 / sqrt(dim) (0.0442 for D = 512; the paper measured 0.04407).
    """
    if dim < 2 or pairs < 2:
        raise ValueError(f"random_cosine_calibration needs dim >= 2 and pairs >= 2, got dim={dim}, pairs={pairs}")
    generator = torch.Generator().manual_seed(seed)
    a, b = torch.randn(2, pairs, dim, generator=generator, dtype=torch.float64)
    return Summary.of(torch.nn.functional.cosine_similarity(a, b, dim=-1))
