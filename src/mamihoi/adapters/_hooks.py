"""Attach/condition machinery shared by GAPA and KHA.

An adapter attaches to someone else's model with forward (pre-)hooks, so the model's code is never edited.
The hooks read the adapter's input (geometry tokens, waypoint hints) from a context manager,
``with adapter.condition(...): model(...)``, and fail loudly when the model is called outside it.

Token layout: hooked blocks see features either batch-first ``"btd"`` ([B, N, D]) or sequence-first ``"tbd"``
([N, B, D]). ``prefix_tokens`` is the number of leading tokens that carry no frame (e.g. a time token), so
frame ``t`` is token ``prefix_tokens + t``.

Hooks are bound methods of small plain objects (:class:`HookBinding` subclasses), so ``copy.deepcopy`` of a model
together with its adapters (``copy.deepcopy((model, adapter))``) gives an attached, working, independent copy.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

Layout = Literal["btd", "tbd"]
LAYOUTS: tuple[str, ...] = ("btd", "tbd")


def check_layout(layout: str, prefix_tokens: int) -> None:
    """Validate the attach options; raise ValueError naming the bad one."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS} (batch-first or sequence-first), got {layout!r}")
    if isinstance(prefix_tokens, bool) or not isinstance(prefix_tokens, int) or prefix_tokens < 0:
        raise ValueError(f"prefix_tokens must be an int >= 0, got {prefix_tokens!r}")


def to_batch_first(tokens: Tensor, layout: str, *, what: str) -> Tensor:
    """[B, N, D] ("btd") or [N, B, D] ("tbd") -> a batch-first view [B, N, D]."""
    if not isinstance(tokens, Tensor):
        raise TypeError(f"{what} must be a torch.Tensor, got {type(tokens).__name__}")
    if tokens.dim() != 3:
        raise ValueError(
            f"{what} must have rank 3 ([B, N, D] for layout 'btd', [N, B, D] for 'tbd'), "
            f"got shape {tuple(tokens.shape)}"
        )
    return tokens if layout == "btd" else tokens.transpose(0, 1)


def from_batch_first(tokens: Tensor, layout: str) -> Tensor:
    """Inverse of :func:`to_batch_first`."""
    return tokens if layout == "btd" else tokens.transpose(0, 1)


def frame_count(tokens_bf: Tensor, prefix_tokens: int, *, what: str) -> int:
    """Number of frame tokens of batch-first tokens [B, N, D] after skipping ``prefix_tokens``."""
    frames = tokens_bf.shape[1] - prefix_tokens
    if frames < 1:
        raise ValueError(
            f"{what} has {tokens_bf.shape[1]} tokens but prefix_tokens={prefix_tokens}: no frame tokens are left"
        )
    return frames


def check_finite(tensor: Tensor, *, what: str) -> None:
    """Raise ValueError if ``tensor`` holds NaN or inf (one host sync)."""
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{what} contains NaN or inf values; they would poison the adapter's output")


def module_sequence(blocks: Any, *, what: str) -> list[nn.Module]:
    """A list/tuple/ModuleList/Sequential of distinct modules -> list; TypeError/ValueError otherwise."""
    if isinstance(blocks, nn.Module) and not isinstance(blocks, (nn.ModuleList, nn.Sequential)):
        raise TypeError(
            f"{what} must be a sequence of transformer blocks (nn.ModuleList, nn.Sequential, list or tuple), "
            f"got the single module {type(blocks).__name__}; pass its block list, e.g. `model.blocks` or "
            "`encoder.layers`"
        )
    if not isinstance(blocks, (Sequence, nn.ModuleList, nn.Sequential)):
        raise TypeError(f"{what} must be a sequence of nn.Module blocks, got {type(blocks).__name__}")
    modules = list(blocks)
    if not modules:
        raise ValueError(f"{what} is empty: expected at least one block")
    for index, block in enumerate(modules):
        if not isinstance(block, nn.Module):
            raise TypeError(f"{what}[{index}] must be an nn.Module, got {type(block).__name__}")
    if len({id(block) for block in modules}) != len(modules):
        raise ValueError(f"{what} contains the same module more than once (shared blocks cannot be hooked per layer)")
    return modules


