"""Typed option groups from what YAML and checkpoints hold: one dataclass from itself or a mapping of its fields.

Shared by :mod:`mamihoi.models.options`, :mod:`mamihoi.data.options` and :mod:`mamihoi.lightning.options`.
Importing it needs only the standard library.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from typing import Any, TypeVar

__all__ = ["apply_flat", "flat_message", "keyword_defaults", "options_from", "refuse_mixed"]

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


def apply_flat(owner: str, flat: Mapping[str, Any], names: Mapping[str, tuple[str, str]],
               groups: Mapping[str, type], base: Mapping[str, Any] | None = None, *, where: str) -> dict[str, Any]:
    """Flat keywords ``flat`` of earlier releases applied onto option groups (``names``: keyword -> (group, field)).

    ``base``: the groups to start from (name -> dataclass or mapping; missing ones are the defaults); lists become
    tuples. Raises ``TypeError`` for an unknown keyword, naming the groups and ``where`` they are documented."""
    built = {name: options_from(cls, (base or {}).get(name, {}), name) for name, cls in groups.items()}
    unknown = sorted(set(flat) - set(names))
    if unknown:
        raise TypeError(f"{owner} got unknown keyword(s) {unknown}; options are grouped as "
                        f"{', '.join(f'{n}={c.__name__}' for n, c in groups.items())} (see {where})")
    changes: dict[str, dict[str, Any]] = {name: {} for name in groups}
    for key, value in flat.items():
        group, field = names[key]
        changes[group][field] = tuple(value) if isinstance(value, list) else value
    return {name: replace(built[name], **values) if values else built[name] for name, values in changes.items()}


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
