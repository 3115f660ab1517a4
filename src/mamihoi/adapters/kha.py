"""KHA: the Kinematic Harmony Adapter (MaMi-HOI, Sec. 3.3, Eq. 6).

A ControlNet-style trainable copy of a stack of transformer blocks. The copy stack's input is the main stack's
input plus a per-token embedding of the hint (the waypoint condition), added on frame tokens only; the output of
copy block l passes a zero-initialised Linear(dim, dim) and, times ``scale``, is added to main block l's output:

    h_0 = x_0 + [0_prefix ; hint_encoder(hint)]          h_{l+1} = copy_l(h_l, *block_args, **block_kwargs)
    F_main^(l) <- F_main^(l) + scale * Z_l(h_{l+1})                                                   (Eq. 6)

The copy starts from the given blocks' current weights (so a trained DiT gives a trained copy), and the copy
branch does not read the main branch after its input, so all residuals can be computed up front
(``kha(x_0, hint, *block_args)``) or block by block through hooks (``kha.attach(blocks)``). The timestep reaches
the copy through the blocks' own inputs (adaLN conditioning ``c``, or a time token among the prefix tokens).
Unlike the released code, which used the hint embedding of frame 0 only, every frame's hint is used.

Two attach options cover the released MaMi-HOI layout on any DiT: ``attach(blocks, inject_into="attn_norm")``
adds residual l inside main block l, to the output of the named submodule (after attention, before the
feed-forward), and ``condition(hint, copy_input=x)`` gives the copy its own input ``x`` in place of ``x_0``
(the release's own input projection, and a time token carrying the waypoint embedding).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from mamihoi.adapters._hooks import (
    AttachableAdapter,
    AttachmentHandle,
    HookBinding,
    check_finite,
    check_layout,
    checks_on,
    frame_count,
    from_batch_first,
    module_sequence,
    to_batch_first,
)
from mamihoi.adapters._kha_binding import Hook, KHABinding, injection_points, run_copy_block
from mamihoi.adapters._surgery import base_class, hook_free_deepcopy, own_parameters
from mamihoi.adapters.tokens import Tokens, TokenSlot

#: default conditioning scale of every residual (``KHA(...)``, ``KHA.from_blocks(...)``, ``KHAOptions.scale``)
KHA_SCALE = 1.0


def _infer_width(block: nn.Module) -> int | None:
    """The token width of a transformer block: an attention's embed_dim, else its first 1-D LayerNorm."""
    for module in block.modules():
        if isinstance(module, nn.MultiheadAttention):
            return module.embed_dim
    for module in block.modules():
        if isinstance(module, nn.LayerNorm) and len(module.normalized_shape) == 1:
            return module.normalized_shape[0]
    return None


def _reinitialise(block: nn.Module) -> list[str]:
    """Call reset_parameters (or MultiheadAttention's _reset_parameters) throughout; return names left as copied."""
    reset: set[int] = set()
    for module in block.modules():
        method = getattr(module, "reset_parameters", None) or getattr(module, "_reset_parameters", None)
        if callable(method):
            method()
            reset.update(id(p) for p in module.parameters(recurse=False))
    return [name for name, p in block.named_parameters() if id(p) not in reset]


