"""KHA's hooks: the copy branch run block by block inside the main stack's forward (see ``KHA.attach``).

A pre-hook on main block 0 builds the copy stack's input. Residual l is added either by a forward hook on main
block l (its output) or, with ``inject_into``, by a forward hook on a submodule of block l, with block l's other
arguments kept by a pre-hook on it. The hooks check that the blocks run in order, once each per forward.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from torch import Tensor, nn

from mamihoi.adapters._hooks import HookBinding, module_sequence
from mamihoi.adapters._surgery import renest, unnest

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


def block_tensor(output: Any, index: int) -> Tensor:
    if not isinstance(output, Tensor):
        raise TypeError(f"KHA: copy block {index} returned {type(output).__name__}; blocks must return a tensor")
    return output


@dataclass
class _CopyRun:
    """Copy-branch state inside one forward of the hooked stack."""

    state: Tensor
    next_block: int
    scale: float | None
    valid: Tensor | None  # [B, N_max] valid tokens when the main stack runs on nested tensors, else None
    block_call: tuple[tuple, dict] | None = None  # inject_into: the running main block's other arguments
    injected: bool = False  # inject_into: the residual of the running block went in


class KHABinding(HookBinding):
    adapter: KHA

    def __init__(self, adapter: KHA, *, prefix_tokens: int, layout: str, points: list[nn.Module] | None) -> None:
        super().__init__(adapter, prefix_tokens=prefix_tokens, layout=layout)
        self.points = points
        self.run: _CopyRun | None = None

    def reset(self) -> None:
        self.run = None

    def before_stack(self, module: nn.Module, args: tuple, kwargs: dict) -> None:
        hint, scale, copy_input = self.adapter._current_condition()
        if not args or not isinstance(args[0], Tensor):
            raise TypeError(
                f"KHA: main block 0 ({type(module).__name__}) must receive its input tensor as the first "
                "positional argument"
            )
        stack_input, valid = unnest(args[0])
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
        """inject_into: keep main block ``index``'s other arguments for its copy block."""
        run = self._expect(index)
        run.block_call, run.injected = (args[1:], kwargs), False

    def at_injection(self, index: int, module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Tensor | None:
        """inject_into: run copy block ``index`` and add its residual to the injection point's output.

        Only while main block ``index`` runs in the hooked stack: a call from anywhere else is left alone."""
        run = self.run
        if run is None or run.block_call is None or run.next_block != index:
            return None
        if run.injected:
            raise RuntimeError(f"KHA: the injection point of block {index} ({type(module).__name__}) ran a second "
                               "time in one call of its block; inject_into modules must run once per block call")
        run.injected = True
        return self._add_residual(index, module, output, *run.block_call)

    def after_block(self, index: int, module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Tensor | None:
        run = self._expect(index)
        result = None  # None: the output stays as it is
        if self.points is None:
            result = self._add_residual(index, module, output, args[1:], kwargs)
        elif not run.injected:
            raise RuntimeError(
                f"KHA: main block {index} ({type(module).__name__}) returned without calling its injection point "
                f"{type(self.points[index]).__name__} (fused inference paths skip submodules)"
            )
        run.next_block, run.block_call = index + 1, None
        if run.next_block == len(self.adapter.blocks):
            self.run = None  # free the copy's activations reference
        return result

    def _add_residual(self, index: int, module: nn.Module, output: Any, extra: tuple, kwargs: dict) -> Tensor:
        """Run copy block ``index`` with the main block's other arguments; return ``output`` + its residual."""
        run = self.run
        assert run is not None
        what = (f"main block {index} ({type(module).__name__})" if self.points is None
                else f"the injection point {type(module).__name__} of main block {index}")
        if not isinstance(output, Tensor):
            raise TypeError(f"KHA: {what} returned {type(output).__name__}; a tensor is required")
        if run.valid is not None:  # the copy runs padded, masked as the nested main stack
            kwargs = {**kwargs, "src_key_padding_mask": ~run.valid}
        run.state = block_tensor(self.adapter.blocks[index](run.state, *extra, **kwargs), index)
        residual = renest(self.adapter.residual(index, run.state, scale=run.scale), run.valid)
        if not output.is_nested and residual.shape != output.shape:
            raise ValueError(f"KHA: copy block {index} residual {tuple(residual.shape)} does not match the output "
                             f"{tuple(output.shape)} of {what}")
        return output + residual.to(output.dtype)


class Hook:
    """Picklable/deep-copyable hook of main block ``index``: calls ``binding.<method>(index, *hook_args)``."""

    def __init__(self, binding: KHABinding, method: str, index: int) -> None:
        self.binding, self.method, self.index = binding, method, index

    def __call__(self, *args: Any) -> Any:
        return getattr(self.binding, self.method)(self.index, *args)
