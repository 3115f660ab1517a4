"""The option groups of MaMiHOI: the flat keywords of earlier releases map onto them, one-line errors, defaults."""

from __future__ import annotations

import warnings
from dataclasses import fields

import pytest
import torch

from tests.models._model_fixtures import TINY, make_inputs
from mamihoi.adapters import GAPA
from mamihoi.models import PAPER_VARIANTS, BackboneOptions, GAPAOptions, KHAOptions, MaMiHOI
from mamihoi.models.options import FLAT_NAMES, group_dicts, groups_from_flat, upgrade_init_args

#: the flat keyword -> (group, field) table written out by hand (the earlier constructor's 36 keywords)
EARLIER_KEYWORDS = {
    **{k: ("backbone", k) for k in (
        "feature_dim", "text_dim", "bps_points", "bps_hidden", "bps_code_dim", "dim", "depth", "heads", "dim_head",
        "ff_dim", "dropout", "activation", "attention_bias", "position_offset", "time_sinusoid_dim",
        "time_hidden_dim", "max_frames")},
    "cond_mask_input": ("backbone", "waypoint_mask_input"),
    "use_kha": ("kha", None), "kha_hint_hidden": ("kha", "hint_hidden"), "kha_scale": ("kha", "scale"),
    "kha_injection": ("kha", "injection"), "kha_input_proj": ("kha", "input_proj"),
    "waypoint_time_fusion": ("kha", "waypoint_time_fusion"),
    "use_gapa": ("gapa", None), "gapa_tokens": ("gapa", "tokens"), "gapa_geometry_dim": ("gapa", "geometry_dim"),
    "gapa_heads": ("gapa", "heads"), "gapa_dim_head": ("gapa", "dim_head"), "gapa_coord_dim": ("gapa", "coord_dim"),
    "gapa_psi_hidden": ("gapa", "psi_hidden"), "gapa_gamma_init": ("gapa", "gamma_init"),
    "gapa_dropout": ("gapa", "dropout"), "gapa_chunk_size": ("gapa", "chunk_size"),
    "dense_hidden_dim": ("gapa", "dense_hidden_dim"),
}


def test_every_earlier_keyword_has_a_place() -> None:
    assert FLAT_NAMES == EARLIER_KEYWORDS
    # and every group field is reachable from exactly one flat keyword
    targets = {(g, f) for g, f in EARLIER_KEYWORDS.values() if f is not None}
    groups = {"backbone": BackboneOptions, "kha": KHAOptions, "gapa": GAPAOptions}
    assert targets == {(name, f.name) for name, cls in groups.items() for f in fields(cls)}


def test_flat_keywords_build_the_same_model_as_the_groups() -> None:
    backbone = BackboneOptions(dim=32, depth=2, heads=2, dim_head=16, ff_dim=32, bps_points=16, bps_hidden=32,
                               bps_code_dim=8, text_dim=16, time_sinusoid_dim=8, time_hidden_dim=16, max_frames=32,
                               waypoint_mask_input=True)
    gapa = GAPAOptions(tokens="dense", geometry_dim=24, heads=2, dim_head=8, psi_hidden=8, dense_hidden_dim=16)
    kha = KHAOptions(injection="block", scale=0.5)
    torch.manual_seed(0)
    grouped = MaMiHOI(backbone=backbone, kha=kha, gapa=gapa).eval()
    torch.manual_seed(0)
    with pytest.warns(DeprecationWarning, match=r"cond_mask_input -> backbone\.waypoint_mask_input"):
        flat = MaMiHOI(**TINY, cond_mask_input=True, gapa_tokens="dense", kha_injection="block", kha_scale=0.5).eval()
    assert flat.hparams == grouped.hparams
    state = grouped.state_dict()
    assert {k: v.shape for k, v in flat.state_dict().items()} == {k: v.shape for k, v in state.items()}
    flat.load_state_dict(state)
    x_t, t, conditions = make_inputs()
    assert torch.equal(flat(x_t, t, conditions), grouped(x_t, t, conditions))


def test_switches_remove_and_add_adapters_and_ignore_the_absent_ones_options() -> None:
    groups = groups_from_flat({"use_kha": False, "kha_scale": 3.0, "gapa_heads": 8})
    assert groups["kha"] is None and groups["gapa"] == GAPAOptions(heads=8)
    assert groups_from_flat({"use_gapa": True}, {"gapa": None})["gapa"] == GAPAOptions()
    # paper variants: flat overrides apply onto the variant's groups (the baseline has no GAPA to change)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        baseline = MaMiHOI.paper("baseline", **TINY)
    assert baseline.kha is None and baseline.gapa is None and baseline.hparams["backbone"]["dim"] == TINY["dim"]


def test_unknown_keywords_and_bad_groups_say_where_options_live() -> None:
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['gapa_head'\].*gapa=GAPAOptions"):
        MaMiHOI(gapa_head=2)
    with pytest.raises(TypeError, match=r"KHAOptions has no option\(s\) \['tokens'\]"):
        MaMiHOI(kha={"tokens": "dense"})
    with pytest.raises(TypeError, match="backbone=None"):
        MaMiHOI(backbone=None)
    with pytest.raises(ValueError, match="GAPAOptions.tokens must be 'global' or 'dense'"):
        GAPAOptions(tokens="points")  # type: ignore[arg-type]


def test_upgrade_of_stored_flat_hparams_equals_the_groups() -> None:
    """A checkpoint of an earlier release stored the flat keywords; they read back as today's groups."""
    stored = {**TINY, "use_kha": True, "use_gapa": False, "cond_mask_input": True, "waypoint_time_fusion": "mean"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        expected = MaMiHOI(**stored).hparams
    assert upgrade_init_args(stored) == expected
    assert upgrade_init_args(expected) == expected  # today's groups pass through unchanged
    assert expected["gapa"] is None and expected["kha"]["waypoint_time_fusion"] == "mean"


def test_variants_are_the_papers_switches() -> None:
    present = {name: (v["kha"] is not None, v["gapa"] is not None) for name, v in PAPER_VARIANTS.items()}
    assert present == {"baseline": (False, False), "no_kha": (False, True), "no_gapa": (True, False),
                       "full": (True, True), "dense": (True, True)}
    assert PAPER_VARIANTS["dense"]["gapa"].tokens == "dense"
    assert group_dicts(PAPER_VARIANTS["full"] | {"backbone": BackboneOptions()})["kha"] == {
        "hint_hidden": None, "scale": 1.0, "injection": "attention", "input_proj": True,
        "waypoint_time_fusion": "first"}


def test_gapa_head_width_agrees_with_the_release() -> None:
    """DON738110198/MaMi-HOI manip/model/transformer_control_GAPA_motion_cond_diffusion.py builds its GAPA with
    the backbone's d_k = d_v = 256; the adapter's own default and the option group's are that width."""
    assert GAPA(8, 8).dim_head == GAPAOptions().dim_head == BackboneOptions().dim_head == 256
