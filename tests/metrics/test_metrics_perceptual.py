"""The perceptual metric classes through the shared harness (tests/metrics/harness.py): each equals its slow
NumPy / SciPy reference and its functional form, is independent of batch splits, casts, resets and forwards like
the motion metrics; the 2-process DDP check runs them in the one spawn of test_metric_classes.py.

Cases and references: tests/metrics/perceptual_cases.py (lijiaman/chois_release ``t2m_eval/utils/metrics.py``
re-derived). Padding does not apply: features ``[B, D]`` have no frame axis.
"""

from __future__ import annotations

import pytest
import torch

from mamihoi.metrics.perceptual import FrechetDistance, MultiModality, RPrecision
from tests.metrics import harness, perceptual_cases
from tests.metrics.harness import MetricCase
from tests.metrics.perceptual_cases import CASES, CHUNKS, FORWARD_FIRST, inputs, make_features


@pytest.fixture(scope="module")
def features() -> dict[str, torch.Tensor]:
    return make_features()


@pytest.mark.parametrize("case", CASES, ids=str)
def test_matches_reference_and_functional(case: MetricCase, features) -> None:
    harness.check_reference(case, inputs(case, features), None)


def test_the_values_are_informative(features) -> None:
    """Neither chance nor perfect, so the checks above would see a wrong rank, pool or pair."""
    by = {case.id: harness.computed(case, None, [inputs(case, features)]) for case in CASES}
    table = by["text-motion"]
    assert list(table) == [f"test/{k}" for k in ("R_prec_top1", "R_prec_top2", "R_prec_top3", "GT_R_prec_top1",
                                                 "GT_R_prec_top2", "GT_R_prec_top3", "FID", "MM_Dist",
                                                 "Diversity", "GT_Diversity")]
    assert 1 / 32 < table["test/R_prec_top1"] < table["test/R_prec_top3"] < 1
    assert table["test/GT_R_prec_top3"] > table["test/R_prec_top3"]  # the target is closer to its text
    assert table["test/FID"] > 0.1 and by["fid"]["value"] == table["test/FID"]
    assert by["r-precision"] != by["r-precision-blocks-motion-to-text"]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_batch_split(case: MetricCase, features) -> None:
    harness.check_batch_split(case, inputs(case, features), None, CHUNKS)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_dtypes(case: MetricCase, features) -> None:
    harness.check_dtypes(case, inputs(case, features), None)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_reset(case: MetricCase, features) -> None:
    harness.check_reset(case, inputs(case, features), None)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_forward(case: MetricCase, features) -> None:
    harness.check_forward(case, inputs(case, features), None, first=FORWARD_FIRST)


def test_ordered_cases_really_depend_on_the_order(features) -> None:
    """The seeded draws index the gathered rows: reversing them changes the value, so ``ordered`` is needed."""
    for case in (c for c in CASES if c.ordered and c.id != "r-precision-blocks-motion-to-text"):
        args = inputs(case, features)
        reverse = list(range(perceptual_cases.N))[::-1]
        assert harness.computed(case, None, [args]) != harness.computed(case, None, [harness.rows_of(args, reverse)])


def test_multimodality_without_enough_motions_per_text_says_so(features) -> None:
    metric = MultiModality(times=12)
    metric.update(features["prediction"], features["text_id"])
    with pytest.raises(ValueError, match="no text has more than times=12"):
        metric.compute()
    with pytest.raises(ValueError, match="text_id must be an integer"):
        metric.update(features["prediction"], features["text_id"].double())


def test_bad_update_names_the_argument() -> None:
    with pytest.raises(ValueError, match=r"prediction must be a float \[B, D\] tensor"):
        FrechetDistance().update(torch.randn(4), torch.randn(4, 2))
    with pytest.raises(ValueError, match="shapes differ"):
        RPrecision().update(torch.randn(4, 2), torch.randn(5, 2))
