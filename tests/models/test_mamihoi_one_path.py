"""MaMiHOI runs its adapters through the public attach/condition path: bit-identical to the hand-written forward
it replaced, equal to what a user gets attaching the same adapters to a plain baseline, same state-dict keys, and
copies/pickles that keep working."""

from __future__ import annotations

import copy
import io
import itertools
import warnings

import pytest
import torch
import torch.nn.functional as F
from tests.models._model_fixtures import TINY, make_inputs, tiny_basis

from mamihoi.adapters import KHA, adapter_state_dict
from mamihoi.models import MaMiHOI


def _randomise(model: MaMiHOI, seed: int = 1) -> None:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.startswith(("kha.zero_linears", "gapa.to_out", "kha_input_proj")):
                p.copy_(torch.randn(p.shape, generator=generator) * 0.1)


def _frozen_forward(model: MaMiHOI, x_t, t, conditions) -> torch.Tensor:
    """MaMiHOI.forward as it was before the adapters went through attach (the backbone loop written out in the
    model, KHA's residuals computed up front, GAPA called on the frame tokens), with the module's weights.
    LayerNorms are written with F.layer_norm so the hooked ``attn_norm`` is not called."""
    frames, hint, code = model.frame_inputs(x_t, conditions)
    prefix = model.prefix_token(t, conditions["text_embedding"])
    tokens = model.backbone.embed(frames, prefix)
    mask = conditions.get("mask")
    token_mask = model.backbone.token_mask(mask)
    residuals = None
    if model.kha is not None:
        kha, fusion = model.kha, model.waypoint_time_fusion
        if model.kha_input_proj is None and fusion == "none":
            copy_input = tokens
        else:
            copy_prefix = prefix
            if fusion == "first":
                copy_prefix = prefix + kha.hint_encoder(hint[:, :1])
            elif fusion == "mean":
                weight = torch.ones(hint.shape[:2]) if mask is None else mask.float()
                weight = weight / weight.sum(dim=1, keepdim=True).clamp_min(1.0)
                copy_prefix = prefix + torch.einsum("bt,btd->bd", weight, kha.hint_encoder(hint))[:, None]
            copy_input = model.backbone.embed(frames, copy_prefix, projection=model.kha_input_proj)
        embedding = kha.hint_encoder(hint)
        state = copy_input + torch.cat([embedding.new_zeros(embedding.shape[0], 1, embedding.shape[-1]),
                                        embedding], dim=1)
        residuals = []
        for index, block in enumerate(kha.blocks):
            state = block(state, token_mask)
            residuals.append(kha.zero_linears[index](state) * kha.scale)
    for index, block in enumerate(model.backbone.blocks):
        norm = block.attn_norm
        h = F.layer_norm(tokens + block.drop(block.attn(tokens, token_mask)), norm.normalized_shape, norm.weight,
                         norm.bias, norm.eps)
        if residuals is not None and model.kha_injection == "attention":
            h = h + residuals[index]
        tokens = block.ff_norm(h + block.drop(block.ff(h)))
        if residuals is not None and model.kha_injection == "block":
            tokens = tokens + residuals[index]
    motion = tokens[:, 1:]
    if model.gapa is not None:
        motion = model.gapa(motion, model.geometry_tokens(conditions, code))
    return model.backbone.output_proj(motion)


_KHA_GRID = [dict(kha_injection=i, kha_input_proj=p, waypoint_time_fusion=f, gapa_tokens=g)
             for i, p, f, g in itertools.product(["attention", "block"], [True, False], ["first", "mean", "none"],
                                                 ["global", "dense"])]
_CONFIGS = _KHA_GRID + [dict(use_kha=False), dict(use_gapa=False), dict(use_kha=False, use_gapa=False),
                        dict(use_gapa=False, cond_mask_input=True, waypoint_time_fusion="mean"),
                        dict(cond_mask_input=True, gapa_tokens="dense")]


def _model(config: dict, **overrides) -> MaMiHOI:
    torch.manual_seed(0)
    model = MaMiHOI(**{**TINY, "bps_basis": tiny_basis(), **config, **overrides})
    _randomise(model)
    return model


@pytest.mark.parametrize("config", _CONFIGS, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_forward_is_bit_identical_to_the_hand_written_composition(config: dict) -> None:
    model = _model(config).eval()
    x_t, t, conditions = make_inputs()
    assert torch.equal(model(x_t, t, conditions), _frozen_forward(model, x_t, t, conditions))


@pytest.mark.parametrize("config", [_KHA_GRID[0], _KHA_GRID[-1]])
def test_training_step_without_dropout_is_bit_identical_gradients_included(config: dict) -> None:
    """With dropout 0 no random numbers are drawn, so the interleaved copy changes nothing, backward included."""
    model = _model(config, dropout=0.0).train()
    x_t, t, conditions = make_inputs()
    grads = []
    for forward in (model, lambda *a: _frozen_forward(model, *a)):
        model.zero_grad()
        out = forward(x_t, t, conditions)
        out.square().mean().backward()
        grads.append((out.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}))
    assert torch.equal(grads[0][0], grads[1][0])
    assert grads[0][1].keys() == grads[1][1].keys() and "kha.blocks.0.attn.to_q.weight" in grads[0][1]
    assert all(torch.equal(grads[0][1][n], grads[1][1][n]) for n in grads[0][1])


