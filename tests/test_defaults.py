"""Every default is declared once: the keyword defaults of the classes an option group builds equal its fields.

Each row names a callable, one of its keywords and the value it must default to (a dataclass field, or a named
constant). The defaults are read with :func:`inspect.signature`, so a literal copied into a signature that drifts
from the declaration fails here, whichever side changes.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import pytest

from mamihoi.adapters import GAPA, KHA
from mamihoi.data.objects import ObjectLibrary
from mamihoi.data.options import SDFOptions, WindowOptions
from mamihoi.data.sdf_grid import SDF_GRID_DIM, SDF_PADDING, compute_sdf_grid
from mamihoi.data.windows import waypoint_mask
from mamihoi.diffusion.guidance import GuidanceOptions, ReconstructionGuidance
from mamihoi.diffusion.long_sequence import default_waypoint_mask
from mamihoi.diffusion.objective import DiffusionObjective, ObjectiveOptions
from mamihoi.diffusion.samplers import DiffusionSampler, SamplerOptions, guided_x0, sample
from mamihoi.format.protocol import WAYPOINT_FRAMES
from mamihoi.format.representation import CONTACTS, FEATURE_DIM
from mamihoi.lightning.options import EvaluationOptions
from mamihoi.models.conditioning import BPSEncoder, DenseGeometryEncoder, TimestepEncoder
from mamihoi.models.denoiser import FeedForward, SelfAttention, TransformerBackbone, TransformerBlock
from mamihoi.models.options import BackboneOptions, GAPAOptions, KHAOptions
from mamihoi.pipeline.objects import object_assets
from mamihoi.synthetic.dataset import generate_dataset

_BACKBONE, _GAPA, _KHA, _SAMPLER = BackboneOptions(), GAPAOptions(), KHAOptions(), SamplerOptions()


def _default(fn: Callable[..., Any], name: str) -> Any:
    parameter = inspect.signature(fn).parameters.get(name)
    if parameter is None or parameter.default is inspect.Parameter.empty:
        raise AssertionError(f"{getattr(fn, '__qualname__', fn)} has no keyword {name!r} with a default")
    return parameter.default


def _pairs(fn: Callable[..., Any], options: Any, names: dict[str, str]) -> list[tuple[Callable[..., Any], str, Any]]:
    """Rows (fn, keyword, expected) for keywords of ``fn`` named after fields of ``options`` (keyword -> field)."""
    return [(fn, keyword, getattr(options, field)) for keyword, field in names.items()]


def _same(*names: str) -> dict[str, str]:
    return {name: name for name in names}


_BLOCK = _same("heads", "dim_head", "ff_dim", "dropout", "activation", "attention_bias")
ROWS: list[tuple[Callable[..., Any], str, Any]] = [
    # the backbone's building blocks <- BackboneOptions
    *_pairs(SelfAttention, _BACKBONE, {**_same("heads", "dim_head", "dropout"), "bias": "attention_bias"}),
    *_pairs(FeedForward, _BACKBONE, _same("activation")),
    *_pairs(TransformerBlock, _BACKBONE, _BLOCK),
    *_pairs(TransformerBackbone, _BACKBONE, {**_BLOCK, **_same("dim", "depth", "position_offset"),
                                             "out_dim": "feature_dim"}),
    (TransformerBackbone, "in_dim", 2 * _BACKBONE.feature_dim + _BACKBONE.bps_code_dim),  # x_t | BPS | waypoints
    (TransformerBackbone, "max_tokens", _BACKBONE.max_frames + 1),  # one prefix token
    *_pairs(TimestepEncoder, _BACKBONE, {"out_dim": "dim", "sinusoid_dim": "time_sinusoid_dim",
                                         "hidden_dim": "time_hidden_dim"}),
    *_pairs(BPSEncoder, _BACKBONE, {"num_points": "bps_points", "hidden_dim": "bps_hidden",
                                    "out_dim": "bps_code_dim"}),
    *_pairs(DenseGeometryEncoder, _GAPA, {"out_dim": "geometry_dim", "hidden_dim": "dense_hidden_dim"}),
    # the adapters' signatures -> their option groups
    *_pairs(GAPA, _GAPA, _same("heads", "dim_head", "coord_dim", "psi_hidden", "gamma_init", "dropout",
                               "chunk_size")),
    *_pairs(KHA.from_blocks, _KHA, _same("hint_hidden", "scale")),
    *_pairs(KHA, _KHA, _same("hint_hidden", "scale")),
    # the samplers <- SamplerOptions
    *_pairs(sample, _SAMPLER, _same(*_SAMPLER.as_dict())),
    *_pairs(DiffusionSampler, _SAMPLER, _same(*_SAMPLER.as_dict())),
    *_pairs(guided_x0, _SAMPLER, _same("guidance_scale")),
    # SDF grids <- SDF_GRID_DIM, SDF_PADDING
    (compute_sdf_grid, "grid_dim", SDF_GRID_DIM), (compute_sdf_grid, "padding", SDF_PADDING),
    (ObjectLibrary.from_root, "sdf_grid_dim", SDF_GRID_DIM), (ObjectLibrary.from_root, "sdf_padding", SDF_PADDING),
    (object_assets, "sdf_grid_dim", SDF_GRID_DIM), (object_assets, "sdf_padding", SDF_PADDING),
    (generate_dataset, "sdf_grid_dim", SDF_GRID_DIM),
    (SDFOptions, "grid_dim", SDF_GRID_DIM),
    # waypoint frames <- the protocol's
    (default_waypoint_mask, "waypoint_frames", WAYPOINT_FRAMES), (waypoint_mask, "waypoint_frames", WAYPOINT_FRAMES),
    (WindowOptions, "waypoint_frames", WAYPOINT_FRAMES), (EvaluationOptions, "waypoint_frames", WAYPOINT_FRAMES),
    # the objective and the guidance <- their option groups
    *_pairs(DiffusionObjective, ObjectiveOptions(), _same(*asdict(ObjectiveOptions()))),
    *_pairs(ReconstructionGuidance, GuidanceOptions(), {"step_size": "step_size", "num_iterations": "iterations"}),
]


def _row_id(row: tuple[Callable[..., Any], str, Any]) -> str:
    return f"{row[0].__qualname__}.{row[1]}"


@pytest.mark.parametrize("fn, keyword, expected", ROWS, ids=[_row_id(row) for row in ROWS])
def test_keyword_default_equals_its_declaration(fn: Callable[..., Any], keyword: str, expected: Any) -> None:
    got = _default(fn, keyword)
    assert got == expected and type(got) is type(expected), (
        f"{_row_id((fn, keyword, expected))} defaults to {got!r}, its declaration says {expected!r}")


def test_every_sampler_option_is_a_keyword_of_sample_and_of_the_sampler() -> None:
    """A new ``SamplerOptions`` field must reach ``sample()`` and ``DiffusionSampler`` (the rows above list them
    from the dataclass, so a field missing from a signature fails there; this pins the converse)."""
    sampler_keywords = set(inspect.signature(DiffusionSampler).parameters)
    assert sampler_keywords == set(_SAMPLER.as_dict())
    assert sampler_keywords <= set(inspect.signature(sample).parameters)


def test_the_paper_sizes_follow_the_frame_layout() -> None:
    """The backbone's 696 -> 220 (paper Table 5) is the 220-d frame layout twice plus the 256-d BPS code."""
    assert _BACKBONE.feature_dim == FEATURE_DIM == CONTACTS.stop == 220
    assert _default(TransformerBackbone, "in_dim") == 696 and _default(TransformerBackbone, "out_dim") == 220


def test_a_drifted_copy_is_caught() -> None:
    """The check itself: a function whose literal differs from the declaration fails the comparison."""
    def drifted(*, heads: int = _BACKBONE.heads + 1) -> None: ...

    with pytest.raises(AssertionError, match="defaults to 5, its declaration says 4"):
        test_keyword_default_equals_its_declaration(drifted, "heads", _BACKBONE.heads)
    with pytest.raises(AssertionError, match="has no keyword 'depth'"):
        _default(drifted, "depth")
