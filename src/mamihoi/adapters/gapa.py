"""GAPA: the Geometry-Aware Proximity Adapter (MaMi-HOI, Sec. 3.2, Eq. 4-5).

Distance-aware cross-attention from motion tokens (queries) to object geometry tokens (keys/values). Per head,
learned projectors phi_m, phi_o place both sides in a ``coord_dim``-dimensional latent coordinate space;
with delta_ij = P_mot(i) - P_obj(j):

    S_ij       = Q_i K_j^T / sqrt(dim_head) - gamma * ||delta_ij||^2                      (Eq. 4)
    context_i  = sum_j softmax_j(S_ij) (V_j + psi(delta_ij))                              (Eq. 5)
    output     = motion + W_out context                     (W_out zero-initialised: the identity at init)

K = 1 geometry token is the paper's one-token mode (App. E.3; the attention weight is exactly 1, so gamma and
the distance term have no effect); K > 1 tokens (e.g. one per BPS point) is the dense mode, where attention
genuinely depends on the latent distance.

Cost. psi(delta) = W2 relu(W1 delta + b1) + b2 is never evaluated on a [B, heads, T, K, dim_head] tensor:
W1 delta_ij + b1 = (W1 P_i + b1) - W1 P_j, and W2 / b2 move outside the weighted sum (b2 is scaled by the row's
total weight, which is 1, or 0 for a fully masked row). Only sum_j a_ij relu(.) over a [B, heads, t, K, psi_hidden]
chunk of t frames remains; chunks are activation-checkpointed when gradients are needed, so training memory is
bounded by one chunk too.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from mamihoi.adapters._hooks import (
    AttachableAdapter,
    AttachmentHandle,
    HookBinding,
    check_finite,
    checks_on,
    frame_count,
    from_batch_first,
    to_batch_first,
)
from mamihoi.adapters._surgery import renest, unnest
from mamihoi.adapters.tokens import Tokens, TokenSlot


#: default head width: the released GAPA's ``d_k = d_v = 256`` (DON738110198/MaMi-HOI
#: ``manip/model/transformer_control_GAPA_motion_cond_diffusion.py``, where GAPA takes the backbone's d_k, d_v)
GAPA_DIM_HEAD = 256


def _inverse_softplus(value: float) -> float:
    return value + math.log(-math.expm1(-value))


class GAPA(AttachableAdapter):
    """Geometry-Aware Proximity Adapter: ``forward(motion [B,T,dim], geometry [B,K,geometry_dim]) -> [B,T,dim]``.

    Args:
        dim: motion feature size (the hooked block's output width).
        geometry_dim: geometry token feature size.
        heads: attention heads.
        dim_head: width of each head (queries, keys, values, psi output); 256 as the release.
        coord_dim: size of each head's latent coordinate space (phi_m, phi_o outputs); 3 in the paper.
        psi_hidden: hidden width of the relative-position MLP psi (coord_dim -> psi_hidden -> ReLU -> dim_head),
            shared across heads.
        gamma_init: initial value of the positive distance sensitivity gamma (kept positive by softplus).
        dropout: dropout on the attention weights (training only).
        pre_norm: LayerNorm(dim) on the motion side before Q and phi_m (the identity at init is kept).
        chunk_size: frames per chunk of the dense psi term; None picks the largest chunk whose
            [B, heads, chunk, K, psi_hidden] intermediate stays within ``max_chunk_elements``.
        max_chunk_elements: element budget of that intermediate when ``chunk_size`` is None.
        checkpoint_chunks: recompute each chunk in backward (bounded training memory) when there is more than one.
        check_inputs: check that geometry (valid tokens) is finite; costs one host sync per call, so it is off by
            default (``with mamihoi.adapters.debug_checks():`` turns it on for every adapter).

    A new GAPA is exactly the identity (zero output layer); attached, the model's output is the plain model's
    bit for bit in eval mode, or in train mode when the forward draws the same random numbers (GAPA runs after its
    hooked module, so it shifts no earlier dropout mask; its own attention dropout draws after it).
    """

    default_name = "gapa"

    def __init__(
        self,
        dim: int,
        geometry_dim: int,
        *,
        heads: int = 4,
        dim_head: int = GAPA_DIM_HEAD,
        coord_dim: int = 3,
        psi_hidden: int = 128,
        gamma_init: float = 10.0,
        dropout: float = 0.0,
        pre_norm: bool = True,
        chunk_size: int | None = None,
        max_chunk_elements: int = 2**25,
        checkpoint_chunks: bool = True,
        check_inputs: bool = False,
    ) -> None:
        super().__init__()
        for name, value in (("dim", dim), ("geometry_dim", geometry_dim), ("heads", heads), ("dim_head", dim_head),
                            ("coord_dim", coord_dim), ("psi_hidden", psi_hidden),
                            ("max_chunk_elements", max_chunk_elements)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"GAPA: {name} must be a positive int, got {value!r}")
        if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
            raise ValueError(f"GAPA: chunk_size must be None or a positive int, got {chunk_size!r}")
        if not gamma_init > 0:
            raise ValueError(f"GAPA: gamma_init must be > 0 (gamma is kept positive), got {gamma_init!r}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"GAPA: dropout must be in [0, 1), got {dropout!r}")
        self.dim, self.geometry_dim = dim, geometry_dim
        self.heads, self.dim_head, self.coord_dim, self.psi_hidden = heads, dim_head, coord_dim, psi_hidden
        self.chunk_size, self.max_chunk_elements = chunk_size, max_chunk_elements
        self.checkpoint_chunks, self.check_inputs = checkpoint_chunks, check_inputs
        inner = heads * dim_head

        self.motion_norm = nn.LayerNorm(dim) if pre_norm else nn.Identity()
        self.to_q = nn.Linear(dim, inner)
        self.to_k = nn.Linear(geometry_dim, inner)
        self.to_v = nn.Linear(geometry_dim, inner)
        self.phi_motion = nn.Linear(dim, heads * coord_dim)
        self.phi_object = nn.Linear(geometry_dim, heads * coord_dim)
        self.psi_in = nn.Linear(coord_dim, psi_hidden)
        self.psi_out = nn.Linear(psi_hidden, dim_head)
        self.gamma_raw = nn.Parameter(torch.tensor(_inverse_softplus(float(gamma_init))))
        self.attn_dropout = nn.Dropout(dropout)
        self.to_out = nn.Linear(inner, dim)
        nn.init.zeros_(self.to_out.weight)
        nn.init.zeros_(self.to_out.bias)

    @property
    def gamma(self) -> Tensor:
        """The positive distance sensitivity, softplus(gamma_raw) (scalar tensor)."""
        return F.softplus(self.gamma_raw)

    # -- validation --------------------------------------------------------------------------------------------
    def _check(self, motion: Tensor, geometry: Tensor, geometry_mask: Tensor | None) -> None:
        if not isinstance(motion, Tensor) or motion.dim() != 3 or motion.shape[-1] != self.dim:
            got = tuple(motion.shape) if isinstance(motion, Tensor) else type(motion).__name__
            raise ValueError(f"GAPA: motion must be [B, T, dim={self.dim}], got {got}")
        if not isinstance(geometry, Tensor) or geometry.dim() != 3 or geometry.shape[-1] != self.geometry_dim:
            got = tuple(geometry.shape) if isinstance(geometry, Tensor) else type(geometry).__name__
            raise ValueError(f"GAPA: geometry must be [B, K, geometry_dim={self.geometry_dim}], got {got}")
        if geometry.shape[0] != motion.shape[0]:
            raise ValueError(
                f"GAPA: geometry batch size {geometry.shape[0]} does not match the motion batch size {motion.shape[0]}"
            )
        if geometry.shape[1] < 1:
            raise ValueError("GAPA: geometry has K = 0 tokens; at least one is needed")
        if not geometry.is_floating_point():
            raise TypeError(f"GAPA: geometry must be a floating-point tensor, got {geometry.dtype}")
        if geometry_mask is not None:
            if not isinstance(geometry_mask, Tensor) or geometry_mask.dtype != torch.bool:
                got = geometry_mask.dtype if isinstance(geometry_mask, Tensor) else type(geometry_mask).__name__
                raise TypeError(f"GAPA: geometry_mask must be a bool tensor (True = valid token), got {got}")
            if tuple(geometry_mask.shape) != tuple(geometry.shape[:2]):
                raise ValueError(
                    f"GAPA: geometry_mask must be [B, K] = {tuple(geometry.shape[:2])}, "
                    f"got {tuple(geometry_mask.shape)}"
                )

    # -- the module ----------------------------------------------------------------------------------------------
    def forward(
        self,
        motion: Tensor,
        geometry: Tensor,
        geometry_mask: Tensor | None = None,
        return_attention: bool = False,
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Refine motion features with object geometry.

        Args:
            motion: [B, T, dim] motion features (queries).
            geometry: [B, K, geometry_dim] geometry tokens (K = 1: one-token mode; K > 1: dense mode).
            geometry_mask: [B, K] bool, True on valid tokens; masked tokens get exactly zero weight and their
                values are ignored (they may hold anything, NaN included). A row with no valid token gets a
                zero context. None: all valid.
            return_attention: also return the attention weights [B, heads, T, K] (fp32, before dropout).

        Returns:
            [B, T, dim] refined features, in motion's dtype (and the attention when asked).
        """
        self._check(motion, geometry, geometry_mask)
        if geometry_mask is not None:
            geometry = torch.where(geometry_mask[..., None], geometry, torch.zeros((), dtype=geometry.dtype,
                                                                                     device=geometry.device))
        if checks_on(self.check_inputs):
            check_finite(geometry, what="GAPA: geometry (valid tokens)")
        batch, frames, _ = motion.shape
        tokens = geometry.shape[1]
        h, dh, c = self.heads, self.dim_head, self.coord_dim

        normed = self.motion_norm(motion)
        q = self.to_q(normed).view(batch, frames, h, dh).transpose(1, 2)  # [B, h, T, dh]
        k = self.to_k(geometry).view(batch, tokens, h, dh).transpose(1, 2)  # [B, h, K, dh]
        v = self.to_v(geometry).view(batch, tokens, h, dh).transpose(1, 2)
        p_mot = self.phi_motion(normed).view(batch, frames, h, c).transpose(1, 2)  # [B, h, T, c]
        p_obj = self.phi_object(geometry).view(batch, tokens, h, c).transpose(1, 2)  # [B, h, K, c]

        work = torch.promote_types(q.dtype, torch.float32)
        with torch.autocast(device_type=motion.device.type, enabled=False):
            q, k, v, p_mot, p_obj = (t.to(work) for t in (q, k, v, p_mot, p_obj))
            attention = self._attention(q, k, p_mot, p_obj, geometry_mask)  # [B, h, T, K]
            weights = self.attn_dropout(attention)
            context = weights @ v + self._psi_context(weights, p_mot, p_obj)  # [B, h, T, dh]
        context = context.transpose(1, 2).reshape(batch, frames, h * dh)
        refined = motion + self.to_out(context.to(self.to_out.weight.dtype)).to(motion.dtype)
        return (refined, attention) if return_attention else refined

    def _attention(
        self, q: Tensor, k: Tensor, p_mot: Tensor, p_obj: Tensor, mask: Tensor | None
    ) -> Tensor:
        """softmax_j(Q K^T / sqrt(d) - gamma ||P_i - P_j||^2) with masking; [B, h, T, K] in q's dtype."""
        sq_dist = (
            p_mot.square().sum(-1, keepdim=True)
            + p_obj.square().sum(-1).unsqueeze(-2)
            - 2.0 * (p_mot @ p_obj.transpose(-1, -2))
        ).clamp_min(0.0)
        logits = (q @ k.transpose(-1, -2)) / math.sqrt(self.dim_head) - self.gamma.to(q.dtype) * sq_dist
        # A hand-written softmax: a row whose tokens are all masked (or all -inf) gets weight 0, not NaN.
        if mask is None:
            valid = torch.ones((), dtype=torch.bool, device=logits.device)
        else:
            valid = mask[:, None, None, :]  # [B, 1, 1, K]
            logits = logits.masked_fill(~valid, float("-inf"))
        row_max = logits.amax(dim=-1, keepdim=True)
        row_max = torch.where(torch.isfinite(row_max), row_max, torch.zeros_like(row_max))
        exp = torch.where(valid, torch.exp(logits - row_max), torch.zeros_like(logits))
        total = exp.sum(dim=-1, keepdim=True)
        return exp / torch.where(total > 0, total, torch.ones_like(total))  # fully masked rows stay 0

    def _psi_context(self, weights: Tensor, p_mot: Tensor, p_obj: Tensor) -> Tensor:
        """sum_j a_ij psi(P_i - P_j) -> [B, h, T, dh] without a [B, h, T, K, dh] tensor."""
        w1, b1 = self.psi_in.weight.to(p_mot.dtype), self.psi_in.bias.to(p_mot.dtype)
        w2, b2 = self.psi_out.weight.to(p_mot.dtype), self.psi_out.bias.to(p_mot.dtype)
        from_motion = p_mot @ w1.T + b1  # [B, h, T, hidden]
        from_object = p_obj @ w1.T  # [B, h, K, hidden]
        batch, h, frames, tokens = weights.shape
        per_frame = batch * h * tokens * self.psi_hidden
        chunk = self.chunk_size or max(1, self.max_chunk_elements // per_frame)
        if chunk >= frames:
            pooled = _weighted_relu_sum(weights, from_motion, from_object)
        else:
            recompute = self.checkpoint_chunks and torch.is_grad_enabled() and (
                weights.requires_grad or from_motion.requires_grad or from_object.requires_grad
            )
            parts = []
            for start in range(0, frames, chunk):
                args = (weights[:, :, start:start + chunk], from_motion[:, :, start:start + chunk], from_object)
                if recompute:
                    parts.append(checkpoint(_weighted_relu_sum, *args, use_reentrant=False))
                else:
                    parts.append(_weighted_relu_sum(*args))
            pooled = torch.cat(parts, dim=2)
        return pooled @ w2.T + weights.sum(-1, keepdim=True) * b2

    # -- attach / condition ----------------------------------------------------------------------------------
    def attach(self, module_or_blocks: Any, *, prefix_tokens: int = 0, layout: str = "btd",
               host: nn.Module | None = None, name: str | None = None, tokens: Tokens = Tokens()) -> AttachmentHandle:
        """Refine the output of ``module_or_blocks`` (a block; for a list/ModuleList of blocks, its last block).

        The hooked module's output tokens are a tensor of ``layout`` ("btd": [B, N, dim]; "tbd": [N, B, dim]):
        the output itself, or the entry of a tuple / list / dict / dataclass output that ``tokens.out`` names
        (:class:`~mamihoi.adapters.Tokens`; default: the first tensor entry, e.g. ``tokens`` of the released
        CHOIS ``DecoderLayer``'s ``(tokens, attention)``); the other entries pass through unchanged.
        Of the tokens, the first ``prefix_tokens`` are left untouched and the other N - prefix_tokens are refined.
        Geometry comes from ``with gapa.condition(geometry, geometry_mask): model(...)``.
        The GAPA becomes the submodule ``host.<name>`` (default: the hooked module, ``"gapa"``), so it follows
        the model's train/eval, ``.to()``, ``state_dict`` and ``parameters()``.
        Returns a handle whose ``remove()`` restores the model exactly.
        """
        return super().attach(module_or_blocks, prefix_tokens=prefix_tokens, layout=layout, host=host, name=name,
                              tokens=tokens)

    def _make_binding(self, target: Any, prefix_tokens: int, layout: str,
                      tokens: Tokens = Tokens()) -> tuple[HookBinding, str, nn.Module]:
        if isinstance(target, (list, tuple, nn.ModuleList)):
            if len(target) == 0:
                raise ValueError("GAPA.attach: the block list is empty")
            target = target[-1]
        if not isinstance(target, nn.Module):
            raise TypeError(f"GAPA.attach: expected an nn.Module or a list of blocks, got {type(target).__name__}")
        binding = _GAPABinding(self, prefix_tokens=prefix_tokens, layout=layout)
        binding.slot = TokenSlot(tokens, target, what="GAPA: the hooked module")
        binding.forward_hook(target, binding.after_block)
        where = "" if tokens == Tokens() else f", {tokens}"
        return (binding, f"GAPA on {type(target).__name__}, layout={layout!r}, prefix_tokens={prefix_tokens}{where}",
                target)

    def _pack_condition(self, geometry: Tensor, geometry_mask: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """``condition(geometry [B, K, geometry_dim], geometry_mask [B, K] bool | None = None)``."""
        if not isinstance(geometry, Tensor) or geometry.dim() != 3 or geometry.shape[-1] != self.geometry_dim:
            got = tuple(geometry.shape) if isinstance(geometry, Tensor) else type(geometry).__name__
            raise ValueError(f"GAPA.condition: geometry must be [B, K, geometry_dim={self.geometry_dim}], got {got}")
        return geometry, geometry_mask


def _weighted_relu_sum(weights: Tensor, from_motion: Tensor, from_object: Tensor) -> Tensor:
    """sum_j a_ij relu(A_i - B_j): weights [B,h,t,K], A [B,h,t,H], B [B,h,K,H] -> [B,h,t,H]."""
    hidden = (from_motion.unsqueeze(-2) - from_object.unsqueeze(-3)).relu_()  # [B, h, t, K, H], one buffer
    return (weights.unsqueeze(-2) @ hidden).squeeze(-2)


class _GAPABinding(HookBinding):
    adapter: GAPA
    slot: TokenSlot

    def after_block(self, module: nn.Module, args: tuple, kwargs: dict, output: Any) -> Any:
        geometry, geometry_mask = self.adapter._current_condition()
        found, where = self.slot.read_output(output)
        padded, valid = unnest(found)  # nested from nn.TransformerEncoder's padding fast path (batch-first)
        if padded.dim() != 3 or padded.shape[-1] != self.adapter.dim:
            raise ValueError(
                f"GAPA(dim={self.adapter.dim}) hooked on {type(module).__name__} whose tokens "
                f"({self.slot.describe(where)}) have shape {tuple(padded.shape)}, not [B, N, {self.adapter.dim}] "
                f"features (layout={self.layout!r}); if those are not the tokens, pass "
                "tokens=Tokens(out=<the index, key or attribute of the tokens>)"
            )
        what = f"GAPA: {self.slot.describe(where)} of the hooked {type(module).__name__}"
        tokens = to_batch_first(padded, self.layout, what=what)
        frame_count(tokens, self.prefix_tokens, what=what)
        prefix, frames = tokens[:, : self.prefix_tokens], tokens[:, self.prefix_tokens:]
        refined = self.adapter(frames, geometry, geometry_mask)
        if self.prefix_tokens:
            refined = torch.cat([prefix, refined], dim=1)
        return self.slot.replace_output(output, where, renest(from_batch_first(refined, self.layout), valid))
