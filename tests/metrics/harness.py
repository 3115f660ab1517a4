"""One harness for every metric class, in the pattern of torchmetrics' own ``MetricTester``.

A :class:`MetricCase` names a metric class (built on an object library), its functional form (the same values
composed from :mod:`mamihoi.metrics.functional`) and an independent reference (the slow per-frame loops of
:mod:`mamihoi.metrics._testing`, or a re-derivation of the released code). The ``check_*`` functions pin the
properties every metric must have:

- ``check_reference``: ``compute()`` equals the reference and the functional form, keys in order;
- ``check_batch_split``: one ``update`` with the whole batch equals ``update`` in shuffled uneven chunks;
- ``check_padding``: extra padded frames holding large garbage change nothing;
- ``check_dtypes``: float32 and float64 inputs agree, half / bfloat16 where the case claims support, and the
  values come back in the input's dtype;
- ``check_reset``: after ``reset()`` a metric equals a fresh one;
- ``check_forward``: ``forward`` returns the batch's own value and accumulates like ``update``;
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
FLOAT_FIELDS = ("joints", "joint_rot", "object_com", "object_rot", "object_scale", "hand_points")


@dataclasses.dataclass(frozen=True)
class MetricCase:
    """One metric configuration under test.

    Attributes:
        id: the test id.
        build: ``objects -> metric`` (a torchmetrics ``Metric`` or ``MetricCollection``).
        functional: ``(prediction, target, objects) -> {key: value}``: the same values from the functional API.
        reference: ``(prediction, target, objects) -> {key: value}``: an independent slow reference.
        low_precision: reduced float dtypes the metric supports (values within ``low_precision_rel``).
        low_precision_rel: relative tolerance of those dtypes against float64.
    """

    id: str
    build: Callable[[ObjectLibrary], Any]
    functional: Callable[[HOIMotion, HOIMotion, ObjectLibrary], dict[str, float]]
    reference: Callable[[HOIMotion, HOIMotion, ObjectLibrary], dict[str, float]]
    low_precision: tuple[torch.dtype, ...] = ()
    low_precision_rel: float = 2e-2

    def __str__(self) -> str:
        return self.id


def values(metric: Metric) -> dict[str, float]:
    """``metric.compute()`` as Python floats, keys in the metric's order."""
    return {k: float(v) for k, v in metric.compute().items()}


def assert_same(got: dict[str, float], expected: dict[str, float], *, rel: float, abs_: float, what: str) -> None:
    """Same keys in the same order and every value within ``rel`` / ``abs_``."""
    assert list(got) == list(expected), f"{what}: keys {list(got)} != {list(expected)}"
    for key in got:
        assert got[key] == pytest.approx(expected[key], rel=rel, abs=abs_), f"{what}: {key}"


def computed(case: MetricCase, objects: ObjectLibrary, batches: Sequence[Pair]) -> dict[str, float]:
    """A fresh metric of ``case`` updated with every ``(prediction, target)`` of ``batches``."""
    metric = case.build(objects)
    for prediction, target in batches:
        metric.update(prediction, target)
    return values(metric)


def with_dtype(motion: HOIMotion, dtype: torch.dtype) -> HOIMotion:
    """``motion`` with its floating-point fields cast to ``dtype``."""
    return dataclasses.replace(motion, **{f: getattr(motion, f).to(dtype) for f in FLOAT_FIELDS
                                          if getattr(motion, f) is not None})


def check_reference(case: MetricCase, pair: Pair, objects: ObjectLibrary) -> dict[str, float]:
    """The metric equals its reference (rel 1e-6: float32 rest vertices in the library) and its functional form
    (rel 1e-9: the same arithmetic); returns the metric's values."""
    got = computed(case, objects, [pair])
    reference = case.reference(*pair, objects)
    assert_same(got, {k: reference[k] for k in got}, rel=1e-6, abs_=1e-7, what=f"{case} vs reference")
    assert_same(got, case.functional(*pair, objects), rel=1e-9, abs_=1e-12, what=f"{case} vs functional")
    return got


