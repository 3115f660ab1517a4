"""KHA's hooks: the copy branch run block by block inside the main stack's forward (see ``KHA.attach``).

A pre-hook on main block 0 builds the copy stack's input. Residual l is added either by a forward hook on main
block l (its output) or, with ``inject_into``, by a forward hook on a submodule of block l, with block l's call
kept by a pre-hook on it. Copy block l is called as main block l was, with the copy's tokens in place of the main
tokens (:class:`~mamihoi.adapters.tokens.TokenSlot`); of its output only the tokens are kept. The hooks check that
the blocks run in order, once each per forward.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from torch import Tensor, nn

from mamihoi.adapters._hooks import HookBinding, module_sequence
from mamihoi.adapters._surgery import renest, unnest
from mamihoi.adapters.tokens import Tokens, TokenSlot

if TYPE_CHECKING:
    from mamihoi.adapters.kha import KHA


def injection_points(main: list[nn.Module], inject_into: str | Sequence[nn.Module] | None) -> list[nn.Module] | None:
    """The submodule of each main block whose output receives the residual (None: the blocks' outputs)."""
    if inject_into is None:
        return None
    if isinstance(inject_into, str):
        points = []
        for index, block in enumerate(main):
            try:
                points.append(block.get_submodule(inject_into))
            except AttributeError:
                raise ValueError(f"KHA.attach(inject_into={inject_into!r}): block {index} "
                                 f"({type(block).__name__}) has no submodule {inject_into!r}") from None
    else:
        points = module_sequence(inject_into, what="KHA.attach(inject_into)")
    if len(points) != len(main):
        raise ValueError(f"KHA.attach: inject_into has {len(points)} modules for {len(main)} blocks")
    for index, (block, point) in enumerate(zip(main, points)):
        if point is block:
            raise ValueError(f"KHA.attach: inject_into[{index}] is block {index} itself; leave inject_into=None to "
                             "add the residual to the block's output")
        if not any(module is point for module in block.modules()):
            raise ValueError(f"KHA.attach: inject_into[{index}] ({type(point).__name__}) is not a submodule of "
                             f"block {index} ({type(block).__name__})")
    return points


def run_copy_block(block: nn.Module, slot: TokenSlot, args: tuple, kwargs: dict, state: Tensor) -> Tensor:
    """Call copy block ``block`` with ``args`` / ``kwargs`` (holding ``state`` as its tokens); its output tokens, which
    must have the shape of ``state`` (the copy's other outputs are discarded)."""
    tokens, where = slot.read_output(block(*args, **kwargs))
    if tokens.shape != state.shape:
        raise ValueError(f"{slot.what} ({slot.block_name}) returned tokens of shape {tuple(tokens.shape)} "
                         f"({slot.describe(where)}) for tokens of shape {tuple(state.shape)}; if those are not the "
                         "tokens, pass tokens=Tokens(out=<the index, key or attribute of the tokens>)")
    return tokens


@dataclass
class _CopyRun:
    """Copy-branch state inside one forward of the hooked stack."""

    state: Tensor
    next_block: int
    scale: float | None
    valid: Tensor | None  # [B, N_max] valid tokens when the main stack runs on nested tensors, else None
    block_call: tuple[tuple, dict] | None = None  # inject_into: the running main block's call (args, kwargs)
    injected: bool = False  # inject_into: the residual of the running block went in


class KHABinding(HookBinding):
    adapter: KHA

    def __init__(self, adapter: KHA, main: list[nn.Module], *, prefix_tokens: int, layout: str,
                 points: list[nn.Module] | None, tokens: Tokens) -> None:
        super().__init__(adapter, prefix_tokens=prefix_tokens, layout=layout)
        self.points = points
        self.main_slots = [TokenSlot(tokens, block, what=f"KHA: main block {i}") for i, block in enumerate(main)]
        self.copy_slots = [TokenSlot(tokens, block, what=f"KHA: copy block {i}")
                           for i, block in enumerate(adapter.blocks)]
        # an injection point returns the tokens themselves or holds them first (e.g. attention's (out, weights))
        self.point_slots = None if points is None else [
            TokenSlot(Tokens(), point, what=f"KHA: the injection point of main block {i}")
            for i, point in enumerate(points)]
        self.run: _CopyRun | None = None

    def reset(self) -> None:
        self.run = None

    def before_stack(self, module: nn.Module, args: tuple, kwargs: dict) -> None:
        hint, scale, copy_input = self.adapter._current_condition()
        stack_input, valid = unnest(self.main_slots[0].read_input(args, kwargs))
        if valid is not None:
            if self.points is not None:
                raise RuntimeError(
                    "KHA attached with inject_into received nested tensors (nn.TransformerEncoder's padding fast "
                    "path, whose fused layers skip the submodules): build it with enable_nested_tensor=False"
                )
            # nn.TransformerEncoder's padding fast path: tokens past the longest sequence are cut off.
            hint = hint[:, : max(stack_input.shape[1] - self.prefix_tokens, 0)]
            if copy_input is not None:
                copy_input = copy_input[:, : stack_input.shape[1]]  # nested tensors are batch-first
        if copy_input is not None:
            if copy_input.shape != stack_input.shape:
                raise ValueError(f"KHA.condition: copy_input has shape {tuple(copy_input.shape)} but main block 0's "
                                 f"input has {tuple(stack_input.shape)} (layout={self.layout!r})")
            stack_input = copy_input
        state = self.adapter.copy_stack_input(stack_input, hint, prefix_tokens=self.prefix_tokens,
                                              layout=self.layout)
        self.run = _CopyRun(state=state, next_block=0, scale=scale, valid=valid)

    def _expect(self, index: int) -> _CopyRun:
        run = self.run
        if run is None or run.next_block != index:
            expected = "block 0" if run is None else f"block {run.next_block}"
            raise RuntimeError(f"KHA: main block {index} ran when {expected} was expected; the hooked blocks must "
                               "be called in order, once each per forward")
        return run

    def before_block(self, index: int, module: nn.Module, args: tuple, kwargs: dict) -> None:
        """inject_into: keep main block ``index``'s call for its copy block."""
        run = self._expect(index)
        run.block_call, run.injected = (args, kwargs), False

    def at_injection(self, index: int, module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Any:
        """inject_into: run copy block ``index`` and add its residual to the injection point's output.

        Only while main block ``index`` runs in the hooked stack: a call from anywhere else is left alone."""
        run = self.run
        if run is None or run.block_call is None or run.next_block != index:
            return None
        if run.injected:
            raise RuntimeError(f"KHA: the injection point of block {index} ({type(module).__name__}) ran a second "
                               "time in one call of its block; inject_into modules must run once per block call")
        run.injected = True
        assert self.point_slots is not None
        return self._add_residual(index, module, output, *run.block_call, out_slot=self.point_slots[index])

    def after_block(self, index: int, module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Any:
        run = self._expect(index)
        result = None  # None: the output stays as it is
        if self.points is None:
            result = self._add_residual(index, module, output, args, kwargs, out_slot=self.main_slots[index])
        elif not run.injected:
            raise RuntimeError(
                f"KHA: main block {index} ({type(module).__name__}) returned without calling its injection point "
                f"{type(self.points[index]).__name__} (fused inference paths skip submodules)"
            )
        run.next_block, run.block_call = index + 1, None
        if run.next_block == len(self.adapter.blocks):
            self.run = None  # free the copy's activations reference
        return result

    def _add_residual(self, index: int, module: nn.Module, output: Any, args: tuple, kwargs: dict, *,
                      out_slot: TokenSlot) -> Any:
        """Run copy block ``index`` as main block ``index`` was called (``args``, ``kwargs``), with the copy's
        tokens; return ``output`` with its residual added to the tokens (``out_slot`` finds them in ``output``)."""
        run = self.run
        assert run is not None
        tokens, where = out_slot.read_output(output)
        args, kwargs = self.main_slots[index].replace_input(args, kwargs, run.state)
        if run.valid is not None:  # the copy runs padded, masked as the nested main stack
            kwargs = {**kwargs, "src_key_padding_mask": ~run.valid}
        run.state = run_copy_block(self.adapter.blocks[index], self.copy_slots[index], args, kwargs, run.state)
        residual = renest(self.adapter.residual(index, run.state, scale=run.scale), run.valid)
        if not tokens.is_nested and residual.shape != tokens.shape:
            what = (f"main block {index} ({type(module).__name__})" if self.points is None
                    else f"the injection point {type(module).__name__} of main block {index}")
            raise ValueError(f"KHA: copy block {index} residual {tuple(residual.shape)} does not match the tokens "
                             f"{tuple(tokens.shape)} in {out_slot.describe(where)} of {what}; if those are not the "
                             "tokens, pass tokens=Tokens(out=<the index, key or attribute of the tokens>)")
        return out_slot.replace_output(output, where, tokens + residual.to(tokens.dtype))


class Hook:
    """Picklable/deep-copyable hook of main block ``index``: calls ``binding.<method>(index, *hook_args)``."""

    def __init__(self, binding: KHABinding, method: str, index: int) -> None:
        self.binding, self.method, self.index = binding, method, index

    def __call__(self, *args: Any) -> Any:
        return getattr(self.binding, self.method)(self.index, *args)
