"""MaMiHOI composition: pinned parameter counts, identity at init, hooks == own path, padding, from_baseline."""

from __future__ import annotations

import copy

import pytest
import torch
from tests._tolerance import assert_rounding_close, fan_in
from tests.models._model_fixtures import TINY, make_inputs, tiny_basis
from tests.models._release_sizes import decoder, linear, release_components

from mamihoi.adapters import GAPA, KHA
from mamihoi.models import PAPER_VARIANTS, MaMiHOI

# The release's counts, derived from its layer definitions (_release_sizes.py): baseline 13,160,156, full
# 27,797,493. The one remaining difference is itemised: the sinusoid position table (122 x 512) is a frozen
# nn.Embedding in the release, counted by parameters(); ours is a non-persistent buffer (fixed values, nothing to
# train or store). The release's KHA copy deep-copies the whole decoder, so it has its own table too.
RELEASE = release_components(full=True)
POSITION_TABLE = decoder()["position_vec"]
_BASE = ("backbone", "output", "time_mlp", "text_proj", "bps_encoder")
_KHA = ("kha_copy", "hint_mlp", "zero_linears")
_GAPA = ("gapa", "bps_proj")
RELEASE_TOTALS = {
    "baseline": sum(RELEASE[k] for k in _BASE),
    "no_kha": sum(RELEASE[k] for k in _BASE + _GAPA),
    "no_gapa": sum(RELEASE[k] for k in _BASE + _KHA),
    "full": sum(RELEASE.values()),
}
TABLES = {"baseline": 1, "no_kha": 1, "no_gapa": 2, "full": 2}
DENSE_ENCODER = linear(9, 256) + linear(256, 256) + linear(256, 512)  # DenseGeometryEncoder (ours, no release)


def _build(variant: str, **kw) -> MaMiHOI:
    if variant == "dense":
        kw.setdefault("bps_basis", torch.zeros(kw.get("bps_points", 1024), 3))
    return MaMiHOI.paper(variant, **kw)


def test_release_totals_are_the_published_ones() -> None:
    """Pins the oracle, not our model (the old test_release_differences_add_up summed our own pinned numbers):
    the counts derived layer by layer from the released definitions (_release_sizes.py) must add up to the
    totals the released models report; our modules are compared with that oracle in the next test."""
    assert RELEASE_TOTALS["baseline"] == 13_160_156 and RELEASE_TOTALS["full"] == 27_797_493


@pytest.mark.parametrize("variant", sorted(TABLES))
def test_paper_parameter_counts_equal_the_release_but_the_position_tables(variant: str) -> None:
    counts = _build(variant).parameter_counts()
    assert counts["total"] == RELEASE_TOTALS[variant] - TABLES[variant] * POSITION_TABLE
    layers = decoder()
    assert counts["backbone.blocks"] == layers["layers"]
    assert counts["backbone.input_proj"] == layers["start_conv"]
    assert (counts["output_proj"], counts["time_encoder"], counts["text_proj"], counts["bps_encoder"]) == tuple(
        RELEASE[k] for k in ("output", "time_mlp", "text_proj", "bps_encoder"))
    if PAPER_VARIANTS[variant]["kha"] is not None:
        assert counts["kha.blocks"] + counts["kha_input_proj"] == RELEASE["kha_copy"] - POSITION_TABLE
        assert (counts["kha.hint_encoder"], counts["kha.zero_linears"]) == (RELEASE["hint_mlp"],
                                                                            RELEASE["zero_linears"])
    if PAPER_VARIANTS[variant]["gapa"] is not None:
        assert (counts["gapa"], counts["bps_to_geometry"]) == (RELEASE["gapa"], RELEASE["bps_proj"])


def test_dense_count() -> None:
    counts = _build("dense").parameter_counts()
    expected = RELEASE_TOTALS["full"] - 2 * POSITION_TABLE - RELEASE["bps_proj"] + DENSE_ENCODER
    assert counts["total"] == expected and counts["dense_geometry"] == DENSE_ENCODER


def test_cond_mask_input_widens_input_and_hint() -> None:
    model = MaMiHOI(**TINY, cond_mask_input=True)
    assert model.backbone.input_proj.in_features == 220 + TINY["bps_code_dim"] + 440
    assert model.kha.hint_dim == 440
    x_t, t, conditions = make_inputs()
    hint = model.hint(conditions)
    assert torch.equal(hint[..., 220:], conditions["waypoint_mask"].float())
    model.eval()
    out = model(x_t, t, conditions)
    flipped = dict(conditions, waypoint_mask=~conditions["waypoint_mask"] & (conditions["waypoints"] == 0))
    assert not torch.allclose(model(x_t, t, flipped), out)  # the mask itself is an input


