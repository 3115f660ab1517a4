"""The perceptual metric classes as shared-harness cases (tests/metrics/harness.py), with slow references.

The references re-derive lijiaman/chois_release ``t2m_eval/utils/metrics.py`` in NumPy / SciPy loops, sharing no
code with :mod:`mamihoi.metrics.functional.perceptual`: ``calculate_frechet_distance`` (``np.cov`` and
``scipy.linalg.sqrtm`` of ``S1 S2``), ``calculate_R_precision`` / ``calculate_top_k`` (an ``np.argsort`` of the
distances of each query inside its pool of 32), ``calculate_matching_score``, ``calculate_diversity`` and
``calculate_multimodality`` (mean distance of randomly drawn pairs). Where the metric draws at random (shuffled
pools, pairs), the reference redraws the same documented seeded ``torch.randperm`` and computes the rest itself;
the metrics' grouping of MultiModality (texts with more than ``times`` motions, the first R of each in arrival
order) is rebuilt with Python dictionaries.

Features: 96 matched ``[text, prediction, target]`` rows of 6-d co-embeddings (the motions are noisy copies of
their text; the prediction noisier and shifted) and a text id per row (8 texts x 12 motions, arrival order
shuffled), so every value is informative: R-precision between chance and 1, FID > 0.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import scipy.linalg
import torch

from mamihoi.metrics.functional import perceptual as P
from mamihoi.metrics.perceptual import (
    Diversity, FrechetDistance, MatchingDistance, MultiModality, RPrecision, TextMotionMetrics,
)
from tests.metrics import harness
from tests.metrics.harness import MetricCase

N, D, TEXTS = 96, 6, 8
CHUNKS = (list(range(50, N)), list(range(1, 50, 2)), list(range(0, 50, 2)))  # uneven, out of order
FORWARD_FIRST = tuple(range(0, N, 2))  # the first forward's rows: enough for one R-precision pool
DDP_ROWS = ([r for r in range(N) if r % 3 != 2], [r for r in range(N) if r % 3 == 2])  # 64 and 32, interleaved
DIVERSITY_TIMES, MULTIMODALITY_TIMES = 40, 5


def make_features(seed: int = 0) -> dict[str, torch.Tensor]:
    """``text``, ``prediction``, ``target`` ``[N, D]`` float64 and ``text_id`` ``[N]`` long."""
    g = torch.Generator().manual_seed(seed)
    text = torch.randn(N, D, generator=g, dtype=torch.float64)
    target = text + 0.8 * torch.randn(N, D, generator=g, dtype=torch.float64)
    prediction = text + 1.5 * torch.randn(N, D, generator=g, dtype=torch.float64) + 0.3
    text_id = torch.arange(TEXTS).repeat_interleave(N // TEXTS)[torch.randperm(N, generator=g)]
    return {"text": text, "prediction": prediction, "target": target, "text_id": text_id}


def _np(x: torch.Tensor) -> np.ndarray:
    return x.double().numpy()


def _draws(n: int, times: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The metrics' documented draw: two ``torch.randperm(n)`` of one generator seeded ``seed``, first ``times``."""
    g = torch.Generator().manual_seed(seed)
    return torch.randperm(n, generator=g)[:times].numpy(), torch.randperm(n, generator=g)[:times].numpy()


def slow_fid(prediction, target, _objects=None) -> dict[str, float]:
    x, y = _np(prediction), _np(target)
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    diff = x.mean(0) - y.mean(0)
    covmean = scipy.linalg.sqrtm(s1 @ s2).real
    return {"value": float(diff @ diff + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))}


