"""Attach/condition machinery shared by GAPA and KHA.

An adapter attaches to someone else's model with forward (pre-)hooks, so the model's code is never edited.
The hooks read the adapter's input (geometry tokens, waypoint hints) from a context manager,
``with adapter.condition(...): model(...)``, and fail loudly when the model is called outside it.

Token layout: hooked blocks see features either batch-first ``"btd"`` ([B, N, D]) or sequence-first ``"tbd"``
([N, B, D]). ``prefix_tokens`` is the number of leading tokens that carry no frame (e.g. a time token), so
frame ``t`` is token ``prefix_tokens + t``.

``attach`` also registers the adapter as a submodule of a host module (by default the hooked block) under a clear
name, so the model's ``train()``/``eval()``, ``.to()``, ``state_dict``, ``parameters()`` (optimisers, DDP) and
``copy.deepcopy`` include it; ``remove()`` unregisters it. Hooks are bound methods of small plain objects
(:class:`HookBinding` subclasses), so a deep copy of the model is attached to its own copy of the adapter, while
``copy.deepcopy(adapter)`` called on the adapter itself gives a detached copy (same weights; the model is not
copied), ready to attach elsewhere.

Concurrency: the condition is state of the adapter, so one attached adapter serves one forward at a time;
``condition`` raises when a second thread enters it while another thread is inside (use one copy per thread).

Checks that cost a host sync (finite hints and geometry) are off unless the adapter's ``check_inputs`` is set
or they run inside ``with debug_checks():``.
"""

from __future__ import annotations

import contextlib
import copy
import threading
from collections.abc import Iterator, Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from mamihoi.adapters._surgery import mark_hooked, unmark_hooked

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


_DEBUG_CHECKS = [False]


@contextlib.contextmanager
def debug_checks(enabled: bool = True) -> Iterator[None]:
    """Inside the block, every adapter checks its inputs (finite hint / geometry) as if ``check_inputs=True``.

    The checks cost one host sync per adapter call (a graph break under ``torch.compile``), which is why they are
    off by default. The switch is process-wide (not per thread); blocks nest and restore the previous setting.
    """
    previous = _DEBUG_CHECKS[0]
    _DEBUG_CHECKS[0] = bool(enabled)
    try:
        yield
    finally:
        _DEBUG_CHECKS[0] = previous


def checks_on(check_inputs: bool) -> bool:
    """Whether an adapter with this ``check_inputs`` flag checks now (its flag, or the :func:`debug_checks` switch)."""
    return check_inputs or _DEBUG_CHECKS[0]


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


_CONTAINERS = (nn.ModuleList, nn.Sequential, nn.ModuleDict)
_CONDITION_LOCK = threading.Lock()  # guards check-and-enter of every adapter's condition (held for microseconds)


class HookBinding:
    """Base for the objects whose bound methods are registered as hooks; subclasses add the hook methods."""

    def __init__(self, adapter: AttachableAdapter, *, prefix_tokens: int, layout: str) -> None:
        self.adapter = adapter
        self.prefix_tokens = prefix_tokens
        self.layout = layout
        self.handles: list[RemovableHandle] = []
        self.hooked: list[nn.Module] = []
        self.host: nn.Module | None = None
        self.name = ""

    def forward_hook(self, module: nn.Module, hook: Any, *, prepend: bool = False) -> None:
        """Register a with-kwargs forward hook on ``module`` and mark its class (see ``_surgery.mark_hooked``)."""
        self.handles.append(module.register_forward_hook(hook, with_kwargs=True, prepend=prepend))
        self._mark(module)

    def forward_pre_hook(self, module: nn.Module, hook: Any) -> None:
        self.handles.append(module.register_forward_pre_hook(hook, with_kwargs=True))
        self._mark(module)

    def _mark(self, module: nn.Module) -> None:
        mark_hooked(module)
        self.hooked.append(module)

    def reset(self) -> None:
        """Drop any per-forward state (called on removal)."""


