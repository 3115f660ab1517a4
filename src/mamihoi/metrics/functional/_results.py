"""Named return types of the functional metrics (plain tuples underneath, so unpacking keeps working).

The rule: a functional returns one ``[B]`` tensor when its value is defined for every sequence; a
:class:`MaskedValue` ``(value, valid)`` when it can be undefined for some (then ``value`` is 0 there and
``valid`` False, and sequence means should skip it); a named tuple of ``[B]`` tensors when it computes
several quantities at once (:class:`StartEnd`, :class:`PrecisionRecallF1`).
"""

from __future__ import annotations

from typing import NamedTuple

from torch import Tensor


class MaskedValue(NamedTuple):
    """A per-sequence value that may be undefined: ``value [B]`` (0 where undefined), ``valid [B]`` bool."""

    value: Tensor
    valid: Tensor


class StartEnd(NamedTuple):
    """Errors at the first and at the last valid frame, ``[B]`` each."""

    start: Tensor
    end: Tensor


class PrecisionRecallF1(NamedTuple):
    """Precision, recall and F1, matching shapes, float64."""

    precision: Tensor
    recall: Tensor
    f1: Tensor
