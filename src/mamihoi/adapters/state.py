"""Adapter-only checkpoints: save and load the GAPA/KHA weights of a model without its own weights.

Adapters attached with ``attach`` are registered submodules of the model (as are adapters a model composes, e.g.
``MaMiHOI.kha``), so ``model.state_dict()`` already holds them next to the base weights. These two functions pick
out the adapter part, keyed by the same full names (``"encoder.layers.0.kha.zero_linears.0.weight"``), so a
saved adapter loads into any copy of the base model with the adapters attached at the same places.
"""

from __future__ import annotations

from collections.abc import Mapping

from torch import Tensor, nn

from mamihoi.adapters._hooks import AttachableAdapter


def _adapters(model: nn.Module) -> list[tuple[str, AttachableAdapter]]:
    if not isinstance(model, nn.Module):
        raise TypeError(f"expected an nn.Module, got {type(model).__name__}")
    found: list[tuple[str, AttachableAdapter]] = []
    for name, module in model.named_modules():  # pre-order: an adapter comes before anything inside it
        inside = any(outer == "" or name.startswith(f"{outer}.") for outer, _ in found)
        if isinstance(module, AttachableAdapter) and not inside:
            found.append((name, module))
    return found


def adapter_state_dict(model: nn.Module) -> dict[str, Tensor]:
    """The state of every GAPA/KHA inside ``model`` (attached or composed), keyed by full name in ``model``.

    An adapter reached through several paths is saved once, under the first path of ``model.named_modules()``.
    A model that is itself an adapter gives its plain ``state_dict``.
    """
    state: dict[str, Tensor] = {}
    for name, adapter in _adapters(model):
        state.update(adapter.state_dict(prefix=f"{name}." if name else ""))
    return state


def load_adapter_state_dict(model: nn.Module, state_dict: Mapping[str, Tensor], *, strict: bool = True
                            ) -> tuple[list[str], list[str]]:
    """Load what :func:`adapter_state_dict` saved into the adapters of ``model``; the base weights are untouched.

    Attach the adapters (same places, same names) before loading. Returns ``(missing_keys, unexpected_keys)``;
    with ``strict`` (default) any of them raises a RuntimeError naming the first few.
    """
    adapters = _adapters(model)
    if not adapters:
        raise ValueError(f"load_adapter_state_dict: {type(model).__name__} holds no GAPA/KHA; attach them first")
    expected = adapter_state_dict(model)
    missing = [key for key in expected if key not in state_dict]
    unexpected = [key for key in state_dict if key not in expected]
    if strict and (missing or unexpected):
        raise RuntimeError(
            f"load_adapter_state_dict: {len(missing)} missing keys {missing[:3]} and {len(unexpected)} unexpected "
            f"keys {unexpected[:3]}; attach the same adapters at the same places (host and name) as when saving"
        )
    for name, adapter in adapters:
        prefix = f"{name}." if name else ""
        part = {key[len(prefix):]: value for key, value in state_dict.items() if key.startswith(prefix)}
        adapter.load_state_dict(part, strict=False)  # key sets were checked above
    return missing, unexpected