class AttachmentHandle:
    """Returned by ``attach``: ``remove()`` takes every hook off the model and unregisters the adapter from its host,
    restoring the model exactly.

    Also a context manager: ``with adapter.attach(blocks): ...`` removes the hooks on exit.
    """

    def __init__(self, binding: HookBinding, description: str) -> None:
        self.binding = binding
        self.description = description
        self.attached = True

    def remove(self) -> None:
        """Remove the hooks and the registration (idempotent)."""
        binding = self.binding
        for handle in binding.handles:
            handle.remove()
        binding.handles.clear()
        for module in binding.hooked:
            unmark_hooked(module)
        binding.hooked.clear()
        if binding.host is not None and binding.host._modules.get(binding.name) is binding.adapter:
            del binding.host._modules[binding.name]
        binding.host = None
        binding.reset()
        if binding.adapter._attachment is self:
            binding.adapter._attachment = None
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

    Subclasses implement ``_make_binding(target, prefix_tokens, layout, **options) -> (binding, description,
    default_host)``
    (registering their hooks through ``binding.forward_hook`` / ``forward_pre_hook``) and
    ``_pack_condition(*args, **kwargs)`` (validating the condition input, returning what the hooks read back with
    ``_current_condition()``).
    """

    default_name = "adapter"

    def __init__(self) -> None:
        super().__init__()
        self._condition_stack: list[Any] = []
        self._condition_thread: int | None = None
        self._attachment: AttachmentHandle | None = None

    # -- attaching -------------------------------------------------------------------------------------------
    @property
    def attachment(self) -> AttachmentHandle | None:
        """The live :class:`AttachmentHandle`, or None when not attached."""
        return self._attachment

    def attach(self, target: Any, *, prefix_tokens: int = 0, layout: Layout = "btd", host: nn.Module | None = None,
               name: str | None = None, **options: Any) -> AttachmentHandle:
        """Hook this adapter into ``target`` (see the subclass) and register it as ``host.<name>``.

        ``host`` defaults to the hooked block (GAPA) or the first block (KHA); ``name`` to the class's
        ``default_name`` ("gapa", "kha"); ``options`` are the subclass's own (KHA: ``inject_into``).
        Returns the removal handle.
        """
        check_layout(layout, prefix_tokens)
        if self._attachment is not None:
            raise RuntimeError(
                f"{type(self).__name__} is already attached ({self._attachment.description}); "
                "call handle.remove() or adapter.detach() before attaching it again"
            )
        binding, description, default_host = self._make_binding(target, prefix_tokens, layout, **options)
        try:
            host = default_host if host is None else host
            name = self.default_name if name is None else name
            self._check_host(host, name)
            host.add_module(name, self)
        except Exception:
            AttachmentHandle(binding, description).remove()  # a failed attach leaves nothing behind
            raise
        binding.host, binding.name = host, name
        self._attachment = AttachmentHandle(binding, f"{description}, registered as {type(host).__name__}.{name}")
        return self._attachment

    def _check_host(self, host: Any, name: Any) -> None:
        what = type(self).__name__
        if not isinstance(host, nn.Module):
            raise TypeError(f"{what}.attach: host must be an nn.Module, got {type(host).__name__}")
        if isinstance(host, _CONTAINERS):
            raise ValueError(
                f"{what}.attach: cannot register the adapter inside the container {type(host).__name__} (its "
                "children are its items); pass host=<the model or one of its blocks>"
            )
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{what}.attach: name must be a Python identifier, got {name!r}")
        if hasattr(host, name):
            raise ValueError(
                f"{what}.attach: the host {type(host).__name__} already has an attribute {name!r}; pass name=..."
            )
        if any(module is host for module in self.modules()):
            raise ValueError(f"{what}.attach: the host {type(host).__name__} is part of the adapter itself")

    def detach(self) -> None:
        """Remove the hooks and the registration of the current attachment, if any."""
        if self._attachment is not None:
            self._attachment.remove()

    def _make_binding(self, target: Any, prefix_tokens: int, layout: str,
                      **options: Any) -> tuple[HookBinding, str, nn.Module]:
        raise NotImplementedError

    def __deepcopy__(self, memo: dict[int, Any]) -> AttachableAdapter:
        """A copy of this module; detached when the adapter itself is what ``copy.deepcopy`` was called on.

        Reached from a model being copied (its host or its hooked blocks), the copy stays attached to the copy
        of the model. Called on the adapter alone, the copy leaves the attachment (and the model behind it)
        out: copying an adapter should not copy the model it happens to be attached to.
        """
        if not memo and self._attachment is not None:  # empty memo: the top-level object of this deepcopy
            memo[id(self._attachment)] = None
        clone = type(self).__new__(type(self))
        memo[id(self)] = clone
        clone.__setstate__(copy.deepcopy(self.__dict__, memo))
        return clone

    # -- conditioning ----------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def condition(self, *args: Any, **kwargs: Any) -> Iterator[None]:
        """Supply the adapter's input to every hooked call made inside the ``with`` block (innermost wins).

        One thread at a time: entering from a second thread while another one is inside raises RuntimeError
        (not checked in code that ``torch.compile`` traces, where the thread bookkeeping would break the graph).
        """
        packed = self._pack_condition(*args, **kwargs)
        if torch.compiler.is_compiling():
            self._condition_stack.append(packed)
            try:
                yield
            finally:
                self._condition_stack.pop()
            return
        me = threading.get_ident()
        with _CONDITION_LOCK:
            owner = getattr(self, "_condition_thread", None)  # absent in adapters pickled before it existed
            if self._condition_stack and owner != me:
                name = type(self).__name__
                raise RuntimeError(
                    f"{name}.condition entered from thread {me} while thread {owner} is inside "
                    f"it: one attached {name} serves one forward at a time; give each thread its own copy, "
                    "copy.deepcopy(model) (the adapter is registered in the model)"
                )
            self._condition_thread = me
            self._condition_stack.append(packed)
        try:
            yield
        finally:
            with _CONDITION_LOCK:
                self._condition_stack.pop()
                if not self._condition_stack:
                    self._condition_thread = None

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
