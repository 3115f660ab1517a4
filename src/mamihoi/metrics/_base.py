"""The base of every metric class: per-sequence values accumulated as DDP-summable float64 totals.

A metric returns, for each output key, the mean over sequences of a per-sequence value (the reference code's
averaging). A sequence where a value is undefined (e.g. no waypoint frame inside its length) is left out of
that key's mean; a key with no contributing sequence at all reports 0.

Output dtype: ``compute()`` returns each value in the dtype of the prediction's ``joints`` (promoted over
updates: float64 motions give float64 values); torch's default dtype before any update. The totals are
float64 whatever the inputs.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import Tensor
from torchmetrics import Metric


class SequenceMeanMetric(Metric):
    """Accumulates ``sum`` and ``count`` per output key; ``compute`` returns ``{key: sum / count * unit}``.

    Subclasses set ``output_names`` (keys with their unit suffix), ``output_units`` (multiplier from the
    functional's SI value to the reported unit, e.g. 100 for cm) and ``higher_is_better_by_key``.
    """

    full_state_update: ClassVar[bool] = False
    is_differentiable: ClassVar[bool] = False
    higher_is_better: ClassVar[bool | None] = None
    output_names: ClassVar[tuple[str, ...]] = ()
    output_units: ClassVar[tuple[float, ...]] = ()
    higher_is_better_by_key: ClassVar[dict[str, bool]] = {}

    total: Tensor
    count: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.value_dtype: torch.dtype | None = None
        n = len(self.output_names)
        self.add_state("total", torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")

    def reset(self) -> None:
        super().reset()
        self.value_dtype = None

    def _accumulate(self, values: dict[str, Tensor | tuple[Tensor, Tensor]], *, like: Tensor) -> None:
        """Add per-sequence values ``{key: value [B]}`` or ``{key: (value [B], valid [B] bool)}`` (e.g. a
        :class:`~mamihoi.metrics.functional.MaskedValue`); ``like`` is an input whose dtype the outputs keep."""
        dtype = like.dtype if like.is_floating_point() else torch.get_default_dtype()
        self.value_dtype = dtype if self.value_dtype is None else torch.promote_types(self.value_dtype, dtype)
        totals = torch.zeros_like(self.total)
        counts = torch.zeros_like(self.count)
        for key, item in values.items():
            value, valid = item if isinstance(item, tuple) else (item, None)
            slot = self.output_names.index(key)
            value = value.detach().to(torch.float64)
            if valid is None:
                totals[slot] = value.sum()
                counts[slot] = value.numel()
            else:
                totals[slot] = torch.where(valid, value, torch.zeros_like(value)).sum()
                counts[slot] = valid.sum()
        self.total += totals
        self.count += counts

    def compute(self) -> dict[str, Tensor]:
        units = torch.tensor(self.output_units, dtype=torch.float64, device=self.total.device)
        mean = torch.where(self.count > 0, self.total / self.count.clamp(min=1), torch.zeros_like(self.total))
        values = (mean * units).to(self.value_dtype or torch.get_default_dtype())
        return {name: values[i] for i, name in enumerate(self.output_names)}
