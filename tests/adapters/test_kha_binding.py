"""KHA.attach(inject_into=...) and kha.condition(copy_input=...) on foreign DiTs: the released in-layer injection
written out, identity at init, removal, equality with explicit composition, and the errors."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import attach_options, dit_blocks, perturb_, sinusoid, trained_dit
from mamihoi.adapters import KHA
from mamihoi.adapters._surgery import base_class

HINT = 4


def _perturbed_kha(blocks, seed: int = 7) -> KHA:
    return perturb_(KHA.from_blocks(blocks, hint_dim=HINT), seed=seed)


def _inputs(seed: int = 0, batch: int = 2, frames: int = 6):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, frames, 10, generator=g), torch.randint(0, 1000, (batch,), generator=g),
            torch.randn(batch, frames, HINT, generator=g))


def _mdm_tokens(model, x, t):
    time_token = model.time(sinusoid(t, model.dim, model.inp.weight.dtype))[None]
    return torch.cat([time_token, model.inp(x).transpose(0, 1)], dim=0)  # [1 + T, B, D]


def _released_layer(layer: nn.TransformerEncoderLayer, x, control):
    """DON738110198/MaMi-HOI manip/model/control_GAPA_transformer_module.py, DecoderLayer.forward, on a post-norm
    nn.TransformerEncoderLayer: y = LN1(x + attn(x)) + control ; out = LN2(y + W2 act(W1 y)) (eval: no dropout).
    LayerNorms written with F.layer_norm so the hooked norm1 is not called."""
    attn = layer.self_attn(x, x, x, need_weights=False)[0]
    y = F.layer_norm(x + attn, (x.shape[-1],), layer.norm1.weight, layer.norm1.bias, layer.norm1.eps) + control
    ff = layer.linear2(F.relu(layer.linear1(y)))
    return F.layer_norm(y + ff, (x.shape[-1],), layer.norm2.weight, layer.norm2.bias, layer.norm2.eps)


@pytest.mark.parametrize("grad", [True, False])
def test_inject_into_norm1_is_the_released_decoder_layer(grad: bool) -> None:
    model = trained_dit("mdm")
    layers = model.encoder.layers
    kha = _perturbed_kha(layers)
    x, t, hint = _inputs()
    with torch.set_grad_enabled(grad):
        tokens = _mdm_tokens(model, x, t)
        state = tokens + torch.cat([torch.zeros_like(tokens[:1]), kha.hint_encoder(hint).transpose(0, 1)])
        expected = tokens
        for copy_layer, zero, layer in zip(kha.blocks, kha.zero_linears, layers):
            state = copy_layer(state)
            expected = _released_layer(layer, expected, zero(state))
        expected = model.out(expected[1:]).transpose(0, 1)
        with kha.attach(layers, layout="tbd", prefix_tokens=1, inject_into="norm1"), kha.condition(hint):
            hooked = model(x, t)
        with kha.attach(layers, layout="tbd", prefix_tokens=1), kha.condition(hint):
            other = model(x, t)
    # the released layer written out (F.layer_norm, no fused fast path) against the hooked nn.TransformerEncoderLayer
    assert_rounding_close(hooked, expected, n=fan_in(model) + fan_in(kha) + len(layers) * (1 + x.shape[1]))
    assert not torch.allclose(other, hooked, atol=1e-3)  # the injection point matters


# the points: after attention, before the feed-forward (the release's injection point) in each block structure;
# CHOIS's attention returns (tokens, weights) and its feed-forward the tokens
@pytest.mark.parametrize("kind,point", [("mdm", "norm1"), ("adaln", "norm2"), ("chois", "self_attn"),
                                        ("chois", "pos_ffn"), ("hf", "ln_2"), ("diffusers", "attn1")])
def test_inject_into_is_exact_identity_at_init_and_remove_restores(kind: str, point: str) -> None:
    model = trained_dit(kind)
    blocks = dit_blocks(model)
    x, t, hint = _inputs()
    plain = model(x, t)
    kha = KHA.from_blocks(blocks, hint_dim=HINT)
    point_class = type(blocks[0].get_submodule(point))
    handle = kha.attach(blocks, inject_into=point, **attach_options(model))
    assert type(blocks[0].get_submodule(point)) is not point_class  # marked while hooked
    with kha.condition(hint):
        assert torch.equal(model(x, t), plain)
    perturb_(kha, seed=2)
    with kha.condition(hint):
        assert not torch.allclose(model(x, t), plain, atol=1e-4)  # the residual does reach the block
    handle.remove()
    assert all(type(block.get_submodule(point)) is point_class for block in blocks)
    assert all(not block.get_submodule(point)._forward_hooks for block in blocks)
    assert torch.equal(model(x, t), plain)


def test_a_list_of_modules_equals_the_name() -> None:
    model = trained_dit("adaln")
    kha = _perturbed_kha(model.blocks)
    x, t, hint = _inputs()
    with kha.attach(model.blocks, inject_into="norm2"), kha.condition(hint):
        by_name = model(x, t)
    with kha.attach(model.blocks, inject_into=[block.norm2 for block in model.blocks]), kha.condition(hint):
        by_list = model(x, t)
    assert torch.equal(by_name, by_list)


def test_copy_input_replaces_the_copy_stack_input() -> None:
    """Hooked with condition(copy_input=z) == the explicit composition: residuals of the copy run on z + hint."""
    model = trained_dit("adaln")
    kha = _perturbed_kha(model.blocks)
    x, t, hint = _inputs()
    z = torch.randn(2, 6, model.dim, generator=torch.Generator().manual_seed(3))
    c = model.time(sinusoid(t, model.dim))
    state, h = z + kha.hint_encoder(hint), model.inp(x)
    for copy_block, zero, block in zip(kha.blocks, kha.zero_linears, model.blocks):
        state = copy_block(state, c)
        h = block(h, c) + zero(state)
    expected = model.final(h)
    with kha.attach(model.blocks):
        with kha.condition(hint, copy_input=z):
            hooked = model(x, t)
        with kha.condition(hint):
            default = model(x, t)
    assert_rounding_close(hooked, expected, n=fan_in(model) + fan_in(kha) + len(model.blocks) * x.shape[1])
    assert not torch.allclose(default, hooked, atol=1e-3)
    with kha.attach(model.blocks), kha.condition(hint, copy_input=z[:, :5]):
        with pytest.raises(ValueError, match=r"copy_input has shape \(2, 5, 32\) but main block 0's input"):
            model(x, t)
    with pytest.raises(ValueError, match="copy_input must be a tensor"):
        kha.condition(hint, copy_input=z[..., :7]).__enter__()


def test_the_injection_point_called_outside_its_block_is_left_alone() -> None:
    model = trained_dit("mdm")
    layers = model.encoder.layers
    kha = _perturbed_kha(layers)
    tokens = torch.randn(7, 2, model.dim)
    plain = layers[1].norm1(tokens)
    with kha.attach(layers, layout="tbd", prefix_tokens=1, inject_into="norm1"):
        assert torch.equal(layers[1].norm1(tokens), plain)  # no stack forward is running
        with kha.condition(torch.randn(2, 6, HINT)):
            assert torch.equal(layers[1].norm1(tokens), plain)


class _Norms(nn.Module):
    """A pre-norm block that calls its LayerNorm ``calls`` times (twice: like the README's adaLN example; never:
    like a fused path that skips the submodule)."""

    def __init__(self, calls: int, dim: int = 8) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = nn.Linear(dim, dim)
        self.calls = calls

    def forward(self, x):
        for _ in range(self.calls):
            x = x + self.mlp(self.norm(x))
        return x


def test_errors_name_the_problem() -> None:
    model = trained_dit("adaln")
    blocks = model.blocks
    kha = KHA.from_blocks(blocks, hint_dim=HINT)
    with pytest.raises(ValueError, match="block 0 \\(AdaLNBlock\\) has no submodule 'norm9'"):
        kha.attach(blocks, inject_into="norm9")
    with pytest.raises(ValueError, match=r"inject_into\[1\] \(LayerNorm\) is not a submodule of block 1"):
        kha.attach(blocks, inject_into=[blocks[0].norm1, blocks[0].norm2, blocks[2].norm1])
    with pytest.raises(ValueError, match="inject_into has 2 modules for 3 blocks"):
        kha.attach(blocks, inject_into=[blocks[0].norm1, blocks[1].norm1])
    with pytest.raises(ValueError, match="is block 0 itself"):
        kha.attach(blocks, inject_into=[blocks[0], blocks[1].norm1, blocks[2].norm1])
    with kha.attach(blocks, inject_into=[b.mlp[0] for b in blocks]), kha.condition(torch.randn(2, 6, HINT)):
        with pytest.raises(ValueError, match=r"residual \(2, 6, 32\) does not match the tokens \(2, 6, 64\) in its "
                                              r"output of the injection point Linear of main block 0"):
            model(*_inputs()[:2])
    assert kha.attachment is None and all(base_class(b.norm1) is type(b.norm1) for b in blocks)

    twice = nn.ModuleList([_Norms(2)])
    kha2 = KHA.from_blocks(twice, hint_dim=HINT)
    with kha2.attach(twice, inject_into="norm"), kha2.condition(torch.randn(1, 3, HINT)):
        with pytest.raises(RuntimeError, match="injection point of block 0 \\(LayerNorm\\) ran a second time"):
            twice[0](torch.randn(1, 3, 8))
    skipping = nn.ModuleList([_Norms(1), _Norms(0)])
    kha3 = KHA.from_blocks(skipping, hint_dim=HINT)
    with kha3.attach(skipping, inject_into="norm"), kha3.condition(torch.randn(1, 3, HINT)):
        x = skipping[0](torch.randn(1, 3, 8))
        with pytest.raises(RuntimeError, match="main block 1 \\(_Norms\\) returned without calling its "
                                               "injection point LayerNorm"):
            skipping[1](x)


def test_nested_tensors_are_refused_with_inject_into() -> None:
    layer = nn.TransformerEncoderLayer(16, 4, 32, batch_first=True)
    encoder = nn.TransformerEncoder(layer, 2).eval()
    kha = KHA.from_blocks(encoder.layers, hint_dim=HINT)
    pad = torch.tensor([[False] * 5, [False] * 3 + [True] * 2])
    with kha.attach(encoder.layers, inject_into="norm1"), torch.no_grad(), kha.condition(torch.randn(2, 5, HINT)):
        with pytest.raises(RuntimeError, match="enable_nested_tensor=False"):
            encoder(torch.randn(2, 5, 16), src_key_padding_mask=pad)


def test_deepcopy_of_an_attached_model_keeps_the_injection() -> None:
    model = trained_dit("adaln")
    kha = _perturbed_kha(model.blocks)
    x, t, hint = _inputs()
    kha.attach(model.blocks, inject_into="norm2")
    with kha.condition(hint):
        reference = model(x, t)
    model2 = copy.deepcopy(model)
    kha2 = model2.get_submodule("blocks.0.kha")
    with kha2.condition(hint):
        assert torch.equal(model2(x, t), reference)
    kha2.detach()
    assert torch.equal(model2(x, t), trained_dit("adaln")(x, t))