def slow_r_precision(text, motion, _objects=None, *, top_k=3, seed=0, shuffle=True,
                     direction="text_to_motion", key="value") -> dict[str, float]:
    queries, candidates = (_np(text), _np(motion)) if direction == "text_to_motion" else (_np(motion), _np(text))
    n = len(queries)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).numpy() if shuffle else np.arange(n)
    hits, count = np.zeros(top_k), 0
    for p in range(n // 32):
        pool = order[32 * p: 32 * (p + 1)]
        for i, q in enumerate(pool):
            dists = [np.linalg.norm(queries[q] - candidates[c]) for c in pool]
            position = list(np.argsort(dists, kind="stable")).index(i)
            hits += [position <= k for k in range(top_k)]
            count += 1
    return {f"{key}[{k}]": hits[k] / count for k in range(top_k)}


def slow_matching(text, motion, _objects=None) -> dict[str, float]:
    t, m = _np(text), _np(motion)
    return {"value": float(np.mean([np.linalg.norm(t[i] - m[i]) for i in range(len(t))]))}


def slow_diversity(motion, _objects=None, *, times=DIVERSITY_TIMES, seed=0) -> dict[str, float]:
    x = _np(motion)
    times = min(times, len(x) - 1)
    first, second = _draws(len(x), times, seed)
    return {"value": float(np.mean([np.linalg.norm(x[i] - x[j]) for i, j in zip(first, second)]))}


def slow_multimodality(motion, text_id, _objects=None, *, times=MULTIMODALITY_TIMES, seed=0) -> dict[str, float]:
    x, groups = _np(motion), {}
    for row, text in enumerate(text_id.tolist()):
        groups.setdefault(text, []).append(row)
    kept = [rows for _, rows in sorted(groups.items()) if len(rows) > times]
    repeats = min(len(rows) for rows in kept)
    first, second = _draws(repeats, times, seed)
    return {"value": float(np.mean([np.linalg.norm(x[rows[i]] - x[rows[j]])
                                    for rows in kept for i, j in zip(first, second)]))}


def slow_text_motion(text, prediction, target, _objects=None, *, seed=0, prefix="") -> dict[str, float]:
    out = {}
    for name, motion in (("", prediction), ("GT_", target)):
        precision = slow_r_precision(text, motion, seed=seed)
        out.update({f"{name}R_prec_top{k + 1}": precision[f"value[{k}]"] for k in range(3)})
    out.update({"FID": slow_fid(prediction, target)["value"], "MM_Dist": slow_matching(text, prediction)["value"],
                "Diversity": slow_diversity(prediction, seed=seed)["value"],
                "GT_Diversity": slow_diversity(target, seed=seed)["value"]})
    return {prefix + k: v for k, v in out.items()}


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _r_precision_functional(text, motion, _objects=None, *, top_k=3, seed=0, shuffle=True,
                            direction="text_to_motion") -> dict[str, float]:
    pools = P.r_precision_pools(text.shape[0], generator=_gen(seed), shuffle=shuffle)
    return harness.values_of(P.r_precision(text, motion, pools, top_k, direction))


def _diversity_functional(motion, _objects=None, *, seed=0) -> dict[str, float]:
    return harness.values_of(P.diversity(motion, min(DIVERSITY_TIMES, motion.shape[0] - 1), generator=_gen(seed)))


def _multimodality_functional(motion, text_id, _objects=None, *, seed=0) -> dict[str, float]:
    groups = [torch.nonzero(text_id == t).flatten() for t in torch.unique(text_id)]  # rows in arrival order
    kept = [rows for rows in groups if len(rows) > MULTIMODALITY_TIMES]
    repeats = min(len(rows) for rows in kept)
    grouped = motion[torch.stack([rows[:repeats] for rows in kept])]
    return harness.values_of(P.multimodality(grouped, MULTIMODALITY_TIMES, generator=_gen(seed)))


def _text_motion_functional(text, prediction, target, _objects=None, *, seed=0, prefix="") -> dict[str, float]:
    out = {}
    for name, motion in (("", prediction), ("GT_", target)):
        precision = _r_precision_functional(text, motion, seed=seed)
        out.update({f"{name}R_prec_top{k + 1}": precision[f"value[{k}]"] for k in range(3)})
    out.update({"FID": float(P.frechet_distance(prediction, target)),
                "MM_Dist": float(P.matching_distance(text, prediction)),
                "Diversity": _diversity_functional(prediction, seed=seed)["value"],
                "GT_Diversity": _diversity_functional(target, seed=seed)["value"]})
    return {prefix + k: v for k, v in out.items()}


def _case(case_id, build, functional, reference, **kwargs) -> MetricCase:
    return MetricCase(case_id, lambda _objects: build(), functional, reference, result_dtype=torch.float64,
                      **kwargs)


#: each case's ``update`` arguments, by name in :func:`make_features`
ARGUMENTS: dict[str, tuple[str, ...]] = {
    "fid": ("prediction", "target"), "r-precision": ("text", "prediction"),
    "r-precision-blocks-motion-to-text": ("text", "prediction"), "matching-distance": ("text", "prediction"),
    "diversity": ("prediction",), "multimodality": ("prediction", "text_id"),
    "text-motion": ("text", "prediction", "target"),
}
CASES = [
    _case("fid", FrechetDistance, lambda p, t, _o: harness.values_of(P.frechet_distance(p, t)), slow_fid),
    _case("r-precision", lambda: RPrecision(seed=5), partial(_r_precision_functional, seed=5),
          partial(slow_r_precision, seed=5), ordered=True),
    # consecutive blocks (the reference loader's pools) and the wording of paper App. B.3: motions rank texts
    _case("r-precision-blocks-motion-to-text",
          lambda: RPrecision(top_k=2, shuffle_pools=False, direction="motion_to_text"),
          partial(_r_precision_functional, top_k=2, shuffle=False, direction="motion_to_text"),
          partial(slow_r_precision, top_k=2, shuffle=False, direction="motion_to_text"), ordered=True),
    _case("matching-distance", MatchingDistance,
          lambda t, m, _o: harness.values_of(P.matching_distance(t, m)), slow_matching),
    _case("diversity", lambda: Diversity(DIVERSITY_TIMES, seed=2), partial(_diversity_functional, seed=2),
          partial(slow_diversity, seed=2), ordered=True),
    _case("multimodality", lambda: MultiModality(MULTIMODALITY_TIMES, seed=3),
          partial(_multimodality_functional, seed=3), partial(slow_multimodality, seed=3), ordered=True),
    _case("text-motion", lambda: TextMotionMetrics(diversity_times=DIVERSITY_TIMES, seed=4, prefix="test/"),
          partial(_text_motion_functional, seed=4, prefix="test/"),
          partial(slow_text_motion, seed=4, prefix="test/"), ordered=True),
]


def inputs(case: MetricCase, features: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    """The ``update`` arguments of ``case`` from :func:`make_features`."""
    return tuple(features[name] for name in ARGUMENTS[case.id])


def ddp_values(features: dict[str, torch.Tensor], rows) -> dict[str, dict[str, float]]:
    """:func:`harness.ddp_values` of every case on ``rows`` of its own arguments."""
    return {k: v for case in CASES for k, v in harness.ddp_values([case], inputs(case, features), None, rows).items()}