class KHA(AttachableAdapter):
    """Kinematic Harmony Adapter: a trainable copy of transformer blocks, injected through zero linears.

    Build it with :meth:`from_blocks`. Args (of the constructor, which takes the already-copied blocks):
        copy_blocks: the trainable copy, one per main block.
        dim: token width of the blocks.
        hint_dim: feature size of the hint (e.g. 220 for the masked waypoint condition).
        hint_hidden: hidden width of the hint encoder (hint_dim -> hint_hidden -> ReLU -> dim); None: dim.
        scale: conditioning scale multiplying every residual (a float attribute; also settable per
            ``condition(..., scale=...)`` and per ``forward(..., scale=...)``).
        check_inputs: check that the hint is finite (one host sync per call; off by default, and on for every
            adapter inside ``with mamihoi.adapters.debug_checks():``).

    Identity at init: the zero linears make every residual exactly zero, so the attached model's output is the
    plain model's bit for bit in eval mode, and in train mode only when the blocks draw no random numbers
    (dropout 0). With dropout, the copy block l runs between main blocks l and l + 1 (with ``inject_into``: inside
    main block l, at the injection point) and draws its own dropout masks, which shifts the masks drawn after it:
    same distribution, other numbers.
    """

    default_name = "kha"

    def __init__(
        self,
        copy_blocks: nn.ModuleList,
        *,
        dim: int,
        hint_dim: int,
        hint_hidden: int | None = None,
        scale: float = KHA_SCALE,
        check_inputs: bool = False,
    ) -> None:
        super().__init__()
        for name, value in (("dim", dim), ("hint_dim", hint_dim), ("hint_hidden", hint_hidden or dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"KHA: {name} must be a positive int, got {value!r}")
        self.blocks = nn.ModuleList(module_sequence(copy_blocks, what="KHA copy_blocks"))
        self.dim, self.hint_dim = dim, hint_dim
        self.scale = float(scale)
        self.check_inputs = check_inputs
        reference = next(self.blocks.parameters(), None)
        factory = {"device": reference.device, "dtype": reference.dtype} if reference is not None else {}
        hidden = hint_hidden or dim
        self.hint_encoder = nn.Sequential(
            nn.Linear(hint_dim, hidden, **factory), nn.ReLU(), nn.Linear(hidden, dim, **factory)
        )
        self.zero_linears = nn.ModuleList(nn.Linear(dim, dim, **factory) for _ in self.blocks)
        for linear in self.zero_linears:
            nn.init.zeros_(linear.weight)
            nn.init.zeros_(linear.bias)

    @classmethod
    def from_blocks(
        cls,
        blocks: Any,
        *,
        hint_dim: int,
        copy_weights: bool = True,
        hint_hidden: int | None = None,
        dim: int | None = None,
        scale: float = KHA_SCALE,
        check_inputs: bool = False,
    ) -> KHA:
        """Build a KHA whose copy mirrors ``blocks`` (nn.ModuleList / nn.Sequential / list of blocks).

        Args:
            blocks: the main stack's transformer blocks; left untouched. The copy carries none of their hooks
                (forward, pre-forward, backward, state-dict; a warning names any that no adapter put there) and
                none of the adapters attached to them.
            hint_dim: hint feature size.
            copy_weights: start the copy from the blocks' current weights (True), or re-initialise it with each
                submodule's ``reset_parameters`` (False; parameters of modules without one stay copied, with a
                warning).
            hint_hidden: hidden width of the hint encoder; None: dim.
            dim: token width; None infers it from the first block (MultiheadAttention.embed_dim, else its first
                LayerNorm).
            scale: conditioning scale.
            check_inputs: check that the hint is finite.
        """
        modules = module_sequence(blocks, what="KHA.from_blocks(blocks)")
        if dim is None:
            dim = _infer_width(modules[0])
            if dim is None:
                raise ValueError(
                    f"KHA.from_blocks: cannot infer the token width of {type(modules[0]).__name__} "
                    "(no MultiheadAttention or LayerNorm inside); pass dim=..."
                )
        copies = []
        for index, block in enumerate(modules):
            clone, foreign = hook_free_deepcopy(block)
            if foreign:
                warnings.warn(f"KHA.from_blocks: the copy of block {index} does not carry its hooks {foreign}",
                              stacklevel=2)
            copies.append(clone)
        for index, block in enumerate(copies):
            block.requires_grad_(True)
            if not copy_weights:
                left = _reinitialise(block)
                if left:
                    warnings.warn(
                        f"KHA.from_blocks(copy_weights=False): block {index} parameters {left} have no "
                        "reset_parameters and keep the copied values",
                        stacklevel=2,
                    )
        return cls(nn.ModuleList(copies), dim=dim, hint_dim=hint_dim, hint_hidden=hint_hidden, scale=scale,
                   check_inputs=check_inputs)

    # -- the module ----------------------------------------------------------------------------------------------
    def copy_stack_input(self, stack_input: Tensor, hint: Tensor, *, prefix_tokens: int = 0,
                         layout: str = "btd") -> Tensor:
        """h_0 = stack_input + hint_encoder(hint) on frame tokens (prefix tokens unchanged).

        Args:
            stack_input: the main stack's input, [B, N, dim] ("btd") or [N, B, dim] ("tbd").
            hint: [B, N - prefix_tokens, hint_dim], one hint per frame token.
        Returns:
            h_0 in stack_input's layout and dtype.
        """
        check_layout(layout, prefix_tokens)
        tokens = to_batch_first(stack_input, layout, what="KHA: the stack input")
        frames = frame_count(tokens, prefix_tokens, what="KHA: the stack input")
        if tokens.shape[-1] != self.dim:
            raise ValueError(
                f"KHA(dim={self.dim}): the stack input has {tokens.shape[-1]} features "
                f"(shape {tuple(stack_input.shape)}, layout={layout!r})"
            )
        if not isinstance(hint, Tensor) or hint.dim() != 3:
            got = tuple(hint.shape) if isinstance(hint, Tensor) else type(hint).__name__
            raise ValueError(f"KHA: hint must have rank 3, [B, frames, hint_dim={self.hint_dim}], got {got}")
        if hint.shape[0] != tokens.shape[0]:
            raise ValueError(f"KHA: hint batch size {hint.shape[0]} does not match the blocks' batch size "
                             f"{tokens.shape[0]}")
        if hint.shape[1] != frames:
            raise ValueError(
                f"KHA: hint has {hint.shape[1]} tokens but the blocks see {frames} frame tokens "
                f"({tokens.shape[1]} tokens - prefix_tokens={prefix_tokens})"
            )
        if hint.shape[2] != self.hint_dim:
            raise ValueError(f"KHA: hint has {hint.shape[2]} features, expected hint_dim={self.hint_dim}")
        if checks_on(self.check_inputs):
            check_finite(hint, what="KHA: hint")
        embedding = self.hint_encoder(hint).to(tokens.dtype)  # [B, frames, dim]
        if prefix_tokens:
            embedding = torch.cat([embedding.new_zeros(tokens.shape[0], prefix_tokens, self.dim), embedding], dim=1)
        return from_batch_first(tokens + embedding, layout)

    def residual(self, index: int, copy_output: Tensor, *, scale: float | None = None) -> Tensor:
        """scale * Z_index(copy_output): what is added to main block ``index``'s output (same shape)."""
        factor = self.scale if scale is None else float(scale)
        return self.zero_linears[index](copy_output) * factor

    def forward(
        self,
        stack_input: Tensor,
        hint: Tensor,
        *block_args: Any,
        prefix_tokens: int = 0,
        layout: str = "btd",
        scale: float | None = None,
        tokens: Tokens = Tokens(),
        **block_kwargs: Any,
    ) -> list[Tensor]:
        """Run the copy stack; return one residual per block (scaled, through its zero linear).

        Args:
            stack_input: the main stack's input (what main block 0 receives), layout as given.
            hint: [B, N - prefix_tokens, hint_dim].
            *block_args, **block_kwargs: the other arguments every main block receives (adaLN ``c``, masks...);
                the names ``prefix_tokens``, ``layout``, ``scale`` and ``tokens`` are taken by this method.
            tokens: where the blocks take and return their tokens (:class:`~mamihoi.adapters.Tokens`): the copy's
                tokens go in at ``tokens.arg`` among ``block_args`` / ``block_kwargs``, and only the output's
                tokens are kept.
        Returns:
            residuals[l], the same shape as stack_input, to add to main block l's output.
        """
        state = self.copy_stack_input(stack_input, hint, prefix_tokens=prefix_tokens, layout=layout)
        residuals = []
        for index, block in enumerate(self.blocks):
            slot = TokenSlot(tokens, block, what=f"KHA: copy block {index}")
            args, kwargs = slot.insert_input(block_args, block_kwargs, state)
            state = run_copy_block(block, slot, args, kwargs, state)
            residuals.append(self.residual(index, state, scale=scale))
        return residuals

    # -- attach / condition ----------------------------------------------------------------------------------
    def attach(self, module_or_blocks: Any, *, prefix_tokens: int = 0, layout: str = "btd",
               host: nn.Module | None = None, name: str | None = None,
               inject_into: str | Sequence[nn.Module] | None = None, tokens: Tokens = Tokens()) -> AttachmentHandle:
        """Hook the copy into the main ``blocks`` (the sequence it mirrors, called in order once per forward).

        Copy block l is called as main block l was, with the copy's tokens in place of the main tokens (every
        other argument unchanged); of its output only the tokens are kept. Hint comes from
        ``with kha.condition(hint, scale=None, copy_input=None): model(...)``. The KHA becomes the submodule
        ``host.<name>`` (default: the first block, ``"kha"``), so it follows the model's train/eval, ``.to()``,
        ``state_dict`` and ``parameters()``.

        Args:
            tokens: where the blocks take and return their tokens (:class:`~mamihoi.adapters.Tokens`). Default:
                the first parameter of the blocks' ``forward``; in the output, the output itself or its first
                tensor entry (the released CHOIS ``DecoderLayer`` returns ``(tokens, attention)``: the
                default fits). The residual is added to those tokens; the output's other entries pass through.
            inject_into: where residual l enters main block l. None: added to the block's output. Otherwise one
                submodule per block, called once per call of its block, whose output gets the residual, so the
                rest of the block sees it: a name inside every block (``"attn_norm"`` for mamihoi's
                ``TransformerBlock``, ``"norm1"`` for a post-norm ``nn.TransformerEncoderLayer``: after
                attention, before the feed-forward, the released MaMi-HOI's injection point) or a list of
                modules. Copy block l then runs when that submodule returns, with main block l's arguments. The
                submodule returns the tokens, or holds them as its first tensor entry.
        Returns a handle whose ``remove()`` restores the model exactly.
        """
        return super().attach(module_or_blocks, prefix_tokens=prefix_tokens, layout=layout, host=host, name=name,
                              inject_into=inject_into, tokens=tokens)

    def _make_binding(self, target: Any, prefix_tokens: int, layout: str,
                      inject_into: str | Sequence[nn.Module] | None = None,
                      tokens: Tokens = Tokens()) -> tuple[HookBinding, str, nn.Module]:
        main = module_sequence(target, what="KHA.attach(blocks)")
        if len(main) != len(self.blocks):
            raise ValueError(f"KHA.attach: got {len(main)} blocks but the copy has {len(self.blocks)}")
        for index, (block, twin) in enumerate(zip(main, self.blocks)):
            shapes = [tuple(p.shape) for p in own_parameters(block)]
            if base_class(block) is not type(twin) or shapes != [tuple(p.shape) for p in twin.parameters()]:
                raise ValueError(
                    f"KHA.attach: block {index} ({type(block).__name__}) does not match the copy "
                    f"({type(twin).__name__}): attach to the blocks KHA was built from"
                )
        points = injection_points(main, inject_into)
        binding = KHABinding(self, main, prefix_tokens=prefix_tokens, layout=layout, points=points, tokens=tokens)
        binding.forward_pre_hook(main[0], binding.before_stack)
        for index, block in enumerate(main):
            if points is not None:
                binding.forward_pre_hook(block, Hook(binding, "before_block", index))
                binding.forward_hook(points[index], Hook(binding, "at_injection", index), prepend=True)
            # prepend: the residual is part of the layer's own output, before any other forward hook (e.g. GAPA).
            binding.forward_hook(block, Hook(binding, "after_block", index), prepend=True)
        where = "" if points is None else f", inject_into={type(points[0]).__name__}"
        where += "" if tokens == Tokens() else f", {tokens}"
        description = (f"KHA on {len(main)} x {type(main[0]).__name__}, layout={layout!r}, "
                       f"prefix_tokens={prefix_tokens}{where}")
        return binding, description, main[0]

    def _pack_condition(self, hint: Tensor, *, scale: float | None = None, copy_input: Tensor | None = None
                        ) -> tuple[Tensor, float | None, Tensor | None]:
        """``condition(hint [B, frames, hint_dim], scale=None, copy_input=None)``.

        ``copy_input`` replaces main block 0's input as the copy stack's input (before the hint embedding is
        added): same shape and layout as that input. Use it when the copy reads its own input path, e.g. its
        own input projection or a time token that carries the waypoints (the released MaMi-HOI)."""
        if not isinstance(hint, Tensor) or hint.dim() != 3 or hint.shape[-1] != self.hint_dim:
            got = tuple(hint.shape) if isinstance(hint, Tensor) else type(hint).__name__
            raise ValueError(f"KHA.condition: hint must be [B, frames, hint_dim={self.hint_dim}], got {got}")
        if copy_input is not None and (not isinstance(copy_input, Tensor) or copy_input.dim() != 3
                                       or copy_input.shape[-1] != self.dim):
            got = tuple(copy_input.shape) if isinstance(copy_input, Tensor) else type(copy_input).__name__
            raise ValueError(f"KHA.condition: copy_input must be a tensor of main block 0's input shape "
                             f"([B, N, dim={self.dim}] or [N, B, dim={self.dim}]), got {got}")
        return hint, scale, copy_input
