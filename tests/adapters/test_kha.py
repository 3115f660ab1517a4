"""KHA: the copy, the hint encoder, zero linears, the standalone residual API and its checks."""

from __future__ import annotations

import warnings

import pytest
import torch
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import AdaLNBlock, perturb_, trained_dit
from mamihoi.adapters import KHA, Tokens


def adaln_blocks(layers: int = 3, dim: int = 16) -> nn.ModuleList:
    torch.manual_seed(0)
    return perturb_(nn.ModuleList(AdaLNBlock(dim, 4) for _ in range(layers)), seed=3).eval()


def test_from_blocks_copies_current_weights_into_independent_trainable_copy() -> None:
    blocks = adaln_blocks()
    blocks.requires_grad_(False)  # a frozen base still gives a trainable copy
    kha = KHA.from_blocks(blocks, hint_dim=7)
    assert len(kha.blocks) == 3 and kha.dim == 16
    for (name, base), (copy_name, twin) in zip(blocks.named_parameters(), kha.blocks.named_parameters()):
        assert name == copy_name
        assert torch.equal(base, twin) and base.data_ptr() != twin.data_ptr()
        assert twin.requires_grad and not base.requires_grad
    with torch.no_grad():
        kha.blocks[0].mlp[0].weight.add_(1.0)
    assert not torch.equal(kha.blocks[0].mlp[0].weight, blocks[0].mlp[0].weight)


def test_copy_weights_false_reinitialises() -> None:
    blocks = adaln_blocks()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every parameter of these blocks has a reset_parameters owner
        kha = KHA.from_blocks(blocks, hint_dim=7, copy_weights=False)
    for base, twin in zip(blocks.parameters(), kha.blocks.parameters()):
        assert base.shape == twin.shape
        if base.dim() > 1:
            assert not torch.allclose(base, twin)


def test_copy_weights_false_warns_about_parameters_it_cannot_reset() -> None:
    class Scaled(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.norm = nn.LayerNorm(8)
            self.gain = nn.Parameter(torch.full((8,), 3.0))

        def forward(self, x):
            return self.norm(x) * self.gain

    with pytest.warns(UserWarning, match="gain"):
        kha = KHA.from_blocks([Scaled()], hint_dim=2, copy_weights=False)
    assert torch.equal(kha.blocks[0].gain, torch.full((8,), 3.0))


def test_width_inference_and_explicit_dim() -> None:
    layer = nn.TransformerEncoderLayer(24, 4, 48)
    assert KHA.from_blocks([layer], hint_dim=3).dim == 24
    with pytest.raises(ValueError, match="pass dim"):
        KHA.from_blocks([nn.Linear(8, 8)], hint_dim=3)
    assert KHA.from_blocks([nn.Linear(8, 8)], hint_dim=3, dim=8).dim == 8


def test_release_sizes_of_hint_encoder_and_zero_linears() -> None:
    layers = [nn.TransformerEncoderLayer(512, 4, 512) for _ in range(4)]
    kha = KHA.from_blocks(layers, hint_dim=220)
    assert sum(p.numel() for p in kha.hint_encoder.parameters()) == 375_808
    assert sum(p.numel() for p in kha.zero_linears.parameters()) == 1_050_624
    assert sum(p.numel() for p in kha.blocks.parameters()) == sum(p.numel() for l in layers for p in l.parameters())


def test_residuals_are_exactly_zero_at_init_and_grad_reaches_zero_linears() -> None:
    blocks = adaln_blocks()
    kha = KHA.from_blocks(blocks, hint_dim=7)
    x, c, hint = torch.randn(2, 5, 16), torch.randn(2, 16), torch.randn(2, 5, 7)
    residuals = kha(x, hint, c)
    assert len(residuals) == 3
    assert all(torch.equal(r, torch.zeros(2, 5, 16)) for r in residuals)
    sum((r * torch.randn_like(r)).sum() for r in residuals).backward()
    for linear in kha.zero_linears:
        assert linear.weight.grad.abs().sum() > 0 and linear.bias.grad.abs().sum() > 0


def test_forward_equals_copy_stack_written_out() -> None:
    blocks = adaln_blocks()
    kha = perturb_(KHA.from_blocks(blocks, hint_dim=7, scale=0.7), seed=5)
    x, c, hint = torch.randn(2, 5, 16), torch.randn(2, 16), torch.randn(2, 5, 7)
    pad = torch.tensor([[False] * 5, [False, False, False, True, True]])
    residuals = kha(x, hint, c, key_padding_mask=pad)
    state = x + kha.hint_encoder(hint)
    for index, block in enumerate(kha.blocks):
        state = block(state, c, key_padding_mask=pad)
        torch.testing.assert_close(residuals[index], 0.7 * kha.zero_linears[index](state))
    assert residuals[-1].abs().max() > 1e-3
    # the extra arguments matter: without the mask the copy computes something else
    assert not torch.allclose(kha(x, hint, c)[-1], residuals[-1])


def test_scale_multiplies_residuals() -> None:
    kha = perturb_(KHA.from_blocks(adaln_blocks(), hint_dim=7), seed=5)
    x, c, hint = torch.randn(2, 5, 16), torch.randn(2, 16), torch.randn(2, 5, 7)
    full = kha(x, hint, c)
    half = kha(x, hint, c, scale=0.5)
    kha.scale = 0.0
    zero = kha(x, hint, c)
    for f, h, z in zip(full, half, zero):
        torch.testing.assert_close(h, 0.5 * f)
        assert torch.equal(z, torch.zeros_like(z))


def test_every_frame_hint_is_used_on_frame_tokens_only() -> None:
    layer = nn.TransformerEncoderLayer(16, 4, 32, dropout=0.0)
    kha = perturb_(KHA.from_blocks([layer], hint_dim=5), seed=2)
    tokens = torch.randn(1 + 6, 3, 16)  # "tbd" with a time token first
    hint = torch.randn(3, 6, 5)
    base = kha.copy_stack_input(tokens, hint, prefix_tokens=1, layout="tbd")
    assert torch.equal(base[0], tokens[0])  # the prefix token is untouched
    torch.testing.assert_close(base[1:], tokens[1:] + kha.hint_encoder(hint).transpose(0, 1))
    changed = hint.clone()
    changed[1, 4] += 1.0  # sequence 1, frame 4 -> token 5
    moved = kha.copy_stack_input(tokens, changed, prefix_tokens=1, layout="tbd")
    differs = (moved != base).any(-1)
    assert differs[5, 1] and differs.sum() == 1


def test_state_dict_round_trip() -> None:
    kha = perturb_(KHA.from_blocks(adaln_blocks(), hint_dim=7), seed=5)
    fresh = KHA.from_blocks(adaln_blocks(), hint_dim=7, copy_weights=False)
    fresh.load_state_dict(kha.state_dict())
    x, c, hint = torch.randn(2, 5, 16), torch.randn(2, 16), torch.randn(2, 5, 7)
    for a, b in zip(kha(x, hint, c), fresh(x, hint, c)):
        assert torch.equal(a, b)
    with pytest.raises(RuntimeError, match="Missing key"):
        KHA.from_blocks(adaln_blocks(layers=4), hint_dim=7).load_state_dict(kha.state_dict())


def test_works_on_transformer_encoder_layers_sequence_first() -> None:
    """Sequence-first ("tbd") residuals equal, transposed, those of the same KHA on batch-first copies of the
    same layers fed the same tokens batch-first: the layout moves axes and nothing else (a hint read along the
    wrong axis, or the prefix token taken from the batch axis, changes the values)."""
    model = trained_dit("mdm")
    kha = perturb_(KHA.from_blocks(model.encoder.layers, hint_dim=4), seed=1)
    tokens, hint = torch.randn(1 + 5, 2, 32), torch.randn(2, 5, 4)
    residuals = kha(tokens, hint, prefix_tokens=1, layout="tbd")
    assert [tuple(r.shape) for r in residuals] == [(6, 2, 32)] * 3
    batch_first = []
    for layer in model.encoder.layers:
        twin = nn.TransformerEncoderLayer(32, 4, dim_feedforward=64, dropout=0.0, batch_first=True)
        twin.load_state_dict(layer.state_dict())
        batch_first.append(twin.eval())
    twin_kha = KHA.from_blocks(batch_first, hint_dim=4)
    twin_kha.load_state_dict(kha.state_dict())
    twin_residuals = twin_kha(tokens.transpose(0, 1), hint, prefix_tokens=1, layout="btd")
    for a, b in zip(residuals, twin_residuals, strict=True):
        assert a.abs().max() > 1e-3  # perturbed: the residuals are not the zero init
        assert_rounding_close(a, b.transpose(0, 1), n=fan_in(kha) + len(batch_first) * tokens.shape[0])


@pytest.mark.parametrize(
    "x_shape,hint_shape,prefix,match",
    [
        ((2, 5, 16), (2, 5), 0, "rank 3"),
        ((2, 5, 16), (3, 5, 7), 0, "batch size 3"),
        ((2, 5, 16), (2, 4, 7), 0, "4 tokens but the blocks see 5"),
        ((2, 6, 16), (2, 6, 7), 1, "6 tokens but the blocks see 5"),
        ((2, 5, 16), (2, 5, 6), 0, "hint_dim=7"),
        ((2, 5, 15), (2, 5, 7), 0, "15 features"),
        ((2, 5, 16), (2, 5, 7), 5, "no frame tokens"),
        ((2, 16), (2, 5, 7), 0, "rank 3"),
    ],
)
def test_bad_inputs_are_named(x_shape, hint_shape, prefix, match) -> None:
    kha = KHA.from_blocks(adaln_blocks(), hint_dim=7)
    with pytest.raises(ValueError, match=match):
        kha(torch.randn(*x_shape), torch.randn(*hint_shape), torch.randn(2, 16), prefix_tokens=prefix)


def test_non_finite_hint_and_bad_layout_are_rejected() -> None:
    kha = KHA.from_blocks(adaln_blocks(), hint_dim=7, check_inputs=True)
    hint = torch.randn(2, 5, 7)
    hint[0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        kha(torch.randn(2, 5, 16), hint, torch.randn(2, 16))
    with pytest.raises(ValueError, match="layout"):
        kha(torch.randn(2, 5, 16), hint.nan_to_num(), torch.randn(2, 16), layout="bdt")


def test_forward_keeps_the_tokens_of_structured_outputs_and_names_the_option_otherwise() -> None:
    class TupleBlock(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.norm = nn.LayerNorm(8)

        def forward(self, x, gain):
            return (x + self.norm(x) * gain, "extra")

    class NoTensorBlock(TupleBlock):
        def forward(self, x, gain):
            return ("only", "strings")

    blocks = perturb_(nn.ModuleList([TupleBlock(), TupleBlock()]), seed=3)
    kha = perturb_(KHA.from_blocks(blocks, hint_dim=2), seed=4)
    x, hint = torch.randn(1, 3, 8), torch.randn(1, 3, 2)
    # slow reference: the copy stack written out by hand (Eq. 6), element 0 of each block's output carried on
    state = x + kha.hint_encoder(hint)
    expected = []
    for block, zero in zip(kha.blocks, kha.zero_linears):
        state = state + block.norm(state) * 0.5
        expected.append(zero(state))
    for got, want in zip(kha(x, hint, 0.5), expected):
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    for got, want in zip(kha(x, hint, tokens=Tokens(arg="x", out=0), gain=0.5), expected):  # tokens by keyword
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    bad = KHA.from_blocks([NoTensorBlock()], hint_dim=2)
    with pytest.raises(TypeError, match=r"copy block 0 \(NoTensorBlock\) returned tuple holding no tensor; pass "
                                        r"tokens=Tokens\(out="):
        bad(x, hint, 0.5)


def test_from_blocks_rejects_bad_sequences() -> None:
    block = AdaLNBlock(16, 4)
    with pytest.raises(TypeError, match="single module"):
        KHA.from_blocks(block, hint_dim=3)
    with pytest.raises(ValueError, match="more than once"):
        KHA.from_blocks([block, block], hint_dim=3)
    with pytest.raises(ValueError, match="empty"):
        KHA.from_blocks([], hint_dim=3)
