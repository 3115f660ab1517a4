"""One harness for every metric class, in the pattern of torchmetrics' own ``MetricTester``.

A :class:`MetricCase` names a metric class (built on an object library), its functional form (the same values
composed from :mod:`mamihoi.metrics.functional`) and an independent reference (the slow per-frame loops of
:mod:`mamihoi.metrics._testing`, a re-derivation of the released code, or NumPy / SciPy loops over evaluator
features). A check takes ``inputs``, the positional arguments of one ``update``: ``(prediction, target)``
:class:`HOIMotion` pairs for the motion metrics, ``[B, ...]`` tensors (``[B, D]`` features, ``[B]`` ids) for the
perceptual ones; rows are selected, cast and padded per argument. The ``check_*`` functions pin the properties
every metric must have:

- ``check_reference``: ``compute()`` equals the reference and the functional form, keys in order;
- ``check_batch_split``: one ``update`` with the whole batch equals ``update`` in shuffled uneven chunks (for an
  ``ordered`` case, whose seeded draws index the rows in the order they arrived: one update of the rows in the
  chunks' order);
- ``check_padding``: extra padded frames holding large garbage change nothing (motion inputs: features have no
  frame axis);
- ``check_dtypes``: float32 and float64 inputs agree, half / bfloat16 where the case claims support, and the
  values come back in the input's dtype (or the case's ``result_dtype``);
- ``check_reset``: after ``reset()`` a metric equals a fresh one;
- ``check_forward``: ``forward`` returns the batch's own value and accumulates like ``update``;

``compute()`` may return a dict or a tensor; either is flattened to ``{key: float}`` (``value`` for a bare tensor,
``key[i]`` for the entries of a vector such as R-precision's ``[top_k]``).
- :func:`ddp_values`: the values a process computes on its rows (synchronised when a process group exists),
  for the 2-process gloo test that runs every case in one spawn.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import pytest
import torch
from torchmetrics import Metric

from mamihoi.format.batch import HOIMotion
from mamihoi.data.objects import ObjectLibrary
from mamihoi.metrics._testing import pad, select

Pair = tuple[HOIMotion, HOIMotion]
Inputs = tuple[Any, ...]  # the positional arguments of one update(): HOIMotion or [B, ...] tensors
FLOAT_FIELDS = ("joints", "joint_rot", "object_com", "object_rot", "object_scale", "hand_points")


@dataclasses.dataclass(frozen=True)
class MetricCase:
    """One metric configuration under test.

    Attributes:
        id: the test id.
        build: ``objects -> metric`` (a torchmetrics ``Metric`` or ``MetricCollection``).
        functional: ``(*inputs, objects) -> {key: value}``: the same values from the functional API.
        reference: ``(*inputs, objects) -> {key: value}``: an independent slow reference.
        low_precision: reduced float dtypes the metric supports (values within ``low_precision_rel``).
        low_precision_rel: relative tolerance of those dtypes against float64.
        ordered: the values depend on the order rows arrive in (seeded draws index the gathered rows).
        result_dtype: the dtype of every value; None: the input's.
    """

    id: str
    build: Callable[[ObjectLibrary], Any]
    functional: Callable[..., dict[str, float]]
    reference: Callable[..., dict[str, float]]
    low_precision: tuple[torch.dtype, ...] = ()
    low_precision_rel: float = 2e-2
    ordered: bool = False
    result_dtype: torch.dtype | None = None

    def __str__(self) -> str:
        return self.id


def flatten(result: Any) -> dict[str, torch.Tensor]:
    """A ``compute()`` / ``forward`` result as ``{key: 0-d tensor}`` (see the module docstring)."""
    items = result.items() if isinstance(result, dict) else [("value", result)]
    out = {}
    for key, value in items:
        if value.dim() == 0:
            out[key] = value
        else:
            out.update({f"{key}[{i}]": v for i, v in enumerate(value.flatten())})
    return out


def values_of(result: Any) -> dict[str, float]:
    """A ``compute()`` / ``forward`` result (or a functional value) as ``{key: float}``, keys in order."""
    return {k: float(v) for k, v in flatten(result).items()}


def values(metric: Metric) -> dict[str, float]:
    """``metric.compute()`` as Python floats, keys in the metric's order."""
    return values_of(metric.compute())


def rows_of(inputs: Inputs, rows: Sequence[int]) -> Inputs:
    """The arguments restricted to ``rows`` (in that order)."""
    index = torch.as_tensor(list(rows), dtype=torch.long)
    return tuple(select(x, list(rows)) if isinstance(x, HOIMotion) else x[index] for x in inputs)


def batch_size(inputs: Inputs) -> int:
    first = inputs[0]
    return first.batch_size if isinstance(first, HOIMotion) else first.shape[0]


def assert_same(got: dict[str, float], expected: dict[str, float], *, rel: float, abs_: float, what: str) -> None:
    """Same keys in the same order and every value within ``rel`` / ``abs_``."""
    assert list(got) == list(expected), f"{what}: keys {list(got)} != {list(expected)}"
    for key in got:
        assert got[key] == pytest.approx(expected[key], rel=rel, abs=abs_), f"{what}: {key}"


def computed(case: MetricCase, objects: ObjectLibrary | None, batches: Sequence[Inputs]) -> dict[str, float]:
    """A fresh metric of ``case`` updated with the arguments of every entry of ``batches``."""
    metric = case.build(objects)
    for inputs in batches:
        metric.update(*inputs)
    return values(metric)