@pytest.mark.parametrize("release_layout", [True, False])
def test_a_user_attaching_the_adapters_to_a_baseline_gets_the_model(release_layout: bool) -> None:
    """The public path on a plain baseline: kha.attach(blocks, prefix_tokens=1, inject_into="attn_norm") and the
    copy's own input (its projection, the time token + hint_mlp(frame 0's hint), positions) via copy_input."""
    full = _model({} if release_layout else dict(kha_injection="block", kha_input_proj=False,
                                                  waypoint_time_fusion="none")).eval()
    baseline = MaMiHOI.paper("baseline", **TINY).eval()
    baseline.load_state_dict({k: v for k, v in full.state_dict().items()
                              if not k.startswith(("kha.", "kha_input_proj.", "gapa.", "bps_to_geometry."))})
    kha, gapa = copy.deepcopy(full.kha), copy.deepcopy(full.gapa)
    x_t, t, conditions = make_inputs()
    hint = full.hint(conditions)
    code = full.bps_encoder(conditions["bps"])
    frames = torch.cat([x_t, code[:, None].expand(-1, x_t.shape[1], -1), hint], dim=-1)
    prefix = full.time_encoder(t)[:, None] + full.text_proj(conditions["text_embedding"])[:, None]
    copy_input = None
    if release_layout:
        positions = full.backbone.positions[: 1 + x_t.shape[1]]
        copy_input = torch.cat([prefix + kha.hint_encoder(hint[:, :1]), full.kha_input_proj(frames)], 1) + positions
    blocks = baseline.backbone.blocks
    with kha.attach(blocks, prefix_tokens=1, inject_into="attn_norm" if release_layout else None), \
            gapa.attach(blocks, prefix_tokens=1):
        with kha.condition(hint, copy_input=copy_input), gapa.condition(full.bps_to_geometry(code)[:, None]):
            hooked = baseline(x_t, t, conditions)
    assert torch.equal(hooked, full(x_t, t, conditions))
    assert not torch.allclose(hooked, baseline(x_t, t, conditions), atol=1e-3)  # the adapters act


def test_the_adapters_register_on_the_model_under_the_old_keys() -> None:
    model = MaMiHOI(**TINY)
    roots = list(dict.fromkeys(key.split(".")[0] for key in model.state_dict()))
    assert roots == ["time_encoder", "text_proj", "bps_encoder", "backbone", "kha", "kha_input_proj", "gapa",
                     "bps_to_geometry"]
    assert not any(".kha." in key or ".gapa." in key for key in model.state_dict())  # nothing inside the blocks
    assert sorted({key.split(".")[0] for key in adapter_state_dict(model)}) == ["gapa", "kha"]
    assert dict(model.named_modules())["kha"] is model.kha and model.kha.attachment is not None
    assert model.gapa.attachment is not None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the hooks on the blocks and their attn_norm are known adapter hooks
        clean = KHA.from_blocks(model.backbone.blocks, hint_dim=7)
    assert all(type(block.attn_norm) is torch.nn.LayerNorm and not block.attn_norm._forward_hooks
               for block in clean.blocks)
    plain = MaMiHOI.paper("baseline", **TINY)
    assert plain.kha is None and plain.gapa is None
    assert all(not block._forward_hooks for block in plain.backbone.blocks)


def test_copies_and_pickles_run_their_own_adapters() -> None:
    model = _model({}).eval()
    x_t, t, conditions = make_inputs()
    reference = model(x_t, t, conditions)
    twin = copy.deepcopy(model)
    assert twin.kha is not model.kha and torch.equal(twin(x_t, t, conditions), reference)
    with torch.no_grad():
        twin.kha.zero_linears[0].weight.mul_(3.0)
    assert not torch.allclose(twin(x_t, t, conditions), reference, atol=1e-5)
    assert torch.equal(model(x_t, t, conditions), reference)
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=False)
    assert torch.equal(loaded(x_t, t, conditions), reference)


def test_torch_compile_traces_the_hooked_model_in_one_graph() -> None:
    """The conditions and hooks add no graph break (the hand-written forward compiled to one graph too)."""
    model = _model({}).eval()
    x_t, t, conditions = make_inputs()
    torch._dynamo.reset()
    explained = torch._dynamo.explain(model)(x_t, t, conditions)
    assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons
    torch._dynamo.reset()
    compiled = torch.compile(model, backend="eager")
    assert torch.equal(compiled(x_t, t, conditions), model(x_t, t, conditions))
    assert model.kha._condition_stack == [] and model.gapa._condition_stack == []
