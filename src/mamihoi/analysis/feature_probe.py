"""Layer-wise feature probe of a DiT (paper App. E.1, Table 6: "Dataset-Wide Probe for Geometric Forgetting").

For any stack of transformer blocks the adapters can attach to (a ``ModuleList``, ``Sequential``, list or tuple:
:func:`mamihoi.adapters._hooks.module_sequence`), record each block's output over a dataset, mean-pool it over
the valid frames, and measure how much of a condition (the object's BPS geometry, the text embedding) each
layer carries:

- the paper's cosine alignment after matched projection and independent LayerNorm (:func:`geometry_alignment`),
  with a random-projection control, and the random-vector calibration (:func:`random_cosine_calibration`);
- a linear probe's held-out R^2 (:func:`linear_probe_r2`), which does not depend on how a projection is chosen.

    probe = FeatureProbe(model.blocks, prefix_tokens=1)
    for batch in windows:
        probe.add(lambda: model(batch["x"], batch["t"]), {"geometry": batch["bps"].flatten(1)}, mask=batch["mask"])
    rows = probe.table()   # one dict per layer

Hooks are forward hooks appended after any the model already has, so with attached adapters a block's recorded
output is the one the next block reads (adapter residuals included). They are removed when recording ends,
also when the model raises.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from mamihoi.adapters._hooks import check_layout, module_sequence, to_batch_first
from mamihoi.adapters._surgery import unnest
from mamihoi.analysis.linear import (
    Summary, _alignment, _check_pair, _folds, _r2, _random_projection, random_cosine_calibration, truncated_cosine,
)

__all__ = ["FeatureProbe", "record_block_outputs", "pool_frames", "probe_table", "TABLE_COLUMNS"]


def _first_tensor(output: Any, what: str) -> Tensor:
    """A block's output tokens: the tensor itself, or the first element of a tuple/list (``(tokens, attn)``)."""
    if isinstance(output, (tuple, list)) and output:
        output = output[0]
    if not isinstance(output, Tensor):
        raise TypeError(f"{what} returned {type(output).__name__}; expected a tensor or a tuple whose first item "
                        "is the token tensor")
    return output


def record_block_outputs(blocks: Any, run: Callable[[], Any], *, layout: str = "btd") -> list[Tensor]:
    """Call ``run()`` once with a forward hook on every block; return each block's output tokens.

    Args:
        blocks: the transformer blocks (``model.blocks``, ``encoder.layers``; what KHA/GAPA accept).
        run: calls the model (e.g. ``lambda: model(x, t)``); its return value is discarded.
        layout: the blocks' token layout, ``"btd"`` ([B, N, D]) or ``"tbd"`` ([N, B, D]).
    Returns:
        One detached batch-first [B, N, D] tensor per block, in block order (nested outputs padded with zeros).
    Raises:
        RuntimeError: a block ran zero or several times during ``run()``.
    """
    modules = module_sequence(blocks, what="record_block_outputs(blocks)")
    check_layout(layout, 0)
    outputs: list[list[Tensor]] = [[] for _ in modules]

    def hook(index: int) -> Callable[..., None]:
        def record(module: nn.Module, args: Any, output: Any) -> None:
            tokens, _ = unnest(_first_tensor(output, f"block {index} ({type(module).__name__})"))
            outputs[index].append(to_batch_first(tokens, layout, what=f"block {index}'s output").detach())
        return record

    handles = [module.register_forward_hook(hook(i)) for i, module in enumerate(modules)]
    try:
        run()
    finally:
        for handle in handles:
            handle.remove()
    calls = [len(found) for found in outputs]
    if any(count != 1 for count in calls):
        raise RuntimeError(f"record_block_outputs: each block must run exactly once in run(), got calls {calls}")
    return [found[0] for found in outputs]


def pool_frames(tokens: Tensor, mask: Tensor | None = None, *, prefix_tokens: int = 0) -> Tensor:
    """Mean over the valid frame tokens: tokens [B, P + T, D], mask [B, T] bool (True = valid) -> [B, D].

    The first ``prefix_tokens`` tokens (time/text tokens) are dropped; ``mask=None`` averages every frame.
    """
    if tokens.dim() != 3:
        raise ValueError(f"pool_frames: tokens must be [B, N, D], got {tuple(tokens.shape)}")
    frames = tokens[:, prefix_tokens:]
    if frames.shape[1] < 1:
        raise ValueError(f"pool_frames: {tokens.shape[1]} tokens with prefix_tokens={prefix_tokens} leave no frame")
    if mask is None:
        return frames.mean(1)
    if mask.dtype != torch.bool or mask.shape != frames.shape[:2]:
        raise ValueError(f"pool_frames: mask must be a bool [B, T] = {list(frames.shape[:2])} tensor (tokens minus "
                         f"{prefix_tokens} prefix tokens), got {mask.dtype} {tuple(mask.shape)}")
    weight = mask.to(frames.dtype)
    count = weight.sum(1, keepdim=True)
    if bool((count == 0).any()):
        raise ValueError("pool_frames: a window has no valid frame in mask; drop it before probing")
    return torch.einsum("bt,btd->bd", weight, frames) / count


#: columns of :func:`probe_table` for targets named ``geometry`` and ``text`` (other names: the same pattern)
TABLE_COLUMNS = ("layer", "geometry_cos", "geometry_cos_std", "geometry_random_cos", "geometry_random_cos_std",
                 "text_cos", "text_cos_std", "geometry_r2", "geometry_r2_std", "text_r2", "text_r2_std")


