"""Where a hooked block keeps its tokens: which argument of its call, which entry of its output.

Real transformer blocks rarely take and return one bare tensor. The released CHOIS ``DecoderLayer``
(lijiaman/chois_release, ``manip/model/transformer_module.py``) returns ``(tokens, attention)``; Hugging Face
style layers take ``hidden_states=`` by keyword and return ``(hidden_states, ...)``; diffusers' blocks take
``hidden_states`` first. :class:`Tokens` says where the tokens are, and :class:`TokenSlot` (one per hooked block)
reads and replaces them, leaving every other argument and output entry as it was.

Default, ``Tokens()``: the tokens are the block's first parameter (given positionally or by its name), and in
the output the output itself when it is a tensor, else its first tensor entry (element of a tuple/list, value of a
dict, field of a dataclass, in order).
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from torch import Tensor, nn


@dataclass(frozen=True)
class Tokens:
    """Where a block's tokens are, for ``KHA.attach(..., tokens=)``, ``GAPA.attach(..., tokens=)`` and ``KHA.forward``.

    Args:
        arg: the tokens' argument in the block's call: a position (int) or a parameter name (str), matched
            whether the caller passes it positionally or by keyword (through the signature of the block's
            ``forward``). Default 0: the first parameter.
        out: the tokens' entry in the block's output: an index (int) into a tuple/list, a key (str) of a dict or a
            field/attribute (str) of a dataclass or other object. None (default): the output itself when it is a
            tensor, else its first tensor entry.

    >>> Tokens(arg="hidden_states", out=0)  # a Hugging Face style layer: layer(hidden_states=h) -> (h, ...)
    Tokens(arg='hidden_states', out=0)
    """

    arg: int | str = 0
    out: int | str | None = None

    def __post_init__(self) -> None:
        for field, value, allow_none in (("arg", self.arg, False), ("out", self.out, True)):
            if value is None and allow_none:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, str)) or (isinstance(value, int) and value < 0):
                raise ValueError(f"Tokens.{field} must be an int >= 0 or a name (str){' or None' if allow_none else ''}"
                                 f", got {value!r}")
            if isinstance(value, str) and not value.isidentifier():
                raise ValueError(f"Tokens.{field} must be a Python identifier when it is a name, got {value!r}")


def _positional_names(block: nn.Module) -> list[str] | None:
    """Names of the positional parameters of ``block.forward``, in order (None: ``*args`` comes first or unknown)."""
    try:
        parameters = inspect.signature(block.forward).parameters.values()
    except (TypeError, ValueError):
        return None
    names = []
    for parameter in parameters:
        if parameter.kind is inspect.Parameter.VAR_POSITIONAL:
            return names or None
        if parameter.kind not in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD):
            break
        names.append(parameter.name)
    return names


class TokenSlot:
    """:class:`Tokens` resolved against one block: read and replace its tokens in its call and in its output."""

    def __init__(self, tokens: Tokens, block: nn.Module, *, what: str) -> None:
        if not isinstance(tokens, Tokens):
            raise TypeError(f"{what}: tokens must be a mamihoi.adapters.Tokens, got {type(tokens).__name__}")
        self.tokens, self.what = tokens, what
        names = _positional_names(block) or []
        if isinstance(tokens.arg, int):
            self.position = tokens.arg
            self.name = names[tokens.arg] if tokens.arg < len(names) else None
        else:
            self.name = tokens.arg
            self.position = names.index(tokens.arg) if tokens.arg in names else None
        self.block_name = type(block).__name__

    # -- the call ------------------------------------------------------------------------------------------------
    def _where_in_call(self, args: tuple, kwargs: dict) -> int | str | None:
        if self.position is not None and len(args) > self.position:
            return self.position
        if self.name is not None and self.name in kwargs:
            return self.name
        return None

    def read_input(self, args: tuple, kwargs: dict) -> Tensor:
        """The tokens the block was called with; TypeError naming ``Tokens(arg=...)`` when they are not there."""
        where = self._where_in_call(args, kwargs)
        value = None if where is None else (args[where] if isinstance(where, int) else kwargs[where])
        if not isinstance(value, Tensor):
            label = repr(self.tokens.arg) + (f" ({self.name!r})" if isinstance(self.tokens.arg, int) and self.name
                                             else "")
            got = "nothing" if where is None else type(value).__name__
            raise TypeError(
                f"{self.what} ({self.block_name}) got {got} at its tokens argument {label} (called with "
                f"{len(args)} positional arguments and keywords {sorted(kwargs)}); pass tokens=Tokens(arg=<the "
                "position or name of the tokens argument>)"
            )
        return value

    def replace_input(self, args: tuple, kwargs: dict, tokens: Tensor) -> tuple[tuple, dict]:
        """The same call with ``tokens`` in place of the block's tokens (the call is read as :meth:`read_input`)."""
        self.read_input(args, kwargs)
        where = self._where_in_call(args, kwargs)
        if isinstance(where, int):
            return (*args[:where], tokens, *args[where + 1:]), kwargs
        return args, {**kwargs, where: tokens}

    def insert_input(self, args: tuple, kwargs: dict, tokens: Tensor) -> tuple[tuple, dict]:
        """A call of the block with ``tokens`` added to the other arguments ``args`` / ``kwargs``."""
        if isinstance(self.tokens.arg, str):
            return args, {**kwargs, self.tokens.arg: tokens}
        return (*args[:self.tokens.arg], tokens, *args[self.tokens.arg:]), kwargs

    # -- the output ----------------------------------------------------------------------------------------------
    def _entries(self, output: Any) -> list[tuple[int | str, Any]] | None:
        if isinstance(output, (tuple, list)):
            return list(enumerate(output))
        if isinstance(output, Mapping):
            return list(output.items())
        if dataclasses.is_dataclass(output) and not isinstance(output, type):
            return [(f.name, getattr(output, f.name)) for f in dataclasses.fields(output)]
        return None

    def locate_output(self, output: Any) -> int | str | None:
        """Where the tokens are in ``output`` (None: the output is the tokens); TypeError naming ``Tokens(out=...)``."""
        out = self.tokens.out
        if out is None and isinstance(output, Tensor):
            return None
        if out is None:
            found = next((key for key, value in self._entries(output) or () if isinstance(value, Tensor)), None)
            if found is None:
                raise TypeError(f"{self.what} ({self.block_name}) returned {type(output).__name__} holding no "
                                "tensor; pass tokens=Tokens(out=<the index, key or attribute of its tokens>)")
            return found
        value = self._get(output, out)
        if not isinstance(value, Tensor):
            raise TypeError(f"{self.what} ({self.block_name}) returned {type(output).__name__} whose entry {out!r} "
                            f"is {type(value).__name__}, not the tokens; pass tokens=Tokens(out=<the index, key or "
                            "attribute of its tokens>)")
        return out

    def _get(self, output: Any, out: int | str) -> Any:
        missing = TypeError(f"{self.what} ({self.block_name}) returned {type(output).__name__}, which has no entry "
                            f"{out!r} (tokens=Tokens(out={out!r})); pass the index, key or attribute of its tokens")
        if isinstance(output, (tuple, list)) and isinstance(out, int):
            if out >= len(output):
                raise missing
            return output[out]
        if isinstance(output, Mapping) and isinstance(out, str):
            if out not in output:
                raise missing
            return output[out]
        if isinstance(out, str) and not isinstance(output, (tuple, list, Tensor)) and hasattr(output, out):
            return getattr(output, out)
        raise missing

    def read_output(self, output: Any) -> tuple[Tensor, int | str | None]:
        """(the tokens in ``output``, where they are, for :meth:`replace_output`)."""
        where = self.locate_output(output)
        if where is None:
            return output, None
        return self._get(output, where), where

    def replace_output(self, output: Any, where: int | str | None, tokens: Tensor) -> Any:
        """``output`` with ``tokens`` at ``where``; every other entry is the same object as before."""
        if where is None:
            return tokens
        if isinstance(output, tuple):
            items = (*output[:where], tokens, *output[where + 1:])
            return type(output)._make(items) if hasattr(output, "_make") else type(output)(items)
        if isinstance(output, list):
            return [*output[:where], tokens, *output[where + 1:]]
        if isinstance(output, Mapping):
            updated = copy.copy(output)
            updated[where] = tokens
            return updated
        if dataclasses.is_dataclass(output) and any(f.name == where and f.init for f in dataclasses.fields(output)):
            return dataclasses.replace(output, **{where: tokens})
        updated = copy.copy(output)
        object.__setattr__(updated, where, tokens)
        return updated

    def describe(self, where: int | str | None) -> str:
        """'its output' or 'entry 0 of its output', for messages."""
        return "its output" if where is None else f"entry {where!r} of its output"
