"""Keyword names of earlier releases, accepted for one more release with a ``DeprecationWarning``."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])


def renamed_keywords(owner: str, **renamed: str) -> Callable[[F], F]:
    """Decorate ``fn`` so that each earlier keyword (``old=new`` in ``renamed``) is passed on as ``new``.

    ``owner`` starts the warning (``"sample()"``, ``"DiffusionObjective"``). Passing both names is a TypeError.
    """
    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            for old, new in renamed.items():
                if old not in kwargs:
                    continue
                if new in kwargs:
                    raise TypeError(f"{owner}: pass {new}= only ({old}= is its earlier name)")
                warnings.warn(f"{owner}: {old}= is deprecated, use {new}=", DeprecationWarning, stacklevel=2)
                kwargs[new] = kwargs.pop(old)
            return fn(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate
