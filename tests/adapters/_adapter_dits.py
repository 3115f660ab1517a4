"""Foreign DiTs the adapters attach to (not part of mamihoi), and shared helpers.

Five kinds (``DIT_KINDS``), each with ``forward(x [B, T, feat], t [B], padding [B, T] bool | None)``, a ``kind``, the
path of its block list (``stack_path``) and the options the adapters attach with (``attach_options``):
``"mdm"`` and ``"adaln"`` below, and ``"chois"``, ``"hf"``, ``"diffusers"`` rebuilt from other people's real code in
``_foreign_blocks.py`` (blocks returning tuples, taking their tokens by keyword, a time token first).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tests.adapters._foreign_blocks import BlockCall, ChoisLike, DiffusersDiT, HFStyleDiT, StackDiT, sinusoid

DIT_KINDS: tuple[str, ...] = ("mdm", "adaln", "chois", "hf", "diffusers")


class MDMLike(nn.Module):
    """Sequence-first nn.TransformerEncoder with a time token prepended (layout "tbd", prefix_tokens=1)."""

    kind = "mdm"
    stack_path = "encoder.layers"
    attach_options = {"layout": "tbd", "prefix_tokens": 1}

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


class AdaLNDiT(StackDiT):
    """Batch-first DiT whose blocks take (x, c); no prefix tokens."""

    kind = "adaln"
    stack_path = "blocks"
    attach_options = {"layout": "btd", "prefix_tokens": 0}

    def __init__(self, feat: int = 10, dim: int = 32, heads: int = 4, layers: int = 3) -> None:
        super().__init__()
        self.dim = dim
        self.inp = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.blocks = nn.ModuleList(AdaLNBlock(dim, heads) for _ in range(layers))
        self.final = nn.Linear(dim, feat)

    def embed(self, x: Tensor, t: Tensor, padding: Tensor | None) -> tuple[Tensor, BlockCall]:
        c = self.time(sinusoid(t, self.dim, self.inp.weight.dtype))
        return self.inp(x), lambda block, h: block(h, c, key_padding_mask=padding)

    def head(self, tokens: Tensor) -> Tensor:
        return self.final(tokens)


def perturb_(module: nn.Module, *, seed: int, std: float = 0.2) -> nn.Module:
    """Add noise to every parameter (so zero-initialised layers, e.g. adaLN-Zero, do something), in place."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.add_(torch.randn(parameter.shape, generator=generator, dtype=parameter.dtype) * std)
    return module


_CLASSES = {cls.kind: cls for cls in (MDMLike, AdaLNDiT, ChoisLike, HFStyleDiT, DiffusersDiT)}


def trained_dit(kind: str, *, seed: int = 0, **kwargs) -> nn.Module:
    """A small DiT of ``kind`` (one of ``DIT_KINDS``) with non-trivial weights, in eval mode."""
    torch.manual_seed(seed)
    return perturb_(_CLASSES[kind](**kwargs), seed=seed + 1).eval()


def dit_blocks(model: nn.Module) -> nn.ModuleList:
    return model.get_submodule(model.stack_path)


def attach_options(model: nn.Module) -> dict:
    return dict(model.attach_options)
