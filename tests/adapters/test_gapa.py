"""GAPA: Eq. 4-5 against a naive reference, identity at init, masking, numerics, gradients, sizes."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import perturb_
from mamihoi.adapters import GAPA, debug_checks


def naive_gapa(gapa: GAPA, motion, geometry, mask=None):
    """Eq. 4-5 written out directly, materialising delta [B, h, T, K, c] and psi(delta) [B, h, T, K, dh]."""
    b, t, _ = motion.shape
    k_tokens = geometry.shape[1]
    h, dh, c = gapa.heads, gapa.dim_head, gapa.coord_dim
    normed = gapa.motion_norm(motion)
    q = gapa.to_q(normed).view(b, t, h, dh).permute(0, 2, 1, 3)
    k = gapa.to_k(geometry).view(b, k_tokens, h, dh).permute(0, 2, 1, 3)
    v = gapa.to_v(geometry).view(b, k_tokens, h, dh).permute(0, 2, 1, 3)
    p_mot = gapa.phi_motion(normed).view(b, t, h, c).permute(0, 2, 1, 3)
    p_obj = gapa.phi_object(geometry).view(b, k_tokens, h, c).permute(0, 2, 1, 3)
    delta = p_mot[:, :, :, None, :] - p_obj[:, :, None, :, :]
    scores = q @ k.transpose(-1, -2) / math.sqrt(dh) - gapa.gamma * delta.pow(2).sum(-1)
    if mask is not None:
        scores = scores.masked_fill(~mask[:, None, None, :], float("-inf"))
    attention = torch.softmax(scores, dim=-1).nan_to_num(0.0)  # fully masked rows -> 0
    psi = gapa.psi_out(torch.relu(gapa.psi_in(delta)))
    context = (attention[..., None] * (v[:, :, None] + psi)).sum(-2)
    return motion + gapa.to_out(context.permute(0, 2, 1, 3).reshape(b, t, h * dh)), attention


def random_gapa(seed=0, **kwargs) -> GAPA:
    torch.manual_seed(seed)
    options = dict(dim=16, geometry_dim=12, heads=2, dim_head=8, psi_hidden=10)
    options.update(kwargs)
    gapa = GAPA(**options)
    perturb_(gapa, seed=seed, std=0.3)
    return gapa


def test_release_parameter_count() -> None:
    gapa = GAPA(512, 512, heads=4, dim_head=256)
    assert sum(p.numel() for p in gapa.parameters()) == 2_147_609


def test_gamma_is_positive_float_at_init_value() -> None:
    gapa = GAPA(8, 8, gamma_init=10.0)
    assert gapa.gamma.dtype == torch.float32
    assert gapa.gamma.item() == pytest.approx(10.0, rel=1e-6)
    gapa.gamma_raw.data.fill_(-50.0)
    assert gapa.gamma.item() > 0


@pytest.mark.parametrize("tokens", [1, 5])
def test_identity_at_init(tokens: int) -> None:
    torch.manual_seed(0)
    gapa = GAPA(16, 12, heads=2, dim_head=8)
    motion, geometry = torch.randn(3, 7, 16) * 5, torch.randn(3, tokens, 12)
    assert torch.equal(gapa(motion, geometry), motion)
    gapa.train()
    assert torch.equal(gapa(motion, geometry), motion)


@pytest.mark.parametrize("chunk_size", [None, 1, 3, 100])
@pytest.mark.parametrize("tokens", [1, 6])
def test_matches_naive_reference(chunk_size, tokens: int) -> None:
    gapa = random_gapa(chunk_size=chunk_size).double()
    motion, geometry = torch.randn(2, 7, 16, dtype=torch.float64), torch.randn(2, tokens, 12, dtype=torch.float64)
    out, attention = gapa(motion, geometry, return_attention=True)
    expected, expected_attention = naive_gapa(gapa, motion, geometry)
    assert not torch.allclose(out, motion, atol=1e-3)  # the residual is non-trivial
    assert_rounding_close(out, expected, n=fan_in(gapa) + tokens)
    assert_rounding_close(attention, expected_attention, n=fan_in(gapa) + tokens)


def test_matches_naive_reference_with_mask_and_auto_chunks() -> None:
    # max_chunk_elements small enough that the automatic chunking splits T=9 into several chunks.
    gapa = random_gapa(max_chunk_elements=2 * 2 * 5 * 10 * 2).double()
    motion, geometry = torch.randn(2, 9, 16, dtype=torch.float64), torch.randn(2, 5, 12, dtype=torch.float64)
    mask = torch.tensor([[True, False, True, True, False], [False, False, True, False, False]])
    out, attention = gapa(motion, geometry, mask, return_attention=True)
    expected, _ = naive_gapa(gapa, motion, geometry, mask)
    assert_rounding_close(out, expected, n=fan_in(gapa) + geometry.shape[1])
    assert torch.all(attention[~mask[:, None, None, :].expand_as(attention)] == 0)


def test_chunked_gradients_match_unchunked() -> None:
    gapa = random_gapa().double()
    motion = torch.randn(2, 7, 16, dtype=torch.float64, requires_grad=True)
    geometry = torch.randn(2, 6, 12, dtype=torch.float64)
    grads = []
    for chunk in (None, 2):
        gapa.chunk_size = chunk
        gapa.zero_grad()
        motion.grad = None
        gapa(motion, geometry).pow(2).sum().backward()
        grads.append([motion.grad.clone()] + [p.grad.clone() for p in gapa.parameters()])
    # backward retraces the forward, and parameter gradients also sum over the B * T frames
    n = 2 * (fan_in(gapa) + geometry.shape[1]) + motion.shape[0] * motion.shape[1]
    for a, b in zip(*grads):
        assert_rounding_close(a, b, n=n)


def test_one_token_mode_weights_are_exactly_one() -> None:
    gapa = random_gapa()
    _, attention = gapa(torch.randn(2, 5, 16), torch.randn(2, 1, 12), return_attention=True)
    assert torch.equal(attention, torch.ones(2, 2, 5, 1))
    gapa.gamma_raw.data.fill_(3.0)  # gamma is irrelevant with one token
    _, again = gapa(torch.randn(2, 5, 16), torch.randn(2, 1, 12), return_attention=True)
    assert torch.equal(again, attention)


def test_dense_attention_depends_on_gamma_and_distance() -> None:
    gapa = random_gapa()
    motion, geometry = torch.randn(2, 5, 16), torch.randn(2, 8, 12)
    _, attention = gapa(motion, geometry, return_attention=True)
    gapa.gamma_raw.data.fill_(-3.0)  # gamma ~ 0.05
    _, weak = gapa(motion, geometry, return_attention=True)
    assert (attention - weak).abs().max() > 1e-2
    # With Q K^T removed, the weights are a softmax of -gamma * squared distance: nearest token wins.
    with torch.no_grad():
        gapa.to_q.weight.zero_()
        gapa.to_q.bias.zero_()
    gapa.gamma_raw.data.fill_(8.0)
    _, spatial = gapa(motion, geometry, return_attention=True)
    p_mot = gapa.phi_motion(gapa.motion_norm(motion)).view(2, 5, 2, 3).transpose(1, 2)
    p_obj = gapa.phi_object(geometry).view(2, 8, 2, 3).transpose(1, 2)
    nearest = torch.cdist(p_mot, p_obj).argmin(-1)
    assert torch.equal(spatial.argmax(-1), nearest)


def test_masked_tokens_get_zero_weight_and_are_ignored() -> None:
    gapa = random_gapa()
    motion, geometry = torch.randn(2, 4, 16), torch.randn(2, 6, 12)
    mask = torch.tensor([[True, True, False, True, False, True], [True] * 6])
    out, attention = gapa(motion, geometry, mask, return_attention=True)
    assert torch.all(attention[0, :, :, ~mask[0]] == 0)
    poisoned = geometry.clone()
    poisoned[0, ~mask[0]] = float("nan")
    poisoned_out = gapa(motion, poisoned, mask)
    assert torch.equal(poisoned_out, out)
    torch.testing.assert_close(attention.sum(-1), torch.ones(2, 2, 4))


def test_fully_masked_row_gives_zero_context() -> None:
    gapa = random_gapa()
    motion, geometry = torch.randn(2, 4, 16), torch.randn(2, 3, 12)
    mask = torch.tensor([[False, False, False], [True, False, True]])
    out, attention = gapa(motion, geometry, mask, return_attention=True)
    assert torch.isfinite(out).all()
    assert torch.equal(attention[0], torch.zeros_like(attention[0]))
    # zero context -> only the output bias is added
    torch.testing.assert_close(out[0], motion[0] + gapa.to_out.bias.detach())
    out.square().sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in gapa.parameters())


def test_large_inputs_stay_finite() -> None:
    gapa = random_gapa()
    motion, geometry = torch.randn(2, 6, 16) * 1e4, torch.randn(2, 5, 12) * 1e4
    gapa.gamma_raw.data.fill_(50.0)
    out, attention = gapa(motion, geometry, torch.tensor([[True] * 5, [False] * 5]), return_attention=True)
    assert torch.isfinite(out).all() and torch.isfinite(attention).all()


def test_bf16_autocast_runs_with_fp32_attention() -> None:
    gapa = random_gapa()
    motion, geometry = torch.randn(2, 6, 16), torch.randn(2, 5, 12)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out, attention = gapa(motion, geometry, return_attention=True)
        out.float().sum().backward()
    assert attention.dtype == torch.float32
    assert out.dtype == motion.dtype
    assert torch.isfinite(out).all()
    assert all(torch.isfinite(p.grad).all() for p in gapa.parameters() if p.grad is not None)
    assert_rounding_close(out, gapa(motion, geometry), n=fan_in(gapa) + geometry.shape[1], dtype=torch.bfloat16)


def test_gradients_at_init_and_gamma_gradient_in_dense_mode() -> None:
    torch.manual_seed(0)
    gapa = GAPA(16, 12, heads=2, dim_head=8)
    motion, geometry = torch.randn(2, 5, 16), torch.randn(2, 6, 12)
    (gapa(motion, geometry) * torch.randn(2, 5, 16)).sum().backward()
    assert gapa.to_out.weight.grad.abs().sum() > 0
    assert gapa.to_out.bias.grad.abs().sum() > 0
    # once the output projection is non-zero (e.g. after a step), gamma is trained by dense geometry...
    gapa.zero_grad()
    with torch.no_grad():
        gapa.to_out.weight.normal_(0, 0.1)
    (gapa(motion, geometry) * torch.randn(2, 5, 16)).sum().backward()
    assert gapa.gamma_raw.grad.abs() > 0
    assert gapa.psi_in.weight.grad.abs().sum() > 0
    # ...and not by one token, whose attention weight is exactly 1.
    gapa.zero_grad()
    (gapa(motion, geometry[:, :1]) * torch.randn(2, 5, 16)).sum().backward()
    assert gapa.gamma_raw.grad is None or gapa.gamma_raw.grad.abs() == 0


@pytest.mark.parametrize(
    "batch,frames,tokens,dim,geometry_dim,heads,dim_head,coord_dim",
    [(1, 1, 1, 8, 4, 1, 4, 3), (3, 11, 7, 24, 10, 3, 5, 2), (2, 4, 33, 16, 16, 4, 16, 4)],
)
def test_shapes_across_sizes(batch, frames, tokens, dim, geometry_dim, heads, dim_head, coord_dim) -> None:
    gapa = GAPA(dim, geometry_dim, heads=heads, dim_head=dim_head, coord_dim=coord_dim, psi_hidden=6)
    perturb_(gapa, seed=1)
    out, attention = gapa(torch.randn(batch, frames, dim), torch.randn(batch, tokens, geometry_dim),
                          return_attention=True)
    assert out.shape == (batch, frames, dim)
    assert attention.shape == (batch, heads, frames, tokens)


def test_state_dict_round_trip() -> None:
    gapa = random_gapa()
    other = GAPA(16, 12, heads=2, dim_head=8, psi_hidden=10)
    other.load_state_dict(gapa.state_dict())
    motion, geometry = torch.randn(2, 5, 16), torch.randn(2, 3, 12)
    assert torch.equal(other(motion, geometry), gapa(motion, geometry))
    with pytest.raises(RuntimeError, match="size mismatch"):
        GAPA(16, 12, heads=2, dim_head=8).load_state_dict(gapa.state_dict())  # psi_hidden differs


def test_dropout_only_in_training() -> None:
    gapa = random_gapa(dropout=0.5)
    motion, geometry = torch.randn(2, 5, 16), torch.randn(2, 4, 12)
    gapa.eval()
    assert torch.equal(gapa(motion, geometry), gapa(motion, geometry))
    gapa.train()
    assert not torch.equal(gapa(motion, geometry), gapa(motion, geometry))


@pytest.mark.parametrize(
    "motion_shape,geometry_shape,mask,match",
    [
        ((2, 5, 15), (2, 3, 12), None, "motion must be"),
        ((2, 5), (2, 3, 12), None, "motion must be"),
        ((2, 5, 16), (2, 3, 11), None, "geometry must be"),
        ((2, 5, 16), (2, 12), None, "geometry must be"),
        ((2, 5, 16), (3, 3, 12), None, "batch size 3"),
        ((2, 5, 16), (2, 3, 12), torch.ones(2, 4, dtype=torch.bool), "geometry_mask must be"),
        ((2, 5, 16), (2, 3, 12), torch.ones(2, 3), "bool"),
    ],
)
def test_bad_inputs_are_named(motion_shape, geometry_shape, mask, match) -> None:
    gapa = GAPA(16, 12, heads=2, dim_head=8)
    with pytest.raises((ValueError, TypeError), match=match):
        gapa(torch.randn(*motion_shape), torch.randn(*geometry_shape), mask)


def test_non_finite_geometry_is_rejected_when_checks_are_on() -> None:
    geometry = torch.randn(2, 3, 12)
    geometry[1, 2, 0] = float("inf")
    motion = torch.randn(2, 5, 16)
    assert not torch.isfinite(GAPA(16, 12, heads=2, dim_head=8)(motion, geometry)).all()  # default: no check
    with pytest.raises(ValueError, match="NaN or inf"):
        GAPA(16, 12, heads=2, dim_head=8, check_inputs=True)(motion, geometry)
    with debug_checks(), pytest.raises(ValueError, match="NaN or inf"):
        GAPA(16, 12, heads=2, dim_head=8)(motion, geometry)


@pytest.mark.parametrize("option", [{"heads": 0}, {"gamma_init": 0.0}, {"dropout": 1.0}, {"chunk_size": 0}])
def test_bad_options_are_named(option) -> None:
    with pytest.raises(ValueError, match=next(iter(option))):
        GAPA(16, 12, **option)


def test_is_plain_module_inside_other_models() -> None:
    """Held by another model, GAPA is part of it: every parameter and buffer is the model's (under "gapa."),
    the model's eval() reaches it (dropout off: repeatable outputs), the model's state dict restores the exact
    outputs in a fresh model, and the model's .double() converts it."""
    model = nn.Module()
    model.gapa = random_gapa(dropout=0.5)
    own = {**dict(model.gapa.named_parameters()), **dict(model.gapa.named_buffers())}
    assert set(model.state_dict()) == {f"gapa.{name}" for name in own} and own
    motion, geometry = torch.randn(2, 5, 16), torch.randn(2, 3, 12)
    model.train()
    assert not torch.equal(model.gapa(motion, geometry), model.gapa(motion, geometry))  # dropout is on
    model.eval()
    out = model.gapa(motion, geometry)
    assert torch.equal(model.gapa(motion, geometry), out) and not torch.allclose(out, motion)
    fresh = nn.Module()
    fresh.gapa = GAPA(16, 12, heads=2, dim_head=8, psi_hidden=10, dropout=0.5)
    fresh.load_state_dict(model.state_dict())
    fresh.eval()
    assert torch.equal(fresh.gapa(motion, geometry), out)
    model.double()  # float64 against the float32 result: float32's rounding
    assert_rounding_close(model.gapa(motion.double(), geometry.double()), out.double(),
                          n=fan_in(model) + geometry.shape[1], dtype=torch.float32)