def check_batch_split(case: MetricCase, pair: Pair, objects: ObjectLibrary,
                      chunks: Sequence[Sequence[int]]) -> None:
    """Updating with ``chunks`` of rows (all rows, any order, uneven sizes) equals one update."""
    rows = sorted(r for chunk in chunks for r in chunk)
    assert rows == list(range(pair[0].batch_size)), "chunks must cover every row once"
    whole = computed(case, objects, [pair])
    split = computed(case, objects, [(select(pair[0], list(c)), select(pair[1], list(c))) for c in chunks])
    assert_same(split, whole, rel=1e-9, abs_=1e-12, what=f"{case} split {chunks}")


def check_padding(case: MetricCase, pair: Pair, objects: ObjectLibrary, extra: int = 17) -> None:
    """``extra`` padded frames (1e3 in the prediction, -7 in the target) change no value."""
    plain = computed(case, objects, [pair])
    padded = computed(case, objects, [(pad(pair[0], extra, 1e3), pad(pair[1], extra, -7.0))])
    assert_same(padded, plain, rel=1e-9, abs_=1e-12, what=f"{case} padded")


def check_dtypes(case: MetricCase, pair: Pair, objects: ObjectLibrary) -> None:
    """float32 inputs agree with float64 ones; each result comes back in its input's dtype."""
    double = computed(case, objects, [tuple(with_dtype(m, torch.float64) for m in pair)])
    for dtype in (torch.float32, *case.low_precision):
        metric = case.build(objects)
        metric.update(*(with_dtype(m, dtype) for m in pair))
        result = metric.compute()
        assert {v.dtype for v in result.values()} == {dtype}, f"{case}: outputs not in {dtype}"
        rel = 1e-4 if dtype == torch.float32 else case.low_precision_rel
        assert_same({k: float(v) for k, v in result.items()}, double, rel=rel, abs_=rel,
                    what=f"{case} {dtype} vs float64")


def check_reset(case: MetricCase, pair: Pair, objects: ObjectLibrary) -> None:
    """A metric updated, reset and updated with other rows equals a fresh metric given only those rows."""
    first, second = [0, 1], list(range(2, pair[0].batch_size))
    metric = case.build(objects)
    metric.update(select(pair[0], first), select(pair[1], first))
    metric.reset()
    metric.update(select(pair[0], second), select(pair[1], second))
    fresh = computed(case, objects, [(select(pair[0], second), select(pair[1], second))])
    assert_same(values(metric), fresh, rel=0, abs_=0, what=f"{case} after reset")
    assert fresh != computed(case, objects, [pair]), f"{case}: the rows do not tell the metric apart"


def check_forward(case: MetricCase, pair: Pair, objects: ObjectLibrary) -> None:
    """``forward`` returns the value of its own batch alone and accumulates: two forwards equal one update."""
    first, second = [0, 2], [1] + list(range(3, pair[0].batch_size))
    metric = case.build(objects)
    batch_value = metric(select(pair[0], first), select(pair[1], first))
    alone = computed(case, objects, [(select(pair[0], first), select(pair[1], first))])
    assert_same({k: float(v) for k, v in batch_value.items()}, alone, rel=0, abs_=0, what=f"{case} forward")
    metric(select(pair[0], second), select(pair[1], second))
    assert_same(values(metric), computed(case, objects, [pair]), rel=1e-9, abs_=1e-12,
                what=f"{case} after two forwards")


def ddp_values(cases: Sequence[MetricCase], pair: Pair, objects: ObjectLibrary,
               rows: Sequence[int]) -> dict[str, dict[str, float]]:
    """``{case id: values}`` of every case updated with ``rows`` of ``pair`` (synchronised over the process
    group when one is initialised: torchmetrics' ``sync_on_compute``)."""
    chunk = (select(pair[0], list(rows)), select(pair[1], list(rows)))
    return {case.id: computed(case, objects, [chunk]) for case in cases}
