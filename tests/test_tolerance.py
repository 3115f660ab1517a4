"""tests/_tolerance.py: the policy's numbers, the bound on sums in other orders, what it refuses."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from tests._tolerance import assert_rounding_close, eps, fan_in, tolerances

F32, F64 = torch.finfo(torch.float32).eps, torch.finfo(torch.float64).eps


def test_tolerances_are_n_eps_of_the_lower_precision() -> None:
    assert tolerances(torch.float32, n=10) == {"rtol": 10 * F32, "atol": 10 * F32}
    assert tolerances(torch.float64, torch.float32, n=3, scale=2.0) == {"rtol": 3 * F32, "atol": 6 * F32}
    assert eps(torch.float64) == F64 and eps(torch.bfloat16, torch.float32) == 2.0**-7
    with pytest.raises(ValueError, match="n"):
        tolerances(torch.float32, n=0)
    with pytest.raises(ValueError, match="scale"):
        tolerances(torch.float32, n=1, scale=float("nan"))


def test_a_sum_in_another_order_is_within_n_eps_and_a_wrong_sum_is_not() -> None:
    """Sequential float32 sums of 1000 terms against torch's blocked sum and the float64 sum: within the bound.
    One term left out, a change far below the terms' size, is caught."""
    g = torch.Generator().manual_seed(0)
    terms = torch.rand(64, 1000, generator=g) + 1.0  # same-sign terms: sum|x| is the sum itself
    sequential = torch.zeros(64)
    for column in terms.T:  # one rounding per addition, in order
        sequential = sequential + column
    n = terms.shape[1]
    assert not torch.equal(sequential, terms.sum(1))  # the orders really round differently
    assert_rounding_close(sequential, terms.sum(1), n=n)
    assert_rounding_close(sequential.double(), terms.double().sum(1), n=n, dtype=torch.float32)
    with pytest.raises(AssertionError):
        assert_rounding_close(sequential - terms[:, 0], terms.sum(1), n=n)


def test_the_default_scale_is_the_largest_magnitude_of_both_sides() -> None:
    """A cancelled element (exactly 0 on one side, rounding noise on the other) passes when the tensor's other
    values are large; alone, with nothing of that size beside it, it fails."""
    expected = torch.tensor([0.0, 100.0])
    actual = torch.tensor([50 * F32, 100.0])  # 0.5 eps of the large value: below n eps * 100
    assert_rounding_close(actual, expected, n=1)
    with pytest.raises(AssertionError):
        assert_rounding_close(actual[:1], expected[:1], n=1)


def test_fan_in_adds_up_the_reduction_lengths() -> None:
    model = nn.Sequential(nn.Linear(5, 3), nn.LayerNorm(3), nn.Conv1d(3, 6, 4, groups=3),
                          nn.MultiheadAttention(8, 2), nn.GroupNorm(2, 6))
    assert fan_in(model) == 5 + 2 * 3 + (3 // 3) * 4 + (8 + 8) + 2 * 6 // 2


def test_non_float_inputs_are_refused() -> None:
    with pytest.raises(TypeError, match="torch.equal"):
        assert_rounding_close(torch.tensor([1, 2]), torch.tensor([1, 2]), n=1)