def with_dtype(motion: HOIMotion, dtype: torch.dtype) -> HOIMotion:
    """``motion`` with its floating-point fields cast to ``dtype``."""
    return dataclasses.replace(motion, **{f: getattr(motion, f).to(dtype) for f in FLOAT_FIELDS
                                          if getattr(motion, f) is not None})


def cast(inputs: Inputs, dtype: torch.dtype) -> Inputs:
    """Every floating-point argument (motion fields, feature tensors) in ``dtype``; integer ids unchanged."""
    return tuple(with_dtype(x, dtype) if isinstance(x, HOIMotion)
                 else x.to(dtype) if x.is_floating_point() else x for x in inputs)


def _order(case: MetricCase, rows: Sequence[int], size: int) -> list[int]:
    """The rows one update must hold to equal updates of ``rows`` in turn: as given for an ``ordered`` case,
    all rows in their own order otherwise (the metric must not depend on the order)."""
    return list(rows) if case.ordered else list(range(size))


def check_reference(case: MetricCase, inputs: Inputs, objects: ObjectLibrary | None) -> dict[str, float]:
    """The metric equals its reference (rel 1e-6: float32 rest vertices in the library) and its functional form
    (rel 1e-9: the same arithmetic); returns the metric's values."""
    got = computed(case, objects, [inputs])
    reference = case.reference(*inputs, objects)
    assert_same(got, {k: reference[k] for k in got}, rel=1e-6, abs_=1e-7, what=f"{case} vs reference")
    assert_same(got, case.functional(*inputs, objects), rel=1e-9, abs_=1e-12, what=f"{case} vs functional")
    return got


def check_batch_split(case: MetricCase, inputs: Inputs, objects: ObjectLibrary | None,
                      chunks: Sequence[Sequence[int]]) -> None:
    """Updating with ``chunks`` of rows (all rows, any order, uneven sizes) equals one update."""
    rows = [r for chunk in chunks for r in chunk]
    size = batch_size(inputs)
    assert sorted(rows) == list(range(size)), "chunks must cover every row once"
    whole = computed(case, objects, [rows_of(inputs, _order(case, rows, size))])
    split = computed(case, objects, [rows_of(inputs, c) for c in chunks])
    assert_same(split, whole, rel=1e-9, abs_=1e-12, what=f"{case} split {chunks}")


def check_padding(case: MetricCase, pair: Pair, objects: ObjectLibrary, extra: int = 17) -> None:
    """``extra`` padded frames (1e3 in the prediction, -7 in the target) change no value."""
    plain = computed(case, objects, [pair])
    padded = computed(case, objects, [(pad(pair[0], extra, 1e3), pad(pair[1], extra, -7.0))])
    assert_same(padded, plain, rel=1e-9, abs_=1e-12, what=f"{case} padded")


def check_dtypes(case: MetricCase, inputs: Inputs, objects: ObjectLibrary | None) -> None:
    """float32 inputs agree with float64 ones; each result comes back in its input's dtype (or the case's)."""
    double = computed(case, objects, [cast(inputs, torch.float64)])
    for dtype in (torch.float32, *case.low_precision):
        metric = case.build(objects)
        metric.update(*cast(inputs, dtype))
        result = flatten(metric.compute())
        expected = case.result_dtype or dtype
        assert {v.dtype for v in result.values()} == {expected}, f"{case}: outputs not in {expected}"
        rel = 1e-4 if dtype == torch.float32 else case.low_precision_rel
        assert_same({k: float(v) for k, v in result.items()}, double, rel=rel, abs_=rel,
                    what=f"{case} {dtype} vs float64")


def check_reset(case: MetricCase, inputs: Inputs, objects: ObjectLibrary | None) -> None:
    """A metric updated, reset and updated with other rows equals a fresh metric given only those rows."""
    first, second = [0, 1], list(range(2, batch_size(inputs)))
    metric = case.build(objects)
    metric.update(*rows_of(inputs, first))
    metric.reset()
    metric.update(*rows_of(inputs, second))
    fresh = computed(case, objects, [rows_of(inputs, second)])
    assert_same(values(metric), fresh, rel=0, abs_=0, what=f"{case} after reset")
    assert fresh != computed(case, objects, [inputs]), f"{case}: the rows do not tell the metric apart"


def check_forward(case: MetricCase, inputs: Inputs, objects: ObjectLibrary | None,
                  first: Sequence[int] = (0, 2)) -> None:
    """``forward`` returns the value of its own batch (``first``) alone and accumulates: two forwards (``first``,
    then the other rows) equal one update."""
    first = list(first)
    size = batch_size(inputs)
    second = [r for r in range(size) if r not in first]
    metric = case.build(objects)
    batch_value = metric(*rows_of(inputs, first))
    alone = computed(case, objects, [rows_of(inputs, first)])
    assert_same(values_of(batch_value), alone, rel=0, abs_=0, what=f"{case} forward")
    metric(*rows_of(inputs, second))
    assert_same(values(metric), computed(case, objects, [rows_of(inputs, _order(case, first + second, size))]),
                rel=1e-9, abs_=1e-12, what=f"{case} after two forwards")


def ddp_values(cases: Sequence[MetricCase], inputs: Inputs, objects: ObjectLibrary | None,
               rows: Sequence[int]) -> dict[str, dict[str, float]]:
    """``{case id: values}`` of every case updated with ``rows`` of ``inputs`` (synchronised over the process
    group when one is initialised: torchmetrics' ``sync_on_compute``, rows gathered rank after rank)."""
    chunk = rows_of(inputs, rows)
    return {case.id: computed(case, objects, [chunk]) for case in cases}
