"""What attaching does to the host model besides hooks: class marking, hook-free copies, nested-tensor unpacking.

- ``mark_hooked`` / ``unmark_hooked``: a module that carries an adapter hook gets a subclass of its own class
  (same name, ``isinstance`` unchanged; the trick ``torch.nn.utils.parametrize`` uses). ``torch.compile`` guards
  on module types but not on hook dicts, so the new type makes a model compiled before ``attach`` recompile with
  the hooks, and the restored type after ``remove`` finds the plain compiled code again.
- ``hook_free_deepcopy``: a deep copy of a block without any hook of any submodule and without adapters that are
  registered inside it (what KHA's trainable copy needs).
- ``unnest`` / ``renest``: ``nn.TransformerEncoder`` in eval mode without gradients, given a
  ``src_key_padding_mask``, passes its layers nested tensors; the hooks work on the padded form.
"""

from __future__ import annotations

import copy
import copyreg
from collections import OrderedDict
from typing import Any

import torch
from torch import Tensor, nn

HOOK_DICTS: tuple[str, ...] = (
    "_forward_hooks", "_forward_hooks_with_kwargs", "_forward_hooks_always_called", "_forward_pre_hooks",
    "_forward_pre_hooks_with_kwargs", "_backward_hooks", "_backward_pre_hooks", "_state_dict_hooks",
    "_state_dict_pre_hooks", "_load_state_dict_pre_hooks", "_load_state_dict_post_hooks",
)
_COUNT = "_mamihoi_adapter_hooks"  # per-module number of attachments hooking it (travels with copies)
_ADAPTED: dict[type, type] = {}


def base_class(module: nn.Module) -> type:
    """The module's own class, seen through the marking subclass."""
    return getattr(type(module), "_mamihoi_base_class", type(module))


def _adapted_class(base: type) -> type:
    adapted = _ADAPTED.get(base)
    if adapted is None:
        adapted = type(base.__name__, (base,), {"_mamihoi_base_class": base, "__reduce_ex__": _reduce_adapted,
                                                "__module__": base.__module__, "__qualname__": base.__qualname__})
        _ADAPTED[base] = adapted
    return adapted


def _new_adapted(base: type, *args: Any) -> nn.Module:
    adapted = _adapted_class(base)
    return adapted.__new__(adapted, *args)


def _reduce_adapted(self: nn.Module, protocol: int) -> Any:
    # pickle / deepcopy: name the base class (importable) and rebuild the marking subclass on load.
    reduced = super(type(self), self).__reduce_ex__(protocol)
    if isinstance(reduced, tuple) and reduced[0] is copyreg.__newobj__ and reduced[1][0] is type(self):
        return (_new_adapted, (base_class(self), *reduced[1][1:]), *reduced[2:])
    return reduced


def mark_hooked(module: nn.Module) -> None:
    """Give ``module`` the marking subclass (counted: several attachments may hook one module)."""
    count = module.__dict__.get(_COUNT, 0)
    if count == 0:
        module.__class__ = _adapted_class(base_class(module))
    module.__dict__[_COUNT] = count + 1


def unmark_hooked(module: nn.Module) -> None:
    """Undo one :func:`mark_hooked`; the last one restores the module's own class."""
    count = module.__dict__.get(_COUNT, 0) - 1
    if count <= 0:
        module.__dict__.pop(_COUNT, None)
        module.__class__ = base_class(module)
    else:
        module.__dict__[_COUNT] = count


def own_parameters(module: nn.Module) -> list[nn.Parameter]:
    """Parameters of ``module`` outside the adapters registered inside it."""
    from mamihoi.adapters._hooks import AttachableAdapter

    inside = {id(p) for m in module.modules() if isinstance(m, AttachableAdapter) for p in m.parameters()}
    return [p for p in module.parameters() if id(p) not in inside]


def hook_free_deepcopy(module: nn.Module) -> tuple[nn.Module, list[str]]:
    """Deep-copy ``module`` without hooks (of every submodule) and without registered adapters.

    Returns the copy and a description of each dropped hook that no adapter put there (e.g. a user's probe),
    so the caller can tell the user. The hooks and adapters are never traversed, so nothing of them is copied.
    """
    from mamihoi.adapters._hooks import AttachableAdapter, HookBinding

    memo: dict[int, Any] = {}
    dropped_adapters: list[tuple[str, str]] = []
    foreign: list[str] = []
    for path, sub in module.named_modules(remove_duplicate=False):
        for attr in HOOK_DICTS:
            hooks = sub.__dict__.get(attr)
            if hooks is None:
                continue
            for hook in hooks.values():
                owner = getattr(hook, "__self__", None) or getattr(hook, "binding", None)
                if not isinstance(owner, HookBinding) and attr not in ("_forward_hooks_with_kwargs",
                                                                       "_forward_pre_hooks_with_kwargs",
                                                                       "_forward_hooks_always_called"):
                    foreign.append(f"{path or '<block>'}.{attr[1:]}: {getattr(hook, '__name__', repr(hook))}")
            memo[id(hooks)] = OrderedDict()
        for name, child in sub._modules.items():
            if isinstance(child, AttachableAdapter):
                memo[id(child)] = None
                dropped_adapters.append((path, name))
    clone = copy.deepcopy(module, memo)
    for path, name in dropped_adapters:
        clone.get_submodule(path)._modules.pop(name, None)
    for sub in clone.modules():
        if _COUNT in sub.__dict__:
            del sub.__dict__[_COUNT]
            sub.__class__ = base_class(sub)
    return clone, foreign


def unnest(tokens: Tensor) -> tuple[Tensor, Tensor | None]:
    """A nested [B, ragged N, D] tensor -> (padded [B, N_max, D] with zeros, valid [B, N_max] bool); a dense
    tensor -> (itself, None)."""
    if not tokens.is_nested:
        return tokens, None
    lengths = tokens._nested_tensor_size()[:, 0].to(tokens.device)  # private, as nn.TransformerEncoder's own use
    padded = tokens.to_padded_tensor(0.0)
    valid = torch.arange(padded.shape[1], device=padded.device) < lengths[:, None]
    return padded, valid


def renest(padded: Tensor, valid: Tensor | None) -> Tensor:
    """Inverse of :func:`unnest` (the valid tokens of padded [B, N_max, D] as a nested tensor)."""
    if valid is None:
        return padded
    return torch._nested_tensor_from_mask(padded, valid, mask_check=False)
