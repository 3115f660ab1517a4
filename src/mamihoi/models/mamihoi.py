"""MaMiHOI: the CHOIS-style denoiser with the KHA and GAPA adapters composed in (paper Sec. 3, Fig. 3).

Per frame the backbone reads ``[x_t (220) | BPS code (256) | masked waypoints (220) | waypoint mask (220)?]``;
one prefix token ``time_encoder(t) + text_proj(clip)`` precedes the frames. KHA (a trainable copy of the blocks,
fed the per-frame hint; in MaMi-HOI the hint is the waypoints, masked [| mask]) gives one zero-initialised
residual per block, added inside the block after attention (``KHAOptions.injection="attention"``, the release) or
after the block (``"block"``). As in the release, KHA's copy has its own input projection (``input_proj``) and its
time token carries the waypoint embedding (``waypoint_time_fusion``, paper Sec. 3.3). GAPA refines the frame
tokens after the last block, before the output head, from one geometry token (``GAPAOptions.tokens="global"``:
the BPS code projected to ``geometry_dim``, the paper's mode) or one token per basis point (``"dense"``). The
network predicts x0. Options: :mod:`mamihoi.models.options` (``backbone=``, ``kha=``, ``gapa=``).

The adapters are composed through their public hooks, exactly as a user attaches them to a foreign DiT:
``kha.attach(backbone.blocks, prefix_tokens=1, inject_into="attn_norm" | None)`` and
``gapa.attach(backbone.blocks, prefix_tokens=1)``, both registered on the model (``model.kha``, ``model.gapa``);
``forward`` computes their inputs (hint, the copy's own input, geometry tokens), enters ``kha.condition`` /
``gapa.condition`` and runs the plain ``backbone``.

``model(x_t [B,T,220], timesteps [B] long, conditions) -> x0_hat [B,T,220]`` with the ``conditions`` keys of the
batch contract (``waypoints``, ``waypoint_mask``, ``bps``, ``bps_centre``, ``text_embedding``, ``mask``).
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from mamihoi.adapters import GAPA, KHA, freeze_base
from mamihoi.format.batch import RENAMED_BATCH_KEYS
from mamihoi.format.bps_basis import basis_points
from mamihoi.models.conditioning import BPSEncoder, DenseGeometryEncoder, TimestepEncoder
from mamihoi.models.base import HOIDenoiser
from mamihoi.models.denoiser import TransformerBackbone
from mamihoi.models.options import (
    FLAT_NAMES, BackboneOptions, GAPAOptions, KHAOptions, as_group, group_dicts, groups_from_flat, upgrade_init_args,
)

__all__ = ["PAPER_VARIANTS", "MaMiHOI", "BackboneOptions", "KHAOptions", "GAPAOptions"]

#: Adapter groups of the paper's configurations (Table 3 ablations, Table 7 costs) plus the dense-geometry mode;
#: ``MaMiHOI.paper(name)`` builds one. (The switches ``use_kha`` / ``use_gapa`` of earlier releases: ``kha`` /
#: ``gapa`` None or not.)
PAPER_VARIANTS: dict[str, dict[str, Any]] = {
    "baseline": {"kha": None, "gapa": None},  # CHOIS
    "no_kha": {"kha": None, "gapa": GAPAOptions()},  # "+ GAPA"
    "no_gapa": {"kha": KHAOptions(), "gapa": None},  # "+ KHA"
    "full": {"kha": KHAOptions(), "gapa": GAPAOptions()},  # MaMi-HOI
    "dense": {"kha": KHAOptions(), "gapa": GAPAOptions(tokens="dense")},
}

_ADAPTER_PREFIXES = ("kha.", "kha_input_proj.", "gapa.", "bps_to_geometry.", "dense_geometry.")
#: backbone options that leave every weight shape unchanged, so a state dict cannot reveal them
SHAPELESS_HPARAMS = ("activation", "heads", "dim_head", "dropout", "position_offset")


class MaMiHOI(HOIDenoiser):
    """Text-, geometry- and waypoint-conditioned x0 denoiser (defaults: the paper's full model and sizes).

    Args:
        backbone: the transformer and its condition encoders (:class:`~mamihoi.models.options.BackboneOptions`).
        kha: the Kinematic Harmony Adapter's options; None leaves KHA out.
        gapa: the Geometry-Aware Proximity Adapter's options; None leaves GAPA out.
        bps_basis: [bps_points, 3] basis points (metres, relative to the object centre) for dense GAPA tokens;
            stored in the state dict. None in dense mode uses ``mamihoi.format.bps_basis``' fixed basis.
        flat: the flat keywords of earlier releases (``use_kha``, ``gapa_heads``, ``dim``...), translated onto
            the groups with a ``DeprecationWarning`` (:data:`~mamihoi.models.options.FLAT_NAMES`).
    """

    kha: KHA | None  # registered by kha.attach(..., host=self, name="kha") with kha options
    gapa: GAPA | None  # registered by gapa.attach(..., host=self, name="gapa") with gapa options

    def __init__(
        self,
        *,
        backbone: BackboneOptions = BackboneOptions(),
        kha: KHAOptions | None = KHAOptions(),
        gapa: GAPAOptions | None = GAPAOptions(),
        bps_basis: Tensor | None = None,
        **flat: Any,
    ) -> None:
        super().__init__()
        groups = {"backbone": as_group("backbone", backbone), "kha": as_group("kha", kha),
                  "gapa": as_group("gapa", gapa)}
        if flat:
            moved = ", ".join(f"{k} -> {g}" + (f".{f}" if f else "") for k, (g, f) in
                              ((k, FLAT_NAMES.get(k, ("?", None))) for k in sorted(flat)))
            warnings.warn(f"MaMiHOI: flat keywords are deprecated, options are grouped now ({moved})",
                          DeprecationWarning, stacklevel=2)
            groups = groups_from_flat(flat, groups)
        b, kha_options, gapa_options = groups["backbone"], groups["kha"], groups["gapa"]
        self.options: dict[str, Any] = groups
        self.feature_dim, self.text_dim, self.bps_points = b.feature_dim, b.text_dim, b.bps_points
        self.waypoint_mask_input = b.waypoint_mask_input
        self.use_kha, self.use_gapa = kha_options is not None, gapa_options is not None
        # without the adapter, its attributes read the group's defaults
        gapa_or_default, kha_or_default = gapa_options or GAPAOptions(), kha_options or KHAOptions()
        self.gapa_tokens = gapa_or_default.tokens
        self.kha_injection, self.waypoint_time_fusion = kha_or_default.injection, kha_or_default.waypoint_time_fusion
        self.hint_dim = b.feature_dim * (2 if b.waypoint_mask_input else 1)

        self.time_encoder = TimestepEncoder(b.dim, sinusoid_dim=b.time_sinusoid_dim, hidden_dim=b.time_hidden_dim)
        self.text_proj = nn.Linear(b.text_dim, b.dim)
        self.bps_encoder = BPSEncoder(b.bps_points, hidden_dim=b.bps_hidden, out_dim=b.bps_code_dim)
        self.backbone = TransformerBackbone(
            b.feature_dim + b.bps_code_dim + self.hint_dim, b.feature_dim, dim=b.dim, depth=b.depth, heads=b.heads,
            dim_head=b.dim_head, ff_dim=b.ff_dim, dropout=b.dropout, activation=b.activation,
            attention_bias=b.attention_bias, prefix_tokens=1, max_tokens=b.max_frames + 1,
            position_offset=b.position_offset,
        )
        # The adapters hook into the backbone's blocks and register as self.kha / self.gapa (same state-dict keys
        # as plain attributes), so the model's forward runs the path a user's attached model runs.
        self.kha_input_proj: nn.Linear | None = None
        if kha_options is not None:
            adapter = KHA.from_blocks(self.backbone.blocks, hint_dim=self.hint_dim,
                                      hint_hidden=kha_options.hint_hidden, dim=b.dim, scale=kha_options.scale)
            adapter.attach(self.backbone.blocks, prefix_tokens=1, host=self, name="kha",
                           inject_into="attn_norm" if kha_options.injection == "attention" else None)
            if kha_options.input_proj:
                self.kha_input_proj = copy.deepcopy(self.backbone.input_proj)
        else:
            self.kha = None
        self.bps_to_geometry: nn.Linear | None = None
        self.dense_geometry: DenseGeometryEncoder | None = None
        if gapa_options is not None:
            g = gapa_options
            adapter = GAPA(b.dim, g.geometry_dim, heads=g.heads, dim_head=g.dim_head, coord_dim=g.coord_dim,
                           psi_hidden=g.psi_hidden, gamma_init=g.gamma_init, dropout=g.dropout,
                           chunk_size=g.chunk_size)
            adapter.attach(self.backbone.blocks, prefix_tokens=1, host=self, name="gapa")
            if g.tokens == "global":
                self.bps_to_geometry = nn.Linear(b.bps_code_dim, g.geometry_dim)
            else:
                basis = basis_points(b.bps_points) if bps_basis is None else bps_basis
                if basis.shape != (b.bps_points, 3):
                    raise ValueError(f"bps_basis must have shape [{b.bps_points}, 3], got {tuple(basis.shape)}")
                self.dense_geometry = DenseGeometryEncoder(basis, out_dim=g.geometry_dim,
                                                           hidden_dim=g.dense_hidden_dim)
        else:
            self.gapa = None

    # -- construction helpers --------------------------------------------------------------------------------
    @property
    def hparams(self) -> dict[str, Any]:
        """The option groups as plain dicts (``{"backbone": {...}, "kha": {...} | None, "gapa": ...}``): the
        constructor's keyword arguments, ``bps_basis`` excepted (it travels in the state dict)."""
        return group_dicts(self.options)

    @classmethod
    def paper(cls, variant: str = "full", **overrides: Any) -> MaMiHOI:
        """A paper configuration: ``"baseline"`` (CHOIS), ``"no_kha"`` (+GAPA), ``"no_gapa"`` (+KHA), ``"full"``,
        ``"dense"`` (full with one GAPA token per basis point); ``overrides`` replace any constructor argument
        (``backbone=BackboneOptions(dim=128)``; flat keywords of earlier releases apply onto the variant)."""
        if variant not in PAPER_VARIANTS:
            raise ValueError(f"variant must be one of {sorted(PAPER_VARIANTS)}, got {variant!r}")
        return cls(**{**PAPER_VARIANTS[variant], **overrides})

    @classmethod
    def from_baseline(
        cls,
        baseline: MaMiHOI | Mapping[str, Tensor],
        *,
        freeze_backbone: bool = False,
        baseline_hparams: Mapping[str, Any] | None = None,
        **overrides: Any,
    ) -> MaMiHOI:
        """Build an adapter model (default: the full one) from a trained baseline, ControlNet style.

        The baseline's weights load strictly into every non-adapter module, KHA's copy starts from the loaded
        blocks, and the adapters' output layers are zero, so the new model's output equals the baseline's.

        Args:
            baseline: a ``MaMiHOI`` without adapters, or its ``state_dict`` (then ``backbone=`` must give the
                sizes it was built with when they differ from the defaults, or ``baseline_hparams`` holds them).
            freeze_backbone: freeze every parameter outside the adapters (KHA, GAPA and GAPA's geometry tokens).
            baseline_hparams: the baseline's ``hparams`` (as a checkpoint stores them; the flat ones of earlier
                releases too), for a state-dict baseline: its backbone is the new model's default and is checked.
            overrides: constructor arguments (``backbone``, ``kha``, ``gapa``, ``bps_basis``, or flat keywords);
                default: both adapters, the baseline's backbone.

        Raises:
            ValueError: when a backbone option that keeps every weight shape (:data:`SHAPELESS_HPARAMS`:
                activation, heads and head width, dropout, position offset) differs from the baseline's.
                Without ``baseline_hparams`` a state dict cannot be checked for these.
        """
        if isinstance(baseline, MaMiHOI):
            if baseline.use_kha or baseline.use_gapa:
                raise ValueError("from_baseline expects a model without adapters (kha=None, gapa=None), "
                                 f"got use_kha={baseline.use_kha}, use_gapa={baseline.use_gapa}")
            stored: dict[str, Any] | None = baseline.hparams
            state = baseline.state_dict()
        elif isinstance(baseline, Mapping):
            stored = None if baseline_hparams is None else upgrade_init_args(baseline_hparams)
            state = dict(baseline)
        else:
            raise TypeError(f"baseline must be a MaMiHOI or a state dict, got {type(baseline).__name__}")
        named = {key: overrides.pop(key) for key in ("backbone", "kha", "gapa", "bps_basis") if key in overrides}
        settings = {"backbone": (stored or {}).get("backbone") or BackboneOptions(), "kha": KHAOptions(),
                    "gapa": GAPAOptions(), **named}
        if overrides:
            warnings.warn(f"MaMiHOI.from_baseline: flat keywords {sorted(overrides)} are deprecated; pass "
                          "backbone=/kha=/gapa= option groups", DeprecationWarning, stacklevel=2)
            settings = {**settings, **groups_from_flat(overrides, settings)}
        if stored is not None:
            _check_shapeless(as_group("backbone", stored["backbone"]), as_group("backbone", settings["backbone"]))
        stray = sorted(key for key in state if key.startswith(_ADAPTER_PREFIXES))
        if stray:
            raise ValueError(f"from_baseline: the baseline state dict holds adapter weights {stray[:4]}...")
        model = cls(**settings)
        own = {key for key in model.state_dict() if not key.startswith(_ADAPTER_PREFIXES)}
        missing, unexpected = sorted(own - set(state)), sorted(set(state) - own)
        if missing or unexpected:
            raise KeyError(f"from_baseline: state dict does not match the backbone: missing {missing[:6]}, "
                           f"unexpected {unexpected[:6]} (pass the baseline's sizes as keyword arguments)")
        result = model.load_state_dict(state, strict=False)  # strictness checked above, adapters stay new
        assert not result.unexpected_keys
        if model.kha is not None:
            for copy_block, block in zip(model.kha.blocks, model.backbone.blocks):
                copy_block.load_state_dict(block.state_dict(), strict=True)
        if model.kha_input_proj is not None:
            model.kha_input_proj.load_state_dict(model.backbone.input_proj.state_dict(), strict=True)
        if freeze_backbone:
            freeze_base(model, keep=model.adapter_modules())
        return model

    def adapter_modules(self) -> list[nn.Module]:
        """Trainable modules of the adapters that are not KHA/GAPA themselves (kept by ``freeze_base``)."""
        modules = (self.kha_input_proj, self.bps_to_geometry, self.dense_geometry)
        return [module for module in modules if module is not None]

    # -- forward ---------------------------------------------------------------------------------------------
    def hint(self, conditions: Mapping[str, Tensor]) -> Tensor:
        """Per-frame KHA hint [B, T, hint_dim]: the masked waypoints (| their mask as 0/1 with waypoint_mask_input)."""
        waypoints, given = conditions["waypoints"], conditions["waypoint_mask"]
        masked = torch.where(given, waypoints, torch.zeros((), dtype=waypoints.dtype, device=waypoints.device))
        if self.waypoint_mask_input:
            return torch.cat([masked, given.to(waypoints.dtype)], dim=-1)
        return masked

    def prefix_token(self, timesteps: Tensor, text_embedding: Tensor) -> Tensor:
        """[B] timesteps, [B, text_dim] -> the conditioning token [B, 1, dim]."""
        return (self.time_encoder(timesteps) + self.text_proj(text_embedding))[:, None]

    def frame_inputs(self, x_t: Tensor, conditions: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """-> (frames [B, T, in_dim], hint [B, T, hint_dim], BPS code [B, bps_code_dim])."""
        code = self.bps_encoder(conditions["bps"])
        hint = self.hint(conditions)
        frames = torch.cat([x_t, code[:, None].expand(-1, x_t.shape[1], -1).to(x_t.dtype), hint], dim=-1)
        return frames, hint, code

    def waypoint_time_embedding(self, hint: Tensor, frame_mask: Tensor | None) -> Tensor:
        """Waypoint embedding fused into KHA's time token: [B, T, hint_dim] -> [B, 1, dim] (zeros for "none")."""
        if self.kha is None:
            raise RuntimeError("waypoint_time_embedding: this model has no KHA (use_kha=False)")
        if self.waypoint_time_fusion == "first":
            return self.kha.hint_encoder(hint[:, :1])
        embedding = self.kha.hint_encoder(hint)
        if self.waypoint_time_fusion == "none":
            return embedding.new_zeros(hint.shape[0], 1, embedding.shape[-1])
        weight = (torch.ones(hint.shape[:2], device=hint.device) if frame_mask is None else frame_mask.float())
        weight = (weight / weight.sum(dim=1, keepdim=True).clamp_min(1.0)).to(embedding.dtype)
        return torch.einsum("bt,btd->bd", weight, embedding)[:, None]

    def kha_copy_input(self, frames: Tensor, prefix: Tensor, hint: Tensor,
                       frame_mask: Tensor | None) -> Tensor | None:
        """The input of KHA's copy stack [B, 1 + T, dim] (``kha.condition(copy_input=...)``), before the hint.

        Its own projection of ``frames`` (``kha_input_proj``; else the backbone's) with the time token plus the
        fused waypoint embedding as its prefix, and the positions. None (the copy reads the backbone's own input
        tokens) without KHA, or without its own projection and fusion."""
        if self.kha is None or (self.kha_input_proj is None and self.waypoint_time_fusion == "none"):
            return None
        copy_prefix = prefix
        if self.waypoint_time_fusion != "none":
            copy_prefix = prefix + self.waypoint_time_embedding(hint, frame_mask).to(prefix.dtype)
        return self.backbone.embed(frames, copy_prefix, projection=self.kha_input_proj)

    def geometry_tokens(self, conditions: Mapping[str, Tensor], code: Tensor) -> Tensor:
        """GAPA's keys/values: [B, 1, geometry_dim] (global) or [B, bps_points, geometry_dim] (dense)."""
        if self.dense_geometry is not None:
            return self.dense_geometry(conditions["bps"], conditions["bps_centre"])
        if self.bps_to_geometry is None:
            raise RuntimeError("geometry_tokens: this model has no GAPA (use_gapa=False)")
        return self.bps_to_geometry(code)[:, None]

    def forward(self, x_t: Tensor, timesteps: Tensor, conditions: Mapping[str, Tensor]) -> Tensor:
        """Predict x0.

        Args:
            x_t: [B, T, feature_dim] noisy motion.
            timesteps: [B] long diffusion steps.
            conditions: ``waypoints`` [B,T,F], ``waypoint_mask`` [B,T,F] bool, ``bps`` [B,N,3] (m), ``text_embedding``
                [B,text_dim], optional ``mask`` [B,T] bool (True = valid frame; padded frames do not reach valid
                outputs), ``bps_centre`` [B,3] (m; dense mode).
        Returns:
            [B, T, feature_dim] predicted clean motion (padded frames hold unspecified values).
        """
        self._check(x_t, timesteps, conditions)
        frames, hint, code = self.frame_inputs(x_t, conditions)
        prefix = self.prefix_token(timesteps, conditions["text_embedding"])
        frame_mask = conditions.get("mask")
        # plain `with` statements, not an ExitStack: torch.compile traces these without a graph break
        kha_input = contextlib.nullcontext() if self.kha is None else self.kha.condition(
            hint, copy_input=self.kha_copy_input(frames, prefix, hint, frame_mask))
        gapa_input = contextlib.nullcontext() if self.gapa is None else self.gapa.condition(
            self.geometry_tokens(conditions, code))
        with kha_input, gapa_input:
            return self.backbone(frames, prefix, frame_mask)

    def _check(self, x_t: Tensor, timesteps: Tensor, conditions: Mapping[str, Tensor]) -> None:
        if not isinstance(x_t, Tensor) or x_t.dim() != 3 or x_t.shape[-1] != self.feature_dim:
            got = tuple(x_t.shape) if isinstance(x_t, Tensor) else type(x_t).__name__
            raise ValueError(f"x_t must have shape [B, T, {self.feature_dim}], got {got}")
        batch, frames = x_t.shape[:2]
        if not isinstance(timesteps, Tensor) or timesteps.shape != (batch,):
            got = tuple(timesteps.shape) if isinstance(timesteps, Tensor) else type(timesteps).__name__
            raise ValueError(f"timesteps must have shape [{batch}], got {got}")
        if not isinstance(conditions, Mapping):
            raise TypeError(f"conditions must be a mapping of tensors, got {type(conditions).__name__}")
        expected = {
            "waypoints": (batch, frames, self.feature_dim),
            "waypoint_mask": (batch, frames, self.feature_dim),
            "bps": (batch, self.bps_points, 3),
            "text_embedding": (batch, self.text_dim),
        }
        if self.dense_geometry is not None:
            expected["bps_centre"] = (batch, 3)
        if conditions.get("mask") is not None:
            expected["mask"] = (batch, frames)
        for key, shape in expected.items():
            if key not in conditions:
                old = [o for o, new in RENAMED_BATCH_KEYS.items() if new == key and o in conditions]
                hint = f" ({old[0]!r} is its earlier name; conditions_from_batch renames it)" if old else ""
                raise KeyError(f"conditions lacks {key!r} (expected shape {list(shape)}){hint}; "
                               f"got keys {sorted(conditions)}")
            value = conditions[key]
            if not isinstance(value, Tensor) or tuple(value.shape) != shape:
                got = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
                raise ValueError(f"conditions[{key!r}] must have shape {list(shape)}, got {got}")
        for key in ("waypoint_mask", "mask"):
            if key in expected and conditions[key].dtype != torch.bool:
                raise TypeError(f"conditions[{key!r}] must be a bool tensor, got {conditions[key].dtype}")

    # -- introspection ---------------------------------------------------------------------------------------
    def parameter_counts(self) -> dict[str, int]:
        """Parameters per component (names as in docs/concepts/denoiser.md, "Parameter counts") plus ``"total"``."""
        def count(module: nn.Module | None) -> int:
            return 0 if module is None else sum(p.numel() for p in module.parameters())

        blocks = count(self.backbone.blocks)
        counts = {
            "backbone.input_proj": count(self.backbone.input_proj),
            "backbone.blocks": blocks,
            "output_proj": count(self.backbone.output_proj),
            "time_encoder": count(self.time_encoder),
            "text_proj": count(self.text_proj),
            "bps_encoder": count(self.bps_encoder),
            "kha.blocks": count(self.kha.blocks) if self.kha is not None else 0,
            "kha_input_proj": count(self.kha_input_proj),
            "kha.hint_encoder": count(self.kha.hint_encoder) if self.kha is not None else 0,
            "kha.zero_linears": count(self.kha.zero_linears) if self.kha is not None else 0,
            "gapa": count(self.gapa),
            "bps_to_geometry": count(self.bps_to_geometry),
            "dense_geometry": count(self.dense_geometry),
        }
        total = sum(p.numel() for p in self.parameters())
        if total != sum(counts.values()):
            raise RuntimeError(f"parameter_counts: components sum to {sum(counts.values())}, model has {total}")
        counts["total"] = total
        return counts


def _check_shapeless(stored: BackboneOptions, settings: BackboneOptions) -> None:
    """Refuse a backbone that differs from the baseline's in an option no weight shape reveals."""
    for key in SHAPELESS_HPARAMS:
        old, new = getattr(stored, key), getattr(settings, key)
        if old != new:
            raise ValueError(f"from_baseline: {key}={new!r} but the baseline was trained with {key}={old!r}; weight "
                             f"shapes cannot show this, so the loaded backbone would compute something else: pass "
                             f"backbone=BackboneOptions({key}={old!r}, ...)")