class HookBinding:
    """Base for the objects whose bound methods are registered as hooks; subclasses add the hook methods."""

    def __init__(self, adapter: AttachableAdapter, *, prefix_tokens: int, layout: str) -> None:
        self.adapter = adapter
        self.prefix_tokens = prefix_tokens
        self.layout = layout
        self.handles: list[RemovableHandle] = []

    def reset(self) -> None:
        """Drop any per-forward state (called on removal)."""


class AttachmentHandle:
    """Returned by ``attach``: ``remove()`` takes every hook off the model, restoring it exactly.

    Also a context manager: ``with adapter.attach(blocks): ...`` removes the hooks on exit.
    """

    def __init__(self, binding: HookBinding, description: str) -> None:
        self.binding = binding
        self.description = description
        self.attached = True

    def remove(self) -> None:
        """Remove the hooks (idempotent)."""
        for handle in self.binding.handles:
            handle.remove()
        self.binding.handles.clear()
        self.binding.reset()
        if self.binding.adapter._attachment is self:
            self.binding.adapter._attachment = None
        self.attached = False

    def __enter__(self) -> AttachmentHandle:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.remove()

    def __repr__(self) -> str:
        state = "attached" if self.attached else "removed"
        return f"AttachmentHandle({self.description}, {state})"


class AttachableAdapter(nn.Module):
    """nn.Module base giving an adapter ``attach`` / ``detach`` / ``condition``.

    Subclasses implement ``_make_binding(target, prefix_tokens, layout) -> (binding, description)`` (registering
    their hooks into ``binding.handles``) and ``_pack_condition(*args, **kwargs)`` (validating the condition
    input, returning what the hooks read back with ``_current_condition()``).
    """

    def __init__(self) -> None:
        super().__init__()
        self._condition_stack: list[Any] = []
        self._attachment: AttachmentHandle | None = None

    # -- attaching -------------------------------------------------------------------------------------------
    @property
    def attachment(self) -> AttachmentHandle | None:
        """The live :class:`AttachmentHandle`, or None when not attached."""
        return self._attachment

    def attach(self, target: Any, *, prefix_tokens: int = 0, layout: Layout = "btd") -> AttachmentHandle:
        """Hook this adapter into ``target`` (see the subclass for what target is); returns the removal handle."""
        check_layout(layout, prefix_tokens)
        if self._attachment is not None:
            raise RuntimeError(
                f"{type(self).__name__} is already attached ({self._attachment.description}); "
                "call handle.remove() or adapter.detach() before attaching it again"
            )
        binding, description = self._make_binding(target, prefix_tokens, layout)
        self._attachment = AttachmentHandle(binding, description)
        return self._attachment

    def detach(self) -> None:
        """Remove the hooks of the current attachment, if any."""
        if self._attachment is not None:
            self._attachment.remove()

    def _make_binding(self, target: Any, prefix_tokens: int, layout: str) -> tuple[HookBinding, str]:
        raise NotImplementedError

    # -- conditioning ----------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def condition(self, *args: Any, **kwargs: Any) -> Iterator[None]:
        """Supply the adapter's input to every hooked call made inside the ``with`` block (innermost wins)."""
        packed = self._pack_condition(*args, **kwargs)
        self._condition_stack.append(packed)
        try:
            yield
        finally:
            self._condition_stack.pop()

    def _pack_condition(self, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError

    def _current_condition(self) -> Any:
        if not self._condition_stack:
            name = type(self).__name__
            raise RuntimeError(
                f"{name} is attached to a model that was called outside `{name.lower()}.condition(...)`: "
                f"wrap the call in `with {name.lower()}.condition(...):` or remove the attachment first"
            )
        return self._condition_stack[-1]
