"""Adapter-only training: freeze a model's own parameters, keep adapters trainable."""

from __future__ import annotations

from collections.abc import Iterable

from torch import nn

from mamihoi.adapters._hooks import AttachableAdapter


def freeze_base(model: nn.Module, *, keep: Iterable[nn.Module] = ()) -> int:
    """Set ``requires_grad=False`` on every parameter of ``model`` outside adapters; return how many were frozen.

    Parameters inside any GAPA/KHA submodule of ``model`` (a model that composes the adapters, or adapters that
    ``attach`` registered in it) and inside the modules in ``keep`` stay as they are. Switch back with
    ``model.requires_grad_(True)`` (which also makes the adapters trainable again).
    """
    kept = {id(p) for module in model.modules() if isinstance(module, AttachableAdapter) for p in module.parameters()}
    for module in keep:
        if not isinstance(module, nn.Module):
            raise TypeError(f"freeze_base: keep must hold nn.Module objects, got {type(module).__name__}")
        kept.update(id(p) for p in module.parameters())
    frozen = 0
    for parameter in model.parameters():
        if id(parameter) not in kept:
            parameter.requires_grad_(False)
            frozen += parameter.numel()
    return frozen
