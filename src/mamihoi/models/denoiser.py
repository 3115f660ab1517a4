"""CHOIS-style transformer backbone of the denoiser (paper Appendix D, Table 5; lijiaman/chois_release
manip/model/transformer_object_motion_cond_diffusion.py, ``TransformerDiffusionModel``).

Token sequence per sample: ``prefix_tokens`` conditioning tokens (the model uses one: time + text), then one
token per frame. Full (non-causal) self-attention with a key padding mask, fixed sinusoidal positions,
post-LayerNorm blocks. Paper sizes: 4 blocks, 4 heads x 256 (inner width 1024), width 512, feed-forward 512,
dropout 0.1, input 696 -> 512, output 512 -> 220.

The layers are those of the released backbone (lijiaman/chois_release manip/model/transformer_module.py,
``MultiHeadAttention``, ``PositionwiseFeedForward``, ``DecoderLayer``): q/k/v/out projections with bias, ReLU
feed-forward, token k at position row k + 1 of the sinusoid table (row 0 is the release's padding row), 2,628,096
parameters per block at paper sizes. ``attention_bias=False``, ``activation="gelu"`` (paper Table 5) and
``position_offset=0`` are offered.

Every block is called as ``block(tokens [B, N, D], token_mask [B, N] bool | None) -> [B, N, D]``, so adapters
attached to ``backbone.blocks`` with forward hooks see the batch-first layout (``layout="btd"``) and the token mask
as their second positional argument. A block's ``attn_norm`` returns the attention sub-block's output, before the
feed-forward: where the released MaMi-HOI adds KHA's control residual (``kha.attach(blocks,
inject_into="attn_norm")``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mamihoi.models.conditioning import sinusoidal_position_table
from mamihoi.models.options import Activation, BackboneOptions

__all__ = ["FeedForward", "SelfAttention", "TransformerBackbone", "TransformerBlock"]

# The keyword defaults below are the paper's sizes, declared once as BackboneOptions' field defaults.
_ACTIVATIONS = {"gelu": nn.GELU, "relu": nn.ReLU}


def _check_token_mask(mask: Tensor | None, tokens: Tensor) -> None:
    if mask is None:
        return
    if mask.dtype != torch.bool or mask.shape != tokens.shape[:2]:
        raise ValueError(
            f"token_mask must be a bool tensor of shape {tuple(tokens.shape[:2])} (True = valid token), "
            f"got {mask.dtype} {tuple(mask.shape)}"
        )


class SelfAttention(nn.Module):
    """Multi-head self-attention; q/k/v/out projections with bias by default, as in the released backbone.

    Initialisation as the release: q/k/v weights normal with std sqrt(2 / (dim + dim_head)), the output weight
    Xavier-normal, biases PyTorch's default.

    Args:
        dim: token width D.
        heads: number of heads.
        dim_head: width of one head (inner width = heads * dim_head).
        dropout: dropout on the attention weights (training only).
        bias: biases on the four projections (False: the layout of checkpoints made before they were added).
    """

    def __init__(self, dim: int, *, heads: int = BackboneOptions.heads, dim_head: int = BackboneOptions.dim_head,
                 dropout: float = BackboneOptions.dropout, bias: bool = BackboneOptions.attention_bias) -> None:
        super().__init__()
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.dropout = dropout
        self.to_q = nn.Linear(dim, inner, bias=bias)
        self.to_k = nn.Linear(dim, inner, bias=bias)
        self.to_v = nn.Linear(dim, inner, bias=bias)
        self.to_out = nn.Linear(inner, dim, bias=bias)
        for linear in (self.to_q, self.to_k, self.to_v):
            nn.init.normal_(linear.weight, mean=0.0, std=math.sqrt(2.0 / (dim + dim_head)))
        nn.init.xavier_normal_(self.to_out.weight)

    def forward(self, tokens: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """tokens [B, N, D], token_mask [B, N] bool (True = attend to this key) -> [B, N, D]."""
        batch, length, _ = tokens.shape

        def split(projected: Tensor) -> Tensor:
            return projected.view(batch, length, self.heads, self.dim_head).transpose(1, 2)

        query, key, value = split(self.to_q(tokens)), split(self.to_k(tokens)), split(self.to_v(tokens))
        attn_mask = None if token_mask is None else token_mask[:, None, None, :]
        # Fused SDPA keeps the softmax statistics in fp32 accumulators under autocast.
        context = F.scaled_dot_product_attention(
            query, key, value, attn_mask=attn_mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.to_out(context.transpose(1, 2).reshape(batch, length, self.heads * self.dim_head))


class FeedForward(nn.Sequential):
    """Position-wise MLP: Linear(dim, hidden) -> activation -> Linear(hidden, dim), with biases."""

    def __init__(self, dim: int, hidden_dim: int, *, activation: Activation = BackboneOptions.activation) -> None:
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        super().__init__(nn.Linear(dim, hidden_dim), _ACTIVATIONS[activation](), nn.Linear(hidden_dim, dim))


class TransformerBlock(nn.Module):
    """Post-LN encoder block: ``h = attn_norm(x + drop(attn(x)))``, then ``ff_norm(h + drop(ff(h)))``."""

    def __init__(
        self,
        dim: int,
        *,
        heads: int = BackboneOptions.heads,
        dim_head: int = BackboneOptions.dim_head,
        ff_dim: int = BackboneOptions.ff_dim,
        dropout: float = BackboneOptions.dropout,
        activation: Activation = BackboneOptions.activation,
        attention_bias: bool = BackboneOptions.attention_bias,
    ) -> None:
        super().__init__()
        self.attn = SelfAttention(dim, heads=heads, dim_head=dim_head, dropout=dropout, bias=attention_bias)
        self.attn_norm = nn.LayerNorm(dim)
        self.ff = FeedForward(dim, ff_dim, activation=activation)
        self.ff_norm = nn.LayerNorm(dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, tokens: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """tokens [B, N, D], token_mask [B, N] bool | None (True = attend to this key) -> [B, N, D]."""
        tokens = self.attn_norm(tokens + self.drop(self.attn(tokens, token_mask)))
        return self.ff_norm(tokens + self.drop(self.ff(tokens)))


class TransformerBackbone(nn.Module):
    """Input projection + sinusoidal positions + post-LN blocks + output head.

    Args:
        in_dim: per-frame input width (696 in the paper: noisy x 220 | BPS code 256 | masked waypoints 220, the
            widths of :data:`mamihoi.format.FEATURE_DIM` and ``BackboneOptions.bps_code_dim``).
        out_dim: per-frame output width (220, :data:`mamihoi.format.FEATURE_DIM`).
        dim: transformer width D.
        depth: number of blocks.
        heads: attention heads per block.
        dim_head: width of one head.
        ff_dim: hidden width of the feed-forward MLP.
        dropout: dropout in attention and on the residual branches.
        activation: feed-forward activation; ``"relu"`` as both releases (the paper's Table 5 says GELU).
        attention_bias: biases on the attention projections (the release has them).
        prefix_tokens: number of conditioning tokens before the frame tokens.
        max_tokens: length of the position table (prefix + frames); longer inputs raise.
        position_offset: token k gets sinusoid row k + position_offset (1 as the release, whose row 0 is padding).
    """

    def __init__(
        self,
        in_dim: int = 2 * BackboneOptions.feature_dim + BackboneOptions.bps_code_dim,
        out_dim: int = BackboneOptions.feature_dim,
        *,
        dim: int = BackboneOptions.dim,
        depth: int = BackboneOptions.depth,
        heads: int = BackboneOptions.heads,
        dim_head: int = BackboneOptions.dim_head,
        ff_dim: int = BackboneOptions.ff_dim,
        dropout: float = BackboneOptions.dropout,
        activation: Activation = BackboneOptions.activation,
        attention_bias: bool = BackboneOptions.attention_bias,
        prefix_tokens: int = 1,
        max_tokens: int = BackboneOptions.max_frames + 1,
        position_offset: int = BackboneOptions.position_offset,
    ) -> None:
        super().__init__()
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        if prefix_tokens < 1:
            raise ValueError(f"prefix_tokens must be >= 1 (the time/text token), got {prefix_tokens}")
        self.in_dim, self.out_dim, self.dim = in_dim, out_dim, dim
        self.prefix_tokens = prefix_tokens
        self.input_proj = nn.Linear(in_dim, dim)
        # A buffer, not a (frozen) parameter: fixed values, rebuilt from the sizes, not in the state dict.
        if position_offset < 0:
            raise ValueError(f"position_offset must be >= 0, got {position_offset}")
        table = sinusoidal_position_table(max_tokens + position_offset, dim)[position_offset:]
        self.register_buffer("positions", table, persistent=False)
        self.blocks = nn.ModuleList(
            TransformerBlock(dim, heads=heads, dim_head=dim_head, ff_dim=ff_dim, dropout=dropout,
                             activation=activation, attention_bias=attention_bias)
            for _ in range(depth)
        )
        self.output_proj = nn.Linear(dim, out_dim)

    @property
    def max_tokens(self) -> int:
        return self.positions.shape[0]

    def embed(self, frames: Tensor, prefix: Tensor, projection: nn.Module | None = None) -> Tensor:
        """frames [B, T, in_dim], prefix [B, P, D] -> tokens [B, P + T, D] with positions added.

        ``projection`` replaces ``input_proj`` (KHA's own copy of it in the released layout)."""
        if frames.dim() != 3 or frames.shape[-1] != self.in_dim:
            raise ValueError(f"frames must have shape [B, T, {self.in_dim}], got {tuple(frames.shape)}")
        expected = (frames.shape[0], self.prefix_tokens, self.dim)
        if prefix.shape != expected:
            raise ValueError(f"prefix must have shape {list(expected)}, got {tuple(prefix.shape)}")
        length = self.prefix_tokens + frames.shape[1]
        if length > self.max_tokens:
            raise ValueError(
                f"{frames.shape[1]} frames + {self.prefix_tokens} prefix tokens exceed max_tokens={self.max_tokens}; "
                "build the backbone with a larger max_tokens"
            )
        projected = (self.input_proj if projection is None else projection)(frames)
        tokens = torch.cat([prefix.to(projected.dtype), projected], dim=1)
        return tokens + self.positions[:length].to(tokens.dtype)

    def token_mask(self, frame_mask: Tensor | None) -> Tensor | None:
        """frame_mask [B, T] bool (True = valid frame) -> [B, P + T] bool (prefix tokens always valid)."""
        if frame_mask is None:
            return None
        if frame_mask.dtype != torch.bool or frame_mask.dim() != 2:
            raise ValueError(f"mask must be a bool tensor [B, T] (True = valid frame), got {frame_mask.dtype} "
                             f"{tuple(frame_mask.shape)}")
        prefix = frame_mask.new_ones(frame_mask.shape[0], self.prefix_tokens)
        return torch.cat([prefix, frame_mask], dim=1)

    def run_blocks(self, tokens: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """tokens [B, N, D] through every block -> [B, N, D]."""
        _check_token_mask(token_mask, tokens)
        for block in self.blocks:
            tokens = block(tokens, token_mask)
        return tokens

    def head(self, tokens: Tensor) -> Tensor:
        """tokens [B, P + T, D] -> per-frame output [B, T, out_dim] (prefix tokens dropped)."""
        return self.output_proj(tokens[:, self.prefix_tokens:])

    def forward(self, frames: Tensor, prefix: Tensor, frame_mask: Tensor | None = None) -> Tensor:
        """frames [B, T, in_dim], prefix [B, P, D], frame_mask [B, T] bool | None -> [B, T, out_dim]."""
        tokens = self.embed(frames, prefix)
        return self.head(self.run_blocks(tokens, self.token_mask(frame_mask)))