def test_from_baseline_output_equals_baseline() -> None:
    torch.manual_seed(0)
    baseline = MaMiHOI.paper("baseline", **TINY).eval()
    x_t, t, conditions = make_inputs()
    expected = baseline(x_t, t, conditions)
    for variant in ("full", "no_kha", "no_gapa"):
        model = MaMiHOI.from_baseline(baseline, **PAPER_VARIANTS[variant]).eval()
        assert torch.equal(model(x_t, t, conditions), expected), variant
    dense = MaMiHOI.from_baseline(baseline, gapa_tokens="dense", bps_basis=tiny_basis()).eval()
    assert torch.equal(dense(x_t, t, conditions), expected)
    # the KHA copy starts from the trained blocks
    full = MaMiHOI.from_baseline(baseline)
    for copy_block, block in zip(full.kha.blocks, baseline.backbone.blocks):
        for a, b in zip(copy_block.parameters(), block.parameters()):
            assert torch.equal(a, b) and a.data_ptr() != b.data_ptr()


def test_from_baseline_state_dict_and_freezing() -> None:
    baseline = MaMiHOI.paper("baseline", **TINY)
    model = MaMiHOI.from_baseline(baseline.state_dict(), freeze_backbone=True, **TINY)
    trainable = {name.split(".")[0] for name, p in model.named_parameters() if p.requires_grad}
    assert trainable == {"kha", "kha_input_proj", "gapa", "bps_to_geometry"}
    assert not any(p.requires_grad for p in model.backbone.parameters())
    with pytest.raises(KeyError, match="missing"):
        MaMiHOI.from_baseline(baseline.state_dict(), **{**TINY, "depth": 3})
    with pytest.raises(ValueError, match="without adapters"):
        MaMiHOI.from_baseline(MaMiHOI(**TINY))
    broken = baseline.state_dict()
    broken["extra.weight"] = torch.zeros(1)
    with pytest.raises(KeyError, match="unexpected"):
        MaMiHOI.from_baseline(broken, **TINY)


def _randomise_adapter_outputs(model: MaMiHOI, seed: int = 1) -> None:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in list(model.kha.zero_linears) + [model.gapa.to_out]:
            for p in module.parameters():
                p.copy_(torch.randn(p.shape, generator=generator) * 0.1)


@pytest.mark.parametrize("tokens", ["global", "dense"])
def test_hooked_baseline_equals_own_forward(tokens: str) -> None:
    torch.manual_seed(0)
    # hooks add KHA's residual after each block and feed the copy the backbone's input tokens
    full = MaMiHOI(**TINY, gapa_tokens=tokens, bps_basis=tiny_basis(), kha_injection="block",
                   kha_input_proj=False, waypoint_time_fusion="none").eval()
    _randomise_adapter_outputs(full)
    baseline = MaMiHOI.paper("baseline", **TINY).eval()
    backbone_state = {k: v for k, v in full.state_dict().items()
                      if not k.startswith(("kha.", "gapa.", "bps_to_geometry.", "dense_geometry."))}
    baseline.load_state_dict(backbone_state, strict=True)
    kha, gapa = copy.deepcopy(full.kha), copy.deepcopy(full.gapa)
    assert isinstance(kha, KHA) and isinstance(gapa, GAPA)
    x_t, t, conditions = make_inputs()
    own = full(x_t, t, conditions)
    geometry = full.geometry_tokens(conditions, full.bps_encoder(conditions["bps"]))
    with kha.attach(baseline.backbone.blocks, prefix_tokens=1), gapa.attach(baseline.backbone.blocks,
                                                                            prefix_tokens=1):
        with kha.condition(full.hint(conditions)), gapa.condition(geometry):
            hooked = baseline(x_t, t, conditions)
    tokens = 1 + x_t.shape[1] + geometry.shape[1]  # attended per layer: time token, frames; GAPA: geometry
    assert_rounding_close(hooked, own, n=fan_in(full) + TINY["depth"] * tokens)
    assert not torch.allclose(own, baseline(x_t, t, conditions), atol=1e-3)  # the adapters do act


@pytest.mark.parametrize("variant", ["full", "dense"])
def test_padded_frames_do_not_influence_valid_outputs(variant: str) -> None:
    torch.manual_seed(0)
    model = _build(variant, **TINY, bps_basis=tiny_basis()).eval()
    _randomise_adapter_outputs(model)
    x_t, t, conditions = make_inputs()
    out = model(x_t, t, conditions)
    valid = conditions["mask"]
    x_changed = torch.where(valid[..., None], x_t, torch.full_like(x_t, 50.0))
    given = conditions["waypoint_mask"] | ~valid[..., None]
    waypoints = torch.where(valid[..., None], conditions["waypoints"], torch.full_like(x_t, -7.0))
    changed = dict(conditions, waypoints=waypoints, waypoint_mask=given)
    out2 = model(x_changed, t, changed)
    n = fan_in(model) + TINY["depth"] * (1 + x_t.shape[1]) + TINY["bps_points"]  # + attended tokens
    assert_rounding_close(out[valid], out2[valid], n=n)
    assert not torch.allclose(out[~valid], out2[~valid])


