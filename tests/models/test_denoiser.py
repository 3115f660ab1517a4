"""Backbone: attention against a slow reference, post-LN block, padding, sizes of the released backbone."""

from __future__ import annotations

import math

import pytest
import torch

from tests._tolerance import assert_rounding_close, fan_in
from tests.models._release_sizes import decoder, decoder_layer, linear

from mamihoi.adapters import KHA
from mamihoi.models.denoiser import SelfAttention, TransformerBackbone, TransformerBlock


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def reference_attention(attn: SelfAttention, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Loop over batch and heads, explicit softmax."""
    batch, length, _ = x.shape
    out = torch.zeros(batch, length, attn.heads * attn.dim_head)
    for b in range(batch):
        q = attn.to_q(x[b]).view(length, attn.heads, attn.dim_head)
        k = attn.to_k(x[b]).view(length, attn.heads, attn.dim_head)
        v = attn.to_v(x[b]).view(length, attn.heads, attn.dim_head)
        for h in range(attn.heads):
            scores = q[:, h] @ k[:, h].T / math.sqrt(attn.dim_head)
            if mask is not None:
                scores = scores.masked_fill(~mask[b][None, :], float("-inf"))
            out[b, :, h * attn.dim_head:(h + 1) * attn.dim_head] = scores.softmax(-1) @ v[:, h]
    return attn.to_out(out)


@pytest.mark.parametrize("masked", [False, True])
def test_attention_matches_reference(masked: bool) -> None:
    torch.manual_seed(0)
    attn = SelfAttention(12, heads=3, dim_head=5, dropout=0.5).eval()
    x = torch.randn(2, 7, 12)
    mask = torch.tensor([[True] * 7, [True] * 4 + [False] * 3]) if masked else None
    assert_rounding_close(attn(x, mask), reference_attention(attn, x, mask), n=fan_in(attn) + x.shape[1])


def _layer_norm(x: torch.Tensor, norm: torch.nn.LayerNorm) -> torch.Tensor:
    """LayerNorm written out: biased variance over the last axis, then the affine."""
    mean = x.mean(-1, keepdim=True)
    var = ((x - mean) ** 2).mean(-1, keepdim=True)
    return (x - mean) / torch.sqrt(var + norm.eps) * norm.weight + norm.bias


def test_block_is_post_layernorm() -> None:
    """The block equals lijiaman/chois_release ``manip/model/transformer_module.py`` ``DecoderLayer`` written out
    with raw tensor ops: ``MultiHeadAttention`` returns ``layer_norm(fc(attn) + x)``, then
    ``PositionwiseFeedForward`` returns ``layer_norm(w_2(relu(w_1(h))) + h)`` (post-LN: the norm after each
    residual sum). Norm affines are perturbed so that a swapped or missing norm shows; a pre-LN block
    (``x + attn(norm(x))``) gives different values (checked)."""
    torch.manual_seed(0)
    block = TransformerBlock(12, heads=2, dim_head=4, ff_dim=9, dropout=0.3).eval()
    with torch.no_grad():
        for norm in (block.attn_norm, block.ff_norm):
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.normal_()
    x = torch.randn(2, 5, 12)
    w1, w2 = block.ff[0], block.ff[2]

    def ff(h: torch.Tensor) -> torch.Tensor:
        return torch.relu(h @ w1.weight.T + w1.bias) @ w2.weight.T + w2.bias

    with torch.no_grad():
        h = _layer_norm(reference_attention(block.attn, x, None) + x, block.attn_norm)
        expected = _layer_norm(ff(h) + h, block.ff_norm)
        assert_rounding_close(block(x), expected, n=fan_in(block) + x.shape[1])
        pre = x + reference_attention(block.attn, _layer_norm(x, block.attn_norm), None)
        pre = pre + ff(_layer_norm(pre, block.ff_norm))
        assert (block(x) - pre).abs().max() > 0.1


def test_released_backbone_sizes() -> None:
    """Counts of the released layers (lijiaman/chois_release manip/model/transformer_module.py, derived in
    _release_sizes.py from the layer definitions): 2,628,096 per block, q/k/v/fc with bias, ReLU feed-forward."""
    block = TransformerBlock(512, heads=4, dim_head=256, ff_dim=512)
    assert count(block) == decoder_layer() == 2_628_096
    assert all(lin.bias is not None for lin in (block.attn.to_q, block.attn.to_k, block.attn.to_v, block.attn.to_out))
    assert isinstance(block.ff[1], torch.nn.ReLU)
    backbone = TransformerBackbone(696, 220)
    sizes = decoder()
    assert count(backbone.input_proj) == sizes["start_conv"] == 356_864
    assert count(backbone.blocks) == sizes["layers"] == 10_512_384
    assert count(backbone.output_proj) == linear(512, 220)
    assert "positions" not in backbone.state_dict()  # a buffer rebuilt from the sizes
    # the switch back to the bias-free layout of older checkpoints
    plain = TransformerBlock(512, attention_bias=False, activation="gelu")
    assert count(block) - count(plain) == 3 * 1024 + 512 and isinstance(plain.ff[1], torch.nn.GELU)


def test_attention_init_follows_the_release() -> None:
    """C transformer_module.py MultiHeadAttention: w_q/w_k/w_v ~ N(0, 2 / (d_model + d_k)), fc Xavier normal."""
    torch.manual_seed(0)
    attn = SelfAttention(512, heads=4, dim_head=256)
    for linear_layer in (attn.to_q, attn.to_k, attn.to_v):
        assert linear_layer.weight.std().item() == pytest.approx(math.sqrt(2 / (512 + 256)), rel=0.02)
    assert attn.to_out.weight.std().item() == pytest.approx(math.sqrt(2 / (1024 + 512)), rel=0.02)


def test_positions_are_the_release_rows_from_one() -> None:
    """C transformer_module.py get_sinusoid_encoding_table + Decoder.forward: token k reads row k + 1 of
    table[p, j] = sin/cos(p / 10000 ** (2 * (j // 2) / d)) (even j sin, odd j cos), row 0 being padding."""
    dim, length = 12, 9
    backbone = TransformerBackbone(3, 3, dim=dim, depth=1, heads=2, dim_head=4, ff_dim=8, max_tokens=length)
    expected = torch.empty(length, dim, dtype=torch.float64)
    for k in range(length):
        for j in range(dim):
            angle = (k + 1) / 10000 ** (2 * (j // 2) / dim)
            expected[k, j] = math.sin(angle) if j % 2 == 0 else math.cos(angle)
    assert_rounding_close(backbone.positions.double(), expected, n=1, dtype=torch.float32)  # float64, rounded
    zero = TransformerBackbone(3, 3, dim=dim, depth=1, heads=2, dim_head=4, ff_dim=8, max_tokens=length,
                               position_offset=0)
    assert torch.allclose(zero.positions[1:], backbone.positions[:-1])


def test_kha_injected_at_attn_norm_enters_before_the_feed_forward() -> None:
    """M control_GAPA_transformer_module.py DecoderLayer.forward: out = pos_ffn(self_attn(x) + control), with
    self_attn = LN(x + fc(attention)) and pos_ffn(y) = LN(y + w_2 relu(w_1 y)); here the control residual comes
    from KHA attached with inject_into="attn_norm" (how MaMiHOI injects it), control = Z(copy(x + hint_mlp(h)))."""
    torch.manual_seed(0)
    blocks = torch.nn.ModuleList([TransformerBlock(12, heads=2, dim_head=4, ff_dim=9)]).eval()
    block = blocks[0]
    kha = KHA.from_blocks(blocks, hint_dim=3)
    with torch.no_grad():
        for p in kha.zero_linears.parameters():
            p.normal_()
    x, hint = torch.randn(2, 5, 12), torch.randn(2, 5, 3)
    plain = block(x)
    control = kha.zero_linears[0](kha.blocks[0](x + kha.hint_encoder(hint)))
    y = torch.nn.functional.layer_norm(x + block.attn(x), (12,), block.attn_norm.weight, block.attn_norm.bias)
    y = y + control
    ff = block.ff[2](torch.relu(block.ff[0](y)))
    expected = torch.nn.functional.layer_norm(y + ff, (12,), block.ff_norm.weight, block.ff_norm.bias)
    with kha.attach(blocks, inject_into="attn_norm"), kha.condition(hint):
        injected = block(x)
    assert_rounding_close(injected, expected, n=fan_in(blocks) + fan_in(kha) + 2 * x.shape[1])
    assert not torch.allclose(plain + control, expected, atol=1e-3)  # not the same as after the block
    assert torch.equal(block(x), plain)  # removed: the plain block again


def test_padded_frames_do_not_reach_valid_outputs() -> None:
    torch.manual_seed(0)
    backbone = TransformerBackbone(6, 4, dim=16, depth=2, heads=2, dim_head=8, ff_dim=16).eval()
    frames = torch.randn(2, 9, 6)
    prefix = torch.randn(2, 1, 16)
    mask = torch.ones(2, 9, dtype=torch.bool)
    mask[0, 5:] = False
    out = backbone(frames, prefix, mask)
    changed = frames.clone()
    changed[0, 5:] = 1e3
    out2 = backbone(changed, prefix, mask)
    assert_rounding_close(out[0, :5], out2[0, :5], n=fan_in(backbone) + len(backbone.blocks) * (1 + frames.shape[1]))
    assert torch.equal(out[1], out2[1])
    assert not torch.allclose(backbone(changed, prefix, None)[0, :5], out[0, :5])  # the mask is what protects them


def test_position_and_shape_errors() -> None:
    backbone = TransformerBackbone(6, 4, dim=16, depth=1, heads=2, dim_head=8, ff_dim=16, max_tokens=8)
    prefix = torch.zeros(1, 1, 16)
    with pytest.raises(ValueError, match="max_tokens=8"):
        backbone(torch.zeros(1, 8, 6), prefix)
    with pytest.raises(ValueError, match=r"frames must have shape \[B, T, 6\]"):
        backbone(torch.zeros(1, 4, 5), prefix)
    with pytest.raises(ValueError, match="prefix must have shape"):
        backbone(torch.zeros(1, 4, 6), torch.zeros(1, 16))
    with pytest.raises(ValueError, match="bool tensor"):
        backbone(torch.zeros(1, 4, 6), prefix, torch.ones(1, 4))
    with pytest.raises(ValueError, match="activation"):
        TransformerBlock(8, activation="swish")  # type: ignore[arg-type]


def test_positions_make_the_model_order_aware() -> None:
    torch.manual_seed(0)
    backbone = TransformerBackbone(3, 3, dim=16, depth=1, heads=2, dim_head=8, ff_dim=16).eval()
    frames = torch.randn(1, 5, 3)
    prefix = torch.randn(1, 1, 16)
    out = backbone(frames, prefix)
    flipped = backbone(frames.flip(1), prefix).flip(1)
    assert not torch.allclose(out, flipped, atol=1e-4)
