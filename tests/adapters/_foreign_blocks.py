"""Clients built from other people's real model code (rebuilt from reading it; none of it is copied).

- :class:`ChoisLike`: the released CHOIS denoiser's structure, lijiaman/chois_release
  ``manip/model/transformer_object_motion_cond_diffusion.py`` ``TransformerDiffusionModel`` with the ``Decoder``
  and ``DecoderLayer`` of ``manip/model/transformer_module.py``: a Conv1d input projection, the time embedding as
  one token before the frames, fixed sinusoidal positions, blocks called as
  ``layer(x, self_attn_time_mask=..., self_attn_padding_mask=...)`` that return ``(tokens, attention)``; post-norm
  residuals inside the attention and the Conv1d feed-forward; padded tokens zeroed after each sublayer.
- :class:`HFStyleDiT`: Hugging Face style layers (the GPT-2 / BERT layer convention of ``transformers``): called as
  ``layer(hidden_states=h, attention_mask=...)`` and returning a tuple, ``(hidden_states,)``, plus the attention
  weights when ``output_attentions=True``.
- :class:`DiffusersDiT`: diffusers' own ``BasicTransformerBlock`` (``diffusers/models/attention.py``) with
  ``norm_type="ada_norm_single"`` (the PixArt-alpha adaLN: the model embeds the timestep once, every block adds its
  own shift/scale/gate table), called as ``block(hidden_states=h, attention_mask=..., timestep=embedding)``.

Each DiT has ``forward(x [B, T, feat], t [B], padding [B, T] bool (True = pad) | None) -> [B, T, feat]`` and the
pieces the tests compose by hand: ``embed`` (the stack's input and how the model calls a block), ``head``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

BlockCall = Callable[[nn.Module, Tensor], Tensor]


def sinusoid(t: Tensor, width: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """[B] timesteps (or positions) -> [B, width] sinusoidal features of ``dtype``."""
    half = width // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1).to(dtype)


class StackDiT(nn.Module):
    """A DiT whose ``forward`` is ``head(blocks applied in order to embed(...))``; subclasses give the pieces."""

    blocks: nn.ModuleList

    def embed(self, x: Tensor, t: Tensor, padding: Tensor | None) -> tuple[Tensor, BlockCall]:
        """-> (the stack's input tokens, ``call(block, tokens) -> tokens`` calling a block the model's way)."""
        raise NotImplementedError

    def head(self, tokens: Tensor) -> Tensor:
        raise NotImplementedError

    def forward(self, x: Tensor, t: Tensor, padding: Tensor | None = None) -> Tensor:
        tokens, call = self.embed(x, t, padding)
        for block in self.blocks:
            tokens = call(block, tokens)
        return self.head(tokens)


# -- CHOIS (lijiaman/chois_release manip/model/transformer_module.py) ------------------------------------------------
class ChoisAttention(nn.Module):
    """Multi-head attention with its own post-norm residual: forward(q, k, v, mask) -> (out, weights [H*B, Nq, Nk])."""

    def __init__(self, heads: int, dim: int, d_k: int, d_v: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.d_k, self.d_v = heads, d_k, d_v
        self.w_q, self.w_k = nn.Linear(dim, heads * d_k), nn.Linear(dim, heads * d_k)
        self.w_v = nn.Linear(dim, heads * d_v)
        self.fc = nn.Linear(heads * d_v, dim)
        self.layer_norm = nn.LayerNorm(dim)
        self.attn_dropout, self.dropout = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
        batch, n_q, _ = q.shape
        n_k = k.shape[1]

        def split(x: Tensor, n: int, width: int) -> Tensor:  # [B, n, H*width] -> [H*B, n, width] (heads first)
            return x.view(batch, n, self.heads, width).permute(2, 0, 1, 3).reshape(-1, n, width)

        scores = split(self.w_q(q), n_q, self.d_k) @ split(self.w_k(k), n_k, self.d_k).transpose(1, 2)
        scores = scores / self.d_k ** 0.5
        if mask is not None:
            scores = scores.masked_fill(mask.repeat(self.heads, 1, 1), float("-inf"))
        weights = F.softmax(scores, dim=2)
        out = self.attn_dropout(weights) @ split(self.w_v(v), n_k, self.d_v)  # [H*B, Nq, d_v]
        out = out.view(self.heads, batch, n_q, self.d_v).permute(1, 2, 0, 3).reshape(batch, n_q, -1)
        return self.layer_norm(self.dropout(self.fc(out)) + q), weights


class ChoisFeedForward(nn.Module):
    """Position-wise feed-forward as two 1x1 Conv1d over [B, D, N], post-norm residual."""

    def __init__(self, dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.w_1, self.w_2 = nn.Conv1d(dim, hidden, 1), nn.Conv1d(hidden, dim, 1)
        self.layer_norm = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        out = self.w_2(F.relu(self.w_1(x.transpose(1, 2)))).transpose(1, 2)
        return self.layer_norm(self.dropout(out) + x)


class ChoisDecoderLayer(nn.Module):
    """forward(decoder_input [B, N, D], self_attn_time_mask [B, N, N] | None, self_attn_padding_mask [B, N] (1 =
    valid)) -> (tokens [B, N, D], attention [H*B, N, N])."""

    def __init__(self, dim: int, heads: int, d_k: int, d_v: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = ChoisAttention(heads, dim, d_k, d_v, dropout)
        self.pos_ffn = ChoisFeedForward(dim, dim, dropout)

    def forward(self, decoder_input: Tensor, self_attn_time_mask: Tensor | None,
                self_attn_padding_mask: Tensor) -> tuple[Tensor, Tensor]:
        out, attention = self.self_attn(decoder_input, decoder_input, decoder_input, mask=self_attn_time_mask)
        keep = self_attn_padding_mask.unsqueeze(-1).to(out.dtype)
        out = self.pos_ffn(out * keep) * keep
        return out, attention


class ChoisLike(StackDiT):
    """The CHOIS denoiser's structure: time token first (prefix_tokens=1), blocks returning (tokens, attention)."""

    kind = "chois"
    stack_path = "motion_transformer.layer_stack"
    attach_options = {"layout": "btd", "prefix_tokens": 1}

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3, d_k: int = 8,
                 dropout: float = 0.0, max_frames: int = 64) -> None:
        super().__init__()
        self.dim = dim
        self.start_conv = nn.Conv1d(feat, dim, 1)
        positions = sinusoid(torch.arange(max_frames + 2), dim)
        positions[0] = 0.0  # the release's padding index 0; positions count from 1
        self.register_buffer("positions", positions, persistent=False)
        self.motion_transformer = nn.Module()
        self.motion_transformer.layer_stack = nn.ModuleList(
            ChoisDecoderLayer(dim, heads, d_k, d_k, dropout) for _ in range(layers))
        self.time_mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))
        self.linear_out = nn.Linear(dim, feat)

    @property
    def blocks(self) -> nn.ModuleList:
        return self.motion_transformer.layer_stack

    def embed(self, x: Tensor, t: Tensor, padding: Tensor | None) -> tuple[Tensor, BlockCall]:
        time_token = self.time_mlp(sinusoid(t, self.dim, self.start_conv.weight.dtype))[:, None]  # [B, 1, D]
        frames = self.start_conv(x.transpose(1, 2)).transpose(1, 2)  # [B, T, D]
        tokens = torch.cat([time_token, frames], dim=1) + self.positions[1: x.shape[1] + 2].to(frames.dtype)
        valid = torch.ones(x.shape[0], x.shape[1] + 1, dtype=torch.bool, device=x.device)
        if padding is not None:
            valid[:, 1:] = ~padding

        def call(block: nn.Module, h: Tensor) -> Tensor:
            out, _attention = block(h, self_attn_time_mask=None, self_attn_padding_mask=valid)
            return out

        return tokens, call

    def head(self, tokens: Tensor) -> Tensor:
        return self.linear_out(tokens[:, 1:])