def test_dense_geometry_changes_the_output() -> None:
    torch.manual_seed(0)
    model = _build("dense", **TINY, bps_basis=tiny_basis()).eval()
    _randomise_adapter_outputs(model)
    x_t, t, conditions = make_inputs()
    out = model(x_t, t, conditions)
    moved = dict(conditions, bps_centre=conditions["bps_centre"] + 0.5)
    assert not torch.allclose(model(x_t, t, moved), out, atol=1e-4)  # only dense tokens read bps_centre
    with pytest.raises(KeyError, match="bps_centre"):
        model(x_t, t, {k: v for k, v in conditions.items() if k != "bps_centre"})


def test_training_step_reaches_the_adapters() -> None:
    torch.manual_seed(0)
    model = MaMiHOI(**TINY).train()
    x_t, t, conditions = make_inputs()
    model(x_t, t, conditions).square().mean().backward()
    assert model.kha.zero_linears[0].weight.grad.abs().sum() > 0
    assert model.gapa.to_out.weight.grad.abs().sum() > 0
    # zero output layers: nothing upstream of them in the adapters gets gradient yet
    assert model.kha.hint_encoder[0].weight.grad is None or model.kha.hint_encoder[0].weight.grad.abs().sum() == 0


def test_deterministic_under_seed() -> None:
    x_t, t, conditions = make_inputs()
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = MaMiHOI(**TINY).train()
        torch.manual_seed(4)
        outs.append(model(x_t, t, conditions))
    assert torch.equal(outs[0], outs[1])


def test_bad_inputs_name_what_is_wrong() -> None:
    model = MaMiHOI.paper("baseline", **TINY)
    x_t, t, conditions = make_inputs()
    with pytest.raises(ValueError, match=r"x_t must have shape \[B, T, 220\]"):
        model(x_t[..., :10], t, conditions)
    with pytest.raises(ValueError, match=r"timesteps must have shape \[3\]"):
        model(x_t, t[:2], conditions)
    with pytest.raises(KeyError, match="text_embedding"):
        model(x_t, t, {k: v for k, v in conditions.items() if k != "text_embedding"})
    with pytest.raises(ValueError, match=r"conditions\['bps'\] must have shape \[3, 16, 3\]"):
        model(x_t, t, dict(conditions, bps=torch.zeros(3, 15, 3)))
    with pytest.raises(KeyError, match="'cond' is its earlier name"):
        model(x_t, t, {("cond" if k == "waypoints" else k): v for k, v in conditions.items()})
    with pytest.raises(TypeError, match="waypoint_mask.*bool"):
        model(x_t, t, dict(conditions, waypoint_mask=conditions["waypoint_mask"].float()))
    with pytest.raises(ValueError, match="GAPAOptions.tokens"):
        MaMiHOI(**TINY, gapa_tokens="points")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="variant"):
        MaMiHOI.paper("large")
    with pytest.raises(ValueError, match="bps_basis"):
        MaMiHOI(**TINY, gapa_tokens="dense", bps_basis=torch.zeros(5, 3))


def test_mask_is_optional() -> None:
    model = MaMiHOI(**TINY).eval()
    x_t, t, conditions = make_inputs()
    conditions["mask"] = torch.ones_like(conditions["mask"])
    full_mask = model(x_t, t, conditions)
    assert torch.equal(model(x_t, t, {k: v for k, v in conditions.items() if k != "mask"}), full_mask)


def test_hparams_round_trip() -> None:
    model = MaMiHOI(**TINY, cond_mask_input=True, use_kha=False)
    clone = MaMiHOI(**model.hparams)
    clone.load_state_dict(model.state_dict(), strict=True)
    assert clone.hparams == model.hparams and "bps_basis" not in model.hparams


def test_dense_default_basis_is_the_data_pipelines() -> None:
    from mamihoi.data.bps import basis_points

    model = MaMiHOI(**TINY, gapa_tokens="dense")
    assert torch.equal(model.dense_geometry.basis, basis_points(TINY["bps_points"]))


def test_constructor_signature_builds_from_a_config() -> None:
    jsonargparse = pytest.importorskip("jsonargparse")
    parser = jsonargparse.ArgumentParser()
    parser.add_class_arguments(MaMiHOI, "model")
    groups = MaMiHOI(**TINY).hparams  # the tiny sizes as option groups
    args = [f"--model.{group}.{key}={value}" for group in ("backbone", "gapa")
            for key, value in groups[group].items() if value is not None] + ["--model.kha=null"]
    model = parser.instantiate(parser.parse_args(args)).model
    assert isinstance(model, MaMiHOI) and model.kha is None
    assert model.hparams == {**groups, "kha": None}
