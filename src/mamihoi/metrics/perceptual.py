"""Perceptual metrics as torchmetrics classes (paper App. B.3): FID, R-precision, MM-Dist, Diversity, MultiModality.

They take evaluator co-embeddings (``[B, D]`` per batch, :class:`mamihoi.models.evaluator.TextMotionEvaluator`),
keep them as ``dist_reduce_fx="cat"`` list states (so under DDP ``compute`` sees every process's features,
gathered rank after rank) and evaluate the functions of :mod:`mamihoi.metrics.functional.perceptual` in float64.
Random draws (R-precision pools, diversity pairs) use a generator seeded with ``seed`` at every ``compute``, so a
result depends only on the features and their gathered order. :class:`TextMotionMetrics` bundles the table
columns (``R_prec_top1..3``, ``FID``, ``MM_Dist``, ``Diversity``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import rank_zero_warn
from torchmetrics.utilities.data import dim_zero_cat

from mamihoi.metrics.functional.perceptual import (
    DIVERSITY_TIMES, MULTIMODALITY_TIMES, R_PRECISION_POOL_SIZE, Direction, diversity, frechet_distance,
    matching_distance, multimodality, r_precision, r_precision_pools,
)

__all__ = ["FeatureMetric", "FrechetDistance", "RPrecision", "MatchingDistance", "Diversity", "MultiModality",
           "TextMotionMetrics"]


def _check_top_k(top_k: int, pool_size: int) -> None:
    if not 1 <= top_k <= pool_size:
        raise ValueError(f"top_k: expected 1..pool_size ({pool_size}), got {top_k}")


def _check_times(times: int) -> None:
    if times < 1:
        raise ValueError(f"times: expected a positive number of pairs, got {times}")


def _seeded(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _r_precision_value(text: Tensor, motion: Tensor, top_k: int, pool_size: int, direction: Direction,
                       shuffle: bool, seed: int) -> Tensor:
    """``[top_k]`` R-precision over pools drawn from a generator seeded ``seed`` (or consecutive blocks)."""
    pools = r_precision_pools(text.shape[0], pool_size, generator=_seeded(seed), shuffle=shuffle)
    return r_precision(text, motion, pools, top_k, direction)


def _diversity_value(motion: Tensor, times: int, seed: int, owner: str) -> Tensor:
    """Diversity of ``times`` seeded pairs; with ``N <= times`` features a warning and ``N - 1`` pairs."""
    if motion.shape[0] <= times:
        rank_zero_warn(f"{owner}: {motion.shape[0]} samples for times={times} pairs; "
                       f"using {motion.shape[0] - 1} pairs")
        times = motion.shape[0] - 1
    return diversity(motion, times, generator=_seeded(seed))


class FeatureMetric(Metric):
    """Base: named ``[B, D]`` feature states concatenated over batches and processes."""

    full_state_update: ClassVar[bool] = False
    is_differentiable: ClassVar[bool] = False
    feature_states: ClassVar[tuple[str, ...]] = ()

    def __init__(self, *, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.seed = int(seed)
        for name in self.feature_states:
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def _append(self, **features: Tensor) -> None:
        sizes = set()
        for name, value in features.items():
            if not isinstance(value, Tensor) or not value.is_floating_point() or value.dim() != 2:
                got = list(value.shape) if isinstance(value, Tensor) else type(value).__name__
                raise ValueError(f"{type(self).__name__}.update: {name} must be a float [B, D] tensor, got {got}")
            sizes.add(tuple(value.shape))
        if len(sizes) > 1:
            raise ValueError(f"{type(self).__name__}.update: shapes differ: "
                             + ", ".join(f"{k} {list(v.shape)}" for k, v in features.items()))
        for name, value in features.items():
            getattr(self, name).append(value.detach().to(torch.float64))

    def _gathered(self, name: str) -> Tensor:
        state = getattr(self, name)
        if isinstance(state, list) and not state:
            raise RuntimeError(f"{type(self).__name__}.compute: no features; call update() first")
        return dim_zero_cat(state)

    def _generator(self) -> torch.Generator:
        return _seeded(self.seed)


class FrechetDistance(FeatureMetric):
    """FID between generated and ground-truth motion features (``update(prediction, target)``, both ``[B, D]``)."""

    higher_is_better: ClassVar[bool] = False
    feature_states = ("prediction", "target")

    def update(self, prediction: Tensor, target: Tensor) -> None:
        self._append(prediction=prediction, target=target)

    def compute(self) -> Tensor:
        return frechet_distance(self._gathered("prediction"), self._gathered("target"))


class RPrecision(FeatureMetric):
    """Top-1..``top_k`` R-precision over pools of ``pool_size`` (1 matched + ``pool_size - 1`` mismatched).

    ``update(text, motion)`` with matched rows; ``compute()`` returns ``[top_k]``. Pools are drawn by a seeded
    permutation of all gathered items (``shuffle_pools=False``: consecutive blocks in gathered order, as the
    reference's loader); the remainder of ``N // pool_size`` pools is left out. See
    :func:`~mamihoi.metrics.functional.perceptual.r_precision` for ``direction``.
    """

    higher_is_better: ClassVar[bool] = True
    feature_states = ("text", "motion")

    def __init__(self, top_k: int = 3, pool_size: int = R_PRECISION_POOL_SIZE, *,
                 direction: Direction = "text_to_motion", shuffle_pools: bool = True, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_top_k(top_k, pool_size)
        self.top_k, self.pool_size, self.direction, self.shuffle_pools = top_k, pool_size, direction, shuffle_pools

    def update(self, text: Tensor, motion: Tensor) -> None:
        self._append(text=text, motion=motion)

    def compute(self) -> Tensor:
        return _r_precision_value(self._gathered("text"), self._gathered("motion"), self.top_k, self.pool_size,
                                  self.direction, self.shuffle_pools, self.seed)


class MatchingDistance(FeatureMetric):
    """MM-Dist: mean distance between matched text and motion features (``update(text, motion)``)."""

    higher_is_better: ClassVar[bool] = False
    feature_states = ("text", "motion")

    def update(self, text: Tensor, motion: Tensor) -> None:
        self._append(text=text, motion=motion)

    def compute(self) -> Tensor:
        return matching_distance(self._gathered("text"), self._gathered("motion"))


class Diversity(FeatureMetric):
    """Mean distance of ``times`` random pairs of motion features (``update(motion)``); closer to the ground
    truth's value is better, so ``higher_is_better`` is None.

    With fewer than ``times + 1`` features, ``compute`` warns and uses ``N - 1`` pairs (the reference asserts).
    """

    higher_is_better: ClassVar[bool | None] = None
    feature_states = ("motion",)

    def __init__(self, times: int = DIVERSITY_TIMES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_times(times)
        self.times = int(times)

    def update(self, motion: Tensor) -> None:
        self._append(motion=motion)

    def compute(self) -> Tensor:
        return _diversity_value(self._gathered("motion"), self.times, self.seed, "Diversity")


class MultiModality(FeatureMetric):
    """Mean distance between ``times`` pairs of motions generated for the same text.

    ``update(motion, text_id)``: ``motion [B, D]`` and ``text_id [B]`` (integers naming the text each motion was
    generated for). ``compute`` keeps the texts with at least ``times + 1`` motions, takes the first R of each
    (R = the smallest such count, in gathered order) and applies
    :func:`~mamihoi.metrics.functional.perceptual.multimodality`. Higher is more varied (``higher_is_better``
    True, as the text-to-motion tables mark it).
    """

    higher_is_better: ClassVar[bool] = True
    feature_states = ("motion",)

    def __init__(self, times: int = MULTIMODALITY_TIMES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.times = int(times)
        self.add_state("text_id", default=[], dist_reduce_fx="cat")

    def update(self, motion: Tensor, text_id: Tensor) -> None:
        if not isinstance(text_id, Tensor) or text_id.is_floating_point() or text_id.shape != motion.shape[:1]:
            raise ValueError(f"MultiModality.update: text_id must be an integer [B] tensor matching motion "
                             f"{list(motion.shape)}, got {getattr(text_id, 'shape', type(text_id).__name__)}")
        self._append(motion=motion)
        self.text_id.append(text_id.detach().long())

    def compute(self) -> Tensor:
        motion, ids = self._gathered("motion"), self._gathered("text_id")
        order = torch.sort(ids, stable=True).indices  # group by text, gathered order inside a group
        _, counts = torch.unique_consecutive(ids[order], return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        keep = counts > self.times
        if not keep.any():
            raise ValueError(f"MultiModality: no text has more than times={self.times} generated motions "
                             f"(largest count {int(counts.max())})")
        repeats = int(counts[keep].min())
        rows = starts[keep][:, None] + torch.arange(repeats, device=starts.device)  # [C, R]
        return multimodality(motion[order][rows], self.times, generator=self._generator())


class TextMotionMetrics(FeatureMetric):
    """The perceptual table columns from one ``update(text, prediction, target)`` per batch.

    ``text``, ``prediction`` and ``target`` are matched ``[B, D]`` evaluator features of the texts, the generated
    and the ground-truth motions. ``compute()`` returns ``{prefix + key: value}`` with keys ``R_prec_top1..top_k``
    (generated motion against its text, pools of ``pool_size``), ``FID`` (generated vs ground truth), ``MM_Dist``
    and ``Diversity`` (of the generated motions), plus ``GT_R_prec_top{k}`` and ``GT_Diversity`` for reference:
    the values of :class:`RPrecision`, :class:`FrechetDistance`, :class:`MatchingDistance` and :class:`Diversity`
    with the same ``seed``. The three feature sets are this metric's own states, so ``forward`` (the batch's
    value, accumulating) and DDP gathering work as for any torchmetrics metric.
    """

    higher_is_better: ClassVar[bool | None] = None
    higher_is_better_by_key: ClassVar[dict[str, bool | None]] = {
        "FID": False, "MM_Dist": False, "Diversity": None, "GT_Diversity": None,
        **{f"{p}R_prec_top{k}": True for p in ("", "GT_") for k in (1, 2, 3)},
    }
    feature_states = ("text", "prediction", "target")

    def __init__(self, top_k: int = 3, pool_size: int = R_PRECISION_POOL_SIZE, *,
                 diversity_times: int = DIVERSITY_TIMES, seed: int = 0, direction: Direction = "text_to_motion",
                 prefix: str = "", **kwargs: Any) -> None:
        super().__init__(seed=seed, **kwargs)
        _check_top_k(top_k, pool_size)
        _check_times(diversity_times)
        self.top_k, self.pool_size, self.direction = top_k, pool_size, direction
        self.diversity_times, self.prefix = int(diversity_times), prefix

    def update(self, text: Tensor, prediction: Tensor, target: Tensor) -> None:
        self._append(text=text, prediction=prediction, target=target)

    def compute(self) -> dict[str, Tensor]:
        text, prediction, target = (self._gathered(name) for name in self.feature_states)
        out: dict[str, Tensor] = {}
        for prefix, motion in (("", prediction), ("GT_", target)):
            try:
                precision = _r_precision_value(text, motion, self.top_k, self.pool_size, self.direction, True,
                                               self.seed)
            except ValueError as error:  # fewer items than one pool
                rank_zero_warn(f"TextMotionMetrics: {prefix}R_prec left out: {error}")
                continue
            for k, value in enumerate(precision, start=1):
                out[f"{prefix}R_prec_top{k}"] = value
        out["FID"] = frechet_distance(prediction, target)
        out["MM_Dist"] = matching_distance(text, prediction)
        out["Diversity"] = _diversity_value(prediction, self.diversity_times, self.seed, "TextMotionMetrics")
        out["GT_Diversity"] = _diversity_value(target, self.diversity_times, self.seed, "TextMotionMetrics")
        return {self.prefix + key: value for key, value in out.items()}