def probe_table(hidden: Sequence[Tensor], targets: Mapping[str, Tensor], *, folds: int = 5, ridge: float = 1e-2,
                components: int | None = None, truncate: Sequence[str] = (), seed: int = 0) -> list[dict[str, Any]]:
    """One row per layer: alignment and R^2 of every target, mean and std.

    Args:
        hidden: per layer, pooled hidden states [N, D].
        targets: name -> [N, K] condition per window (e.g. ``{"geometry": bps.flatten(1), "text": clip}``).
        folds, ridge, seed: of :func:`geometry_alignment` and :func:`linear_probe_r2`.
        components: PCA size of the R^2 targets (None: the full targets).
        truncate: targets also scored with the released probe's truncated cosine (:func:`truncated_cosine`,
            column ``<name>_trunc_cos``); they need K <= D.
    Returns:
        Rows ``{"layer": i, "<name>_cos", "<name>_cos_std", "<name>_random_cos", "<name>_random_cos_std",
        "<name>_r2", "<name>_r2_std", ...}``.
    """
    if not hidden:
        raise ValueError("probe_table: no layers given")
    unknown = sorted(set(truncate) - set(targets))
    if unknown:
        raise ValueError(f"probe_table: truncate names {unknown} that are not targets ({sorted(targets)})")
    targets = {name: _check_pair(hidden[0], target, f"probe_table(targets[{name!r}])")[1]
               for name, target in targets.items()}
    # read-outs from each target (alignment) and from each layer (R^2) are shared: one Gram matrix each
    from_target = {name: _folds(target, folds, ridge, seed) for name, target in targets.items()}
    projected: dict[tuple[str, int], Tensor] = {}
    rows = []
    for index, layer in enumerate(hidden):
        layer, _ = _check_pair(layer, hidden[0][:, :1], f"probe_table(hidden[{index}])")
        from_layer = _folds(layer, folds, ridge, seed)
        row: dict[str, Any] = {"layer": index}
        for name, target in targets.items():
            key = (name, layer.shape[1])
            if key not in projected:
                projected[key] = _random_projection(target, layer.shape[1], seed)
            alignment = _alignment(from_target[name], projected[key], layer, True)
            r2 = _r2(from_layer, target, components)
            row |= _columns(name, "cos", alignment.fitted) | _columns(name, "random_cos", alignment.random)
            row |= _columns(name, "r2", r2)
            if name in truncate:
                row |= _columns(name, "trunc_cos", truncated_cosine(layer, target))
        rows.append(row)
    return rows


def _columns(name: str, what: str, summary: Summary) -> dict[str, float]:
    return {f"{name}_{what}": summary.mean, f"{name}_{what}_std": summary.std}


class FeatureProbe:
    """Collects pooled block outputs and targets over many batches, then tabulates them per layer.

    Args:
        blocks: the transformer blocks to probe (see :func:`record_block_outputs`).
        layout: ``"btd"`` or ``"tbd"``, the blocks' token layout.
        prefix_tokens: leading non-frame tokens dropped before pooling (as the adapters' option of that name).
    """

    def __init__(self, blocks: Any, *, layout: str = "btd", prefix_tokens: int = 0) -> None:
        check_layout(layout, prefix_tokens)
        self.blocks = module_sequence(blocks, what="FeatureProbe(blocks)")
        self.layout, self.prefix_tokens = layout, prefix_tokens
        self._hidden: list[list[Tensor]] = [[] for _ in self.blocks]
        self._targets: dict[str, list[Tensor]] = {}

    def __len__(self) -> int:
        """Number of windows collected so far."""
        return sum(part.shape[0] for part in self._hidden[0])

    @torch.no_grad()
    def add(self, run: Callable[[], Any], targets: Mapping[str, Tensor], mask: Tensor | None = None) -> None:
        """Run the model once (``run()``), pool every block's output over ``mask`` [B, T] and keep it with the
        batch's ``targets`` (name -> [B, ...], flattened to [B, K]); names must be the same in every call."""
        if self._targets and set(targets) != set(self._targets):
            raise ValueError(f"FeatureProbe.add: targets {sorted(targets)} differ from the first batch's "
                             f"{sorted(self._targets)}")
        outputs = record_block_outputs(self.blocks, run, layout=self.layout)
        batch = outputs[0].shape[0]
        for name, value in targets.items():
            if value.shape[0] != batch:
                raise ValueError(f"FeatureProbe.add: target {name!r} has {value.shape[0]} rows, the blocks saw "
                                 f"batch size {batch}")
        for store, tokens in zip(self._hidden, outputs):
            store.append(pool_frames(tokens, mask, prefix_tokens=self.prefix_tokens).double().cpu())
        for name, value in targets.items():
            self._targets.setdefault(name, []).append(value.detach().flatten(1).double().cpu())

    def features(self) -> tuple[list[Tensor], dict[str, Tensor]]:
        """(per layer [N, D], name -> [N, K]) collected so far."""
        if not self._hidden[0]:
            raise RuntimeError("FeatureProbe: nothing collected yet; call add(...) first")
        return [torch.cat(parts) for parts in self._hidden], {k: torch.cat(v) for k, v in self._targets.items()}

    def table(self, **options: Any) -> list[dict[str, Any]]:
        """:func:`probe_table` of what was collected (``options``: folds, ridge, components, truncate, seed)."""
        hidden, targets = self.features()
        return probe_table(hidden, targets, **options)

    def calibration(self, *, pairs: int = 10_000, seed: int = 0) -> Summary:
        """Random unit-vector cosine in the blocks' width D (the paper's calibration, std ~ 1/sqrt(D))."""
        hidden, _ = self.features()
        return random_cosine_calibration(hidden[0].shape[1], pairs=pairs, seed=seed)
