"""The typed option groups of :class:`~mamihoi.models.MaMiHOI`, declared once: ``backbone=``, ``kha=``, ``gapa=``.

Defaults are the paper's full model at the released sizes (paper Sec. 4.1 and Table 5; lijiaman/chois_release
``manip/model/transformer_object_motion_cond_diffusion.py`` for the backbone, DON738110198/MaMi-HOI
``manip/model/transformer_control_GAPA_motion_cond_diffusion.py`` for the adapters, whose GAPA attention uses
the backbone's ``d_k = d_v = 256``). Each default is declared once: the backbone's here (the building blocks
of :mod:`mamihoi.models.denoiser` and :mod:`mamihoi.models.conditioning` read theirs from these groups), the
adapters' in their own signatures (the adapters also attach to foreign models, without these groups).
``kha=None`` / ``gapa=None`` leave that adapter out. jsonargparse builds the groups from YAML directly
(``model.denoiser.init_args.gapa.tokens: dense``).

The constructor keywords of earlier releases (32 flat names such as ``use_kha``, ``gapa_heads``,
``cond_mask_input``) are translated by :func:`groups_from_flat`, in one place; :data:`FLAT_NAMES` says where each
one went.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

from mamihoi._options import keyword_defaults, options_from
from mamihoi.adapters import GAPA, KHA
from mamihoi.format.representation import FEATURE_DIM

__all__ = [
    "BackboneOptions", "KHAOptions", "GAPAOptions", "FLAT_NAMES", "as_group", "group_dicts", "groups_from_flat",
    "is_flat", "upgrade_init_args",
]

Activation = Literal["gelu", "relu"]
GapaTokens = Literal["global", "dense"]
KhaInjection = Literal["attention", "block"]
TimeFusion = Literal["none", "first", "mean"]


@dataclass(frozen=True)
class BackboneOptions:
    """The CHOIS-style transformer and its condition encoders.

    Attributes:
        feature_dim: per-frame motion features (220, :data:`mamihoi.format.FEATURE_DIM`).
        text_dim: CLIP text feature size (512).
        bps_points: number of BPS basis points (1024).
        bps_hidden: hidden width of the BPS encoder (512).
        bps_code_dim: size of the global BPS code concatenated to every frame (256).
        dim: transformer width (512).
        depth: transformer blocks (4).
        heads: attention heads (4).
        dim_head: width of one attention head (256).
        ff_dim: feed-forward hidden width (512).
        dropout: backbone dropout (0.1).
        activation: feed-forward activation ("relu" as both releases; "gelu" as the paper's Table 5).
        attention_bias: biases on the attention projections (as the release).
        position_offset: token k reads sinusoid row k + offset (1 as the release).
        time_sinusoid_dim: width of the sinusoidal timestep code (64).
        time_hidden_dim: hidden width of the timestep MLP (256).
        max_frames: longest window the position table covers (frames; the CLI links it to ``data.windows.length``).
        waypoint_mask_input: also feed the waypoint mask (``feature_dim`` more inputs per frame, and in KHA's
            hint). Earlier name: ``cond_mask_input``.
    """

    feature_dim: int = FEATURE_DIM
    text_dim: int = 512
    bps_points: int = 1024
    bps_hidden: int = 512
    bps_code_dim: int = 256
    dim: int = 512
    depth: int = 4
    heads: int = 4
    dim_head: int = 256
    ff_dim: int = 512
    dropout: float = 0.1
    activation: Activation = "relu"
    attention_bias: bool = True
    position_offset: int = 1
    time_sinusoid_dim: int = 64
    time_hidden_dim: int = 256
    max_frames: int = 511
    waypoint_mask_input: bool = False


@dataclass(frozen=True)
class KHAOptions:
    """The Kinematic Harmony Adapter (paper Sec. 3.3): a trainable copy of the blocks fed the hint.

    KHA's generic input is called the *hint* (ControlNet's term for any control signal); in MaMi-HOI the hint is
    the waypoints (masked, with the mask when ``BackboneOptions.waypoint_mask_input``).

    Attributes:
        hint_hidden: hidden width of the hint MLP (None: the backbone's ``dim``).
        scale: conditioning scale multiplying every residual.
        injection: where residual l enters main block l: "attention" (after the attention sub-block, before the
            feed-forward, as the release) or "block" (after the block).
        input_proj: the copy gets its own input projection (a copy of the backbone's, as the release's deep-copied
            decoder); False feeds it the backbone's projected tokens.
        waypoint_time_fusion: add the hint embedding to the copy's time token (paper Sec. 3.3): "first" (frame 0's
            embedding, as the release), "mean" (mean over valid frames) or "none".

    ``hint_hidden`` and ``scale`` default to :meth:`KHA.from_blocks <mamihoi.adapters.KHA.from_blocks>`'s.
    """

    hint_hidden: int | None = keyword_defaults(KHA.from_blocks)["hint_hidden"]
    scale: float = keyword_defaults(KHA.from_blocks)["scale"]
    injection: KhaInjection = "attention"
    input_proj: bool = True
    waypoint_time_fusion: TimeFusion = "first"

    def __post_init__(self) -> None:
        if self.injection not in ("attention", "block"):
            raise ValueError(f"KHAOptions.injection must be 'attention' or 'block', got {self.injection!r}")
        if self.waypoint_time_fusion not in ("none", "first", "mean"):
            raise ValueError("KHAOptions.waypoint_time_fusion must be 'none', 'first' or 'mean', got "
                             f"{self.waypoint_time_fusion!r}")


@dataclass(frozen=True)
class GAPAOptions:
    """The Geometry-Aware Proximity Adapter (paper Sec. 3.4) after the last block.

    Attributes:
        tokens: "global" (one geometry token: the BPS code projected, the paper's mode) or "dense" (one token per
            basis point, from its offset and position in metres).
        geometry_dim: width of the geometry tokens (512).
        heads: attention heads (4).
        dim_head: width of one head (256, the release's ``d_k``; :data:`mamihoi.adapters.gapa.GAPA_DIM_HEAD`).
        coord_dim: latent coordinate size per head (3).
        psi_hidden: hidden width of the psi MLP (128).
        gamma_init: initial distance sensitivity gamma (10).
        dropout: dropout on the attention weights.
        chunk_size: frames per chunk of the dense psi term (None: automatic).
        dense_hidden_dim: hidden width of the dense geometry-token MLP (dense mode).

    ``heads`` to ``chunk_size`` default to :class:`~mamihoi.adapters.GAPA`'s keyword defaults (declared there).
    """

    tokens: GapaTokens = "global"
    geometry_dim: int = 512
    heads: int = keyword_defaults(GAPA)["heads"]
    dim_head: int = keyword_defaults(GAPA)["dim_head"]
    coord_dim: int = keyword_defaults(GAPA)["coord_dim"]
    psi_hidden: int = keyword_defaults(GAPA)["psi_hidden"]
    gamma_init: float = keyword_defaults(GAPA)["gamma_init"]
    dropout: float = keyword_defaults(GAPA)["dropout"]
    chunk_size: int | None = keyword_defaults(GAPA)["chunk_size"]
    dense_hidden_dim: int = 256

    def __post_init__(self) -> None:
        if self.tokens not in ("global", "dense"):
            raise ValueError(f"GAPAOptions.tokens must be 'global' or 'dense', got {self.tokens!r}")


_GROUPS: dict[str, type] = {"backbone": BackboneOptions, "kha": KHAOptions, "gapa": GAPAOptions}

#: each flat constructor keyword of earlier releases -> (group, field); ``use_kha`` / ``use_gapa`` -> (group, None)
FLAT_NAMES: dict[str, tuple[str, str | None]] = {
    **{f.name: ("backbone", f.name) for f in fields(BackboneOptions) if f.name != "waypoint_mask_input"},
    "cond_mask_input": ("backbone", "waypoint_mask_input"),
    "use_kha": ("kha", None),
    "kha_hint_hidden": ("kha", "hint_hidden"), "kha_scale": ("kha", "scale"), "kha_injection": ("kha", "injection"),
    "kha_input_proj": ("kha", "input_proj"), "waypoint_time_fusion": ("kha", "waypoint_time_fusion"),
    "use_gapa": ("gapa", None),
    **{f"gapa_{f.name}": ("gapa", f.name) for f in fields(GAPAOptions) if f.name != "dense_hidden_dim"},
    "dense_hidden_dim": ("gapa", "dense_hidden_dim"),
}


def as_group(name: str, value: Any) -> Any:
    """``value`` as the dataclass of group ``name``: itself, None (no adapter), or a mapping of its fields."""
    cls = _GROUPS[name]
    if value is None or isinstance(value, cls):
        if value is None and name == "backbone":
            raise TypeError("backbone=None: pass BackboneOptions(...) (or leave it out for the paper's sizes)")
        return value
    if isinstance(value, Mapping):
        return options_from(cls, value, name)
    raise TypeError(f"{name} must be a {cls.__name__}, a mapping of its fields or None, got {type(value).__name__}")


def groups_from_flat(flat: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Apply flat keywords of earlier releases (``use_kha=False, gapa_heads=2, dim=128``) onto option groups.

    ``base``: the groups to start from (``backbone``/``kha``/``gapa`` -> dataclass, mapping or None; missing ones
    default to the full model). ``use_kha`` / ``use_gapa`` add or remove an adapter; an adapter's other keywords
    are ignored when it is left out (as the flat constructor did). Raises ``TypeError`` for an unknown keyword.
    """
    base = dict(base or {})
    groups: dict[str, Any] = {name: as_group(name, base[name]) if name in base else cls()
                              for name, cls in _GROUPS.items()}
    unknown = sorted(set(flat) - set(FLAT_NAMES))
    if unknown:
        raise TypeError(f"MaMiHOI got unknown keyword(s) {unknown}; options are grouped as backbone=BackboneOptions, "
                        "kha=KHAOptions, gapa=GAPAOptions (see mamihoi.models.options)")
    for switch, group in (("use_kha", "kha"), ("use_gapa", "gapa")):
        if switch in flat:
            groups[group] = (groups[group] or _GROUPS[group]()) if flat[switch] else None
    changes: dict[str, dict[str, Any]] = {name: {} for name in _GROUPS}
    for key, value in flat.items():
        group, field = FLAT_NAMES[key]
        if field is not None:
            changes[group][field] = value
    for group, values in changes.items():
        if values and groups[group] is not None:
            groups[group] = replace(groups[group], **values)
    return groups


def group_dicts(groups: Mapping[str, Any]) -> dict[str, dict[str, Any] | None]:
    """Plain dicts of the groups (what a checkpoint stores and jsonargparse rebuilds)."""
    return {name: None if groups[name] is None else asdict(groups[name]) for name in _GROUPS}


def upgrade_init_args(init_args: Mapping[str, Any]) -> dict[str, Any]:
    """A stored ``MaMiHOI`` config's ``init_args`` in today's groups; flat ones of earlier releases are translated.

    The one place that reads old checkpoints' denoiser hyperparameters (``HOIDiffusionModule.load_from_checkpoint``,
    ``mamihoi test --ckpt_path``, ``init_from_baseline``).
    """
    args = dict(init_args)
    flat = {key: args.pop(key) for key in list(args) if key not in _GROUPS and key != "bps_basis"}
    if not flat:
        return args
    return group_dicts(groups_from_flat(flat, {k: v for k, v in args.items() if k in _GROUPS}))


def is_flat(init_args: Mapping[str, Any]) -> bool:
    """Whether stored ``init_args`` use the flat keywords of earlier releases."""
    return any(key in FLAT_NAMES for key in init_args)

