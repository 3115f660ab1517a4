"""Typed option groups from what YAML and checkpoints hold: one dataclass from itself or a mapping of its fields.

Shared by :mod:`mamihoi.models.options`, :mod:`mamihoi.data.options` and :mod:`mamihoi.lightning.options`.
Importing it needs only the standard library.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any, TypeVar

__all__ = ["flat_message", "keyword_defaults", "options_from", "refuse_mixed"]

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


def flat_message(owner: str, flat: Sequence[str], names: Mapping[str, tuple[str, str]],
                 groups: Mapping[str, type]) -> str:
    """The deprecation message of flat keywords ``flat``: ``Owner(key=...) is deprecated: use
    group=GroupClass(field=...)``, one clause per keyword (``names``: keyword -> (group, field))."""
    return "; ".join(f"{owner}({key}=...) is deprecated: use {names[key][0]}={groups[names[key][0]].__name__}"
                     f"({names[key][1]}=...)" for key in sorted(flat) if key in names)


def refuse_mixed(owner: str, flat: Sequence[str], given: Mapping[str, Any], defaults: Mapping[str, Any],
                 names: Mapping[str, tuple[str, str]], groups: Mapping[str, type]) -> None:
    """A one-line ``ValueError`` when a flat keyword comes with its group: a group that is not the constructor's
    default object (``defaults``) counts as given."""
    mixed = sorted(k for k in flat if k in names and given[names[k][0]] is not defaults[names[k][0]])
    if mixed:
        group = names[mixed[0]][0]
        raise ValueError(f"{owner}: {mixed[0]}= and {group}= both given; set "
                         f"{group}={groups[group].__name__}({names[mixed[0]][1]}=...) alone")


def keyword_defaults(fn: Any) -> dict[str, Any]:
    """``{name: default}`` of the parameters of ``fn`` (a function or class) that have a default.

    Lets an option dataclass take its field defaults from the class it builds, where that class is the one
    declaration (a lower layer, such as an adapter, cannot import the dataclass)."""
    import inspect

    return {name: p.default for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}
