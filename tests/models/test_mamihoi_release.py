"""MaMiHOI in the released layout: KHA residual inside each layer, KHA's own input projection, waypoint-time
fusion, and from_baseline's refusal of hyperparameters that no weight shape shows."""

from __future__ import annotations

import pytest
import torch
from tests._tolerance import assert_rounding_close, fan_in
from tests.models._model_fixtures import TINY, make_inputs

from mamihoi.models import MaMiHOI


def _randomise(model: MaMiHOI, seed: int = 1) -> None:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in list(model.kha.zero_linears) + [model.gapa.to_out, model.kha_input_proj]:
            for p in module.parameters():
                p.copy_(torch.randn(p.shape, generator=generator) * 0.1)


def _release_forward(model: MaMiHOI, x_t, t, conditions, fusion: str) -> torch.Tensor:
    """The released data flow written out (DON738110198/MaMi-HOI manip/model/
    transformer_control_GAPA_motion_cond_diffusion.py, TransformerDiffusionModel.forward, and
    control_GAPA_transformer_module.py, DecoderLayer.forward), plus our per-frame hint on the copy's frames:

        copy_0 = [time + text + hint_mlp(S)_0 ; copy_start_conv(in) + hint_mlp(S)] + pos
        r_l = zero_l(copy_layer_l(...))
        main: y = LN_a(x + attn(x)) + r_l ; x = LN_f(y + ff(y))
        out = linear_out(GAPA(x[frames]))
    """
    mask = model.backbone.token_mask(conditions["mask"])
    hint = model.hint(conditions)
    code = model.bps_encoder(conditions["bps"])
    frames = torch.cat([x_t, code[:, None].expand(-1, x_t.shape[1], -1), hint], dim=-1)
    prefix = (model.time_encoder(t) + model.text_proj(conditions["text_embedding"]))[:, None]
    n = frames.shape[1] + 1
    positions = model.backbone.positions[:n]
    embedded = model.kha.hint_encoder(hint)
    if fusion == "first":
        fused = embedded[:, :1]
    else:  # mean over valid frames
        w = conditions["mask"].float()
        fused = ((embedded * w[..., None]).sum(1) / w.sum(1, keepdim=True))[:, None]
    copy = torch.cat([prefix + fused, model.kha_input_proj(frames) + embedded], dim=1) + positions
    residuals = []
    for index, block in enumerate(model.kha.blocks):
        copy = block(copy, mask)
        residuals.append(model.kha.zero_linears[index](copy))
    x = torch.cat([prefix, model.backbone.input_proj(frames)], dim=1) + positions
    for index, block in enumerate(model.backbone.blocks):
        y = block.attn_norm(x + block.attn(x, mask)) + residuals[index]
        x = block.ff_norm(y + block.ff(y))
    geometry = model.bps_to_geometry(code)[:, None]
    return model.backbone.output_proj(model.gapa(x[:, 1:], geometry))


@pytest.mark.parametrize("fusion", ["first", "mean"])
def test_forward_is_the_released_data_flow(fusion: str) -> None:
    torch.manual_seed(0)
    model = MaMiHOI(**TINY, waypoint_time_fusion=fusion).eval()
    _randomise(model)
    x_t, t, conditions = make_inputs()
    expected = _release_forward(model, x_t, t, conditions, fusion)
    out = model(x_t, t, conditions)
    valid = conditions["mask"]
    n = fan_in(model) + TINY["depth"] * (1 + x_t.shape[1]) + 1  # + the attended tokens (GAPA: one)
    assert_rounding_close(out[valid], expected[valid], n=n)


def test_injection_point_and_fusion_matter() -> None:
    torch.manual_seed(0)
    model = MaMiHOI(**TINY).eval()
    _randomise(model)
    x_t, t, conditions = make_inputs()
    out = model(x_t, t, conditions)
    for change in ({"kha_injection": "block"}, {"waypoint_time_fusion": "none"}, {"kha_input_proj": False}):
        other = MaMiHOI(**{**TINY, **change}).eval()
        state = {k: v for k, v in model.state_dict().items() if change != {"kha_input_proj": False}
                 or not k.startswith("kha_input_proj.")}
        other.load_state_dict(state, strict=True)
        assert not torch.allclose(other(x_t, t, conditions), out, atol=1e-4), change
    with pytest.raises(ValueError, match="KHAOptions.injection"):
        MaMiHOI(**TINY, kha_injection="ffn")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="waypoint_time_fusion"):
        MaMiHOI(**TINY, waypoint_time_fusion="last")  # type: ignore[arg-type]


def test_from_baseline_copies_the_input_projection_and_keeps_the_output() -> None:
    torch.manual_seed(0)
    baseline = MaMiHOI.paper("baseline", **TINY).eval()
    model = MaMiHOI.from_baseline(baseline).eval()
    assert torch.equal(model.kha_input_proj.weight, baseline.backbone.input_proj.weight)
    assert model.kha_input_proj.weight.data_ptr() != model.backbone.input_proj.weight.data_ptr()
    x_t, t, conditions = make_inputs()
    assert torch.equal(model(x_t, t, conditions), baseline(x_t, t, conditions))


@pytest.mark.parametrize("change", [{"activation": "gelu"}, {"heads": 4, "dim_head": 8}, {"dropout": 0.3},
                                    {"position_offset": 0}])
def test_from_baseline_refuses_shape_invisible_mismatches(change: dict) -> None:
    baseline = MaMiHOI.paper("baseline", **TINY)
    key = next(iter(change))
    with pytest.raises(ValueError, match=f"from_baseline: {key}=.*baseline was trained with"):
        MaMiHOI.from_baseline(baseline, **change)
    # a state dict with the hyperparameters its checkpoint stored is checked the same way
    with pytest.raises(ValueError, match=f"{key}="):
        MaMiHOI.from_baseline(baseline.state_dict(), baseline_hparams=baseline.hparams, **change)
    # the same change is loadable without the check (shapes agree), which is why the check exists
    assert MaMiHOI.from_baseline(baseline.state_dict(), **{**TINY, **change}) is not None


def test_from_baseline_takes_sizes_from_the_stored_hparams() -> None:
    baseline = MaMiHOI.paper("baseline", **TINY, activation="gelu")
    model = MaMiHOI.from_baseline(baseline.state_dict(), baseline_hparams=baseline.hparams)
    assert model.hparams["backbone"]["activation"] == "gelu" and model.hparams["backbone"]["dim"] == TINY["dim"]
