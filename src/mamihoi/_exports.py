"""Lazy package exports (PEP 562): a package names its public objects without importing heavy submodules up front,
and names that moved fail with a message saying where they went."""

from __future__ import annotations

import importlib
from typing import Any, Callable


def lazy_exports(package: str, exports: dict[str, str], moved: dict[str, str] | None = None, *,
                 eager: tuple[str, ...] = ()) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``.

    Args:
        package: the package's ``__name__``.
        exports: public name -> module that defines it (``"mamihoi.data.datamodule"``); imported on first access.
        moved: old name -> its new home (``"mamihoi.data.text_encoder.CLIPTextEncoder"``); accessing it raises
            ImportError naming the new home.
        eager: names the package defines itself, listed by ``dir()`` too.
    """
    moved = moved or {}

    def __getattr__(name: str) -> Any:
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        if name in moved:
            raise ImportError(f"{package}.{name} moved to {moved[name]}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted([*exports, *eager])

    return __getattr__, __dir__