# -- Hugging Face style layers ---------------------------------------------------------------------------------------
class HFStyleLayer(nn.Module):
    """Pre-norm layer in the ``transformers`` convention: forward(hidden_states, attention_mask=None,
    output_attentions=False) -> (hidden_states,) or (hidden_states, attention weights)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.ln_1, self.ln_2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(self, hidden_states: Tensor, attention_mask: Tensor | None = None,
                output_attentions: bool = False) -> tuple[Tensor, ...]:
        h = self.ln_1(hidden_states)
        attended, weights = self.attn(h, h, h, key_padding_mask=attention_mask, need_weights=output_attentions)
        hidden_states = hidden_states + attended
        hidden_states = hidden_states + self.mlp(self.ln_2(hidden_states))
        return (hidden_states, weights) if output_attentions else (hidden_states,)


class HFStyleDiT(StackDiT):
    """Batch-first DiT of Hugging Face style layers called by keyword; the time embedding is added to every token."""

    kind = "hf"
    stack_path = "layers"
    attach_options = {"layout": "btd", "prefix_tokens": 0}

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3) -> None:
        super().__init__()
        self.dim = dim
        self.inp = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.layers = nn.ModuleList(HFStyleLayer(dim, heads) for _ in range(layers))
        self.ln_f = nn.LayerNorm(dim)
        self.out = nn.Linear(dim, feat)

    @property
    def blocks(self) -> nn.ModuleList:
        return self.layers

    def embed(self, x: Tensor, t: Tensor, padding: Tensor | None) -> tuple[Tensor, BlockCall]:
        tokens = self.inp(x) + self.time(sinusoid(t, self.dim, self.inp.weight.dtype))[:, None]

        def call(block: nn.Module, h: Tensor) -> Tensor:
            return block(hidden_states=h, attention_mask=padding)[0]  # a 1-tuple

        return tokens, call

    def head(self, tokens: Tensor) -> Tensor:
        return self.out(self.ln_f(tokens))


# -- diffusers' BasicTransformerBlock --------------------------------------------------------------------------------
class DiffusersDiT(StackDiT):
    """Batch-first DiT of diffusers ``BasicTransformerBlock(norm_type="ada_norm_single")``, called by keyword."""

    kind = "diffusers"
    stack_path = "transformer_blocks"
    attach_options = {"layout": "btd", "prefix_tokens": 0}

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3) -> None:
        super().__init__()
        from diffusers.models.attention import BasicTransformerBlock

        self.dim = dim
        self.proj_in = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, 6 * dim))  # [B, 6 * dim]
        self.transformer_blocks = nn.ModuleList(
            BasicTransformerBlock(dim, heads, dim // heads, norm_type="ada_norm_single") for _ in range(layers))
        self.norm_out = nn.LayerNorm(dim)
        self.proj_out = nn.Linear(dim, feat)

    @property
    def blocks(self) -> nn.ModuleList:
        return self.transformer_blocks

    def embed(self, x: Tensor, t: Tensor, padding: Tensor | None) -> tuple[Tensor, BlockCall]:
        tokens = self.proj_in(x)
        embedding = self.time(sinusoid(t, self.dim, self.proj_in.weight.dtype))
        bias = None  # diffusers' attention masks are additive biases [B, 1, N]
        if padding is not None:
            bias = torch.zeros(padding.shape, dtype=tokens.dtype).masked_fill(padding, -1e4)[:, None]

        def call(block: nn.Module, h: Tensor) -> Tensor:
            return block(hidden_states=h, attention_mask=bias, timestep=embedding)

        return tokens, call

    def head(self, tokens: Tensor) -> Tensor:
        return self.proj_out(self.norm_out(tokens))
