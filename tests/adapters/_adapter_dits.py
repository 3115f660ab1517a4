"""Foreign DiTs the adapters attach to (written for the tests, not part of mamihoi), and shared helpers."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def sinusoid(t: Tensor, width: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """[B] timesteps -> [B, width] sinusoidal features of ``dtype``."""
    half = width // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1).to(dtype)


class MDMLike(nn.Module):
    """Sequence-first nn.TransformerEncoder with a time token prepended (layout "tbd", prefix_tokens=1)."""

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3, dropout: float = 0.0) -> None:
        super().__init__()
        self.dim = dim
        self.inp = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=2 * dim, dropout=dropout)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(dim, feat)

    def forward(self, x: Tensor, t: Tensor, padding: Tensor | None = None) -> Tensor:
        """x [B, T, feat], t [B], padding [B, T] bool (True = pad) -> [B, T, feat]."""
        time_token = self.time(sinusoid(t, self.dim, self.inp.weight.dtype))[None]  # [1, B, D]
        tokens = torch.cat([time_token, self.inp(x).transpose(0, 1)], dim=0)  # [1 + T, B, D]
        if padding is not None:
            padding = torch.cat([padding.new_zeros(padding.shape[0], 1), padding], dim=1)
        tokens = self.encoder(tokens, src_key_padding_mask=padding)
        return self.out(tokens[1:]).transpose(0, 1)


class AdaLNBlock(nn.Module):
    """DiT block with adaLN-Zero modulation: forward(x [B, N, D], c [B, D], key_padding_mask=None)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, x: Tensor, c: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(c)[:, None].chunk(6, dim=-1)
        h = self.norm1(x) * (1 + scale1) + shift1
        x = x + gate1 * self.attn(h, h, h, key_padding_mask=key_padding_mask, need_weights=False)[0]
        h = self.norm2(x) * (1 + scale2) + shift2
        return x + gate2 * self.mlp(h)


class AdaLNDiT(nn.Module):
    """Batch-first DiT whose blocks take (x, c); no prefix tokens."""

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3) -> None:
        super().__init__()
        self.dim = dim
        self.inp = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.blocks = nn.ModuleList(AdaLNBlock(dim, heads) for _ in range(layers))
        self.final = nn.Linear(dim, feat)

    def forward(self, x: Tensor, t: Tensor, padding: Tensor | None = None) -> Tensor:
        c = self.time(sinusoid(t, self.dim, self.inp.weight.dtype))
        h = self.inp(x)
        for block in self.blocks:
            h = block(h, c, key_padding_mask=padding)
        return self.final(h)


def perturb_(module: nn.Module, *, seed: int, std: float = 0.2) -> nn.Module:
    """Add noise to every parameter (so zero-initialised layers, e.g. adaLN-Zero, do something), in place."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.add_(torch.randn(parameter.shape, generator=generator, dtype=parameter.dtype) * std)
    return module


def trained_dit(kind: str, *, seed: int = 0, **kwargs) -> nn.Module:
    """A small DiT of ``kind`` ("mdm" or "adaln") with non-trivial weights, in eval mode."""
    torch.manual_seed(seed)
    model = MDMLike(**kwargs) if kind == "mdm" else AdaLNDiT(**kwargs)
    return perturb_(model, seed=seed + 1).eval()


def dit_blocks(model: nn.Module) -> nn.ModuleList:
    return model.encoder.layers if isinstance(model, MDMLike) else model.blocks


def attach_options(model: nn.Module) -> dict:
    return {"layout": "tbd", "prefix_tokens": 1} if isinstance(model, MDMLike) else {"layout": "btd",
                                                                                     "prefix_tokens": 0}
