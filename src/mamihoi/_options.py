"""Typed option groups from what YAML and checkpoints hold: one dataclass from itself or a mapping of its fields.

Shared by :mod:`mamihoi.models.options` and :mod:`mamihoi.data.options`. Importing it needs only the standard
library.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any, TypeVar

__all__ = ["keyword_defaults", "options_from"]

T = TypeVar("T")


def options_from(cls: type[T], value: Any, name: str) -> T:
    """``value`` as the dataclass ``cls`` of option group ``name``: itself, or a mapping of its fields (lists,
    as YAML and JSON give sequences, become tuples). Raises ``TypeError`` naming unknown fields or a wrong type."""
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a {cls.__name__} or a mapping of its fields, got {type(value).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise TypeError(f"{name}: {cls.__name__} has no option(s) {unknown}; its options are {sorted(known)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})


def keyword_defaults(fn: Any) -> dict[str, Any]:
    """``{name: default}`` of the parameters of ``fn`` (a function or class) that have a default.

    Lets an option dataclass take its field defaults from the class it builds, where that class is the one
    declaration (a lower layer, such as an adapter, cannot import the dataclass)."""
    import inspect

    return {name: p.default for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}
