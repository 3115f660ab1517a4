"""MaMiHOI: the CHOIS-style denoiser with the KHA and GAPA adapters composed in (paper Sec. 3, Fig. 3).

Per frame the backbone reads ``[x_t (220) | BPS code (256) | masked condition (220) | condition mask (220)?]``;
one prefix token ``time_encoder(t) + text_proj(clip)`` precedes the frames. KHA (a trainable copy of the blocks,
fed the per-frame hint = masked condition [| mask]) gives one zero-initialised residual per block, added inside
the block after attention (``kha_injection="attention"``, the release) or after the block (``"block"``). As in
the release, KHA's copy has its own input projection (``kha_input_proj``) and its time token carries the waypoint
embedding (``waypoint_time_fusion``, paper Sec. 3.3). GAPA refines the frame tokens after the last block, before
the output head, from one geometry token (``gapa_tokens="global"``: the BPS code projected to
``gapa_geometry_dim``, the paper's mode) or one token per basis point (``"dense"``). The network predicts x0.

The adapters are composed through their public hooks, exactly as a user attaches them to a foreign DiT:
``kha.attach(backbone.blocks, prefix_tokens=1, inject_into="attn_norm" | None)`` and
``gapa.attach(backbone.blocks, prefix_tokens=1)``, both registered on the model (``model.kha``, ``model.gapa``);
``forward`` computes their inputs (hint, the copy's own input, geometry tokens), enters ``kha.condition`` /
``gapa.condition`` and runs the plain ``backbone``.

``model(x_t [B,T,220], timesteps [B] long, conditions) -> x0_hat [B,T,220]`` with the ``conditions`` keys of the
batch contract (``cond``, ``cond_mask``, ``bps``, ``bps_centre``, ``text_embedding``, ``mask``).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Mapping
from typing import Any, Literal

import torch
from torch import Tensor, nn

from mamihoi.adapters import GAPA, KHA, freeze_base
from mamihoi.format.bps_basis import basis_points
from mamihoi.models.conditioning import BPSEncoder, DenseGeometryEncoder, TimestepEncoder
from mamihoi.models.denoiser import Activation, TransformerBackbone

__all__ = ["PAPER_VARIANTS", "MaMiHOI"]

GapaTokens = Literal["global", "dense"]
KhaInjection = Literal["attention", "block"]
TimeFusion = Literal["none", "first", "mean"]

#: Switches of the paper's configurations (Table 3 ablations, Table 7 costs) plus the dense-geometry mode.
PAPER_VARIANTS: dict[str, dict[str, Any]] = {
    "baseline": {"use_kha": False, "use_gapa": False},  # CHOIS
    "no_kha": {"use_kha": False, "use_gapa": True},  # "+ GAPA"
    "no_gapa": {"use_kha": True, "use_gapa": False},  # "+ KHA"
    "full": {"use_kha": True, "use_gapa": True},  # MaMi-HOI
    "dense": {"use_kha": True, "use_gapa": True, "gapa_tokens": "dense"},
}

_ADAPTER_PREFIXES = ("kha.", "kha_input_proj.", "gapa.", "bps_to_geometry.", "dense_geometry.")
#: hyperparameters that leave every weight shape unchanged, so a state dict cannot reveal them
SHAPELESS_HPARAMS = ("activation", "heads", "dim_head", "dropout", "position_offset")


class MaMiHOI(nn.Module):
    """Text-, geometry- and waypoint-conditioned x0 denoiser (defaults: the paper's full model and sizes).

    Args:
        feature_dim: per-frame motion features (220).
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
        max_frames: longest window the position table covers.
        cond_mask_input: also feed the condition mask (220 more inputs per frame, and in KHA's hint).
        use_kha: compose the Kinematic Harmony Adapter.
        kha_hint_hidden: hidden width of KHA's hint MLP (None: ``dim``).
        kha_scale: KHA conditioning scale.
        kha_injection: where KHA's residual l enters main block l: "attention" (after the attention sub-block,
            before the feed-forward, as the release: ``kha.attach(..., inject_into="attn_norm")``) or "block"
            (after the block, ``kha.attach``'s default).
        kha_input_proj: KHA's copy gets its own input projection (a copy of the backbone's, as the release's
            deep-copied decoder); False feeds the copy the backbone's projected tokens.
        waypoint_time_fusion: add the hint embedding to the time token of KHA's copy (paper Sec. 3.3): "first"
            (frame 0's embedding, as the release), "mean" (mean over valid frames) or "none".
        use_gapa: compose the Geometry-Aware Proximity Adapter.
        gapa_tokens: "global" (one token: the BPS code projected, the paper's mode) or "dense" (one token per
            basis point, needs ``bps_centre`` and ``bps_basis``).
        gapa_geometry_dim: width of GAPA's geometry tokens (512).
        gapa_heads: GAPA heads (4).
        gapa_dim_head: GAPA head width (256).
        gapa_coord_dim: GAPA latent coordinate size per head (3).
        gapa_psi_hidden: hidden width of GAPA's psi MLP (128).
        gapa_gamma_init: initial distance sensitivity gamma (10).
        gapa_dropout: dropout on GAPA's attention weights.
        gapa_chunk_size: frames per chunk of GAPA's dense psi term (None: automatic).
        dense_hidden_dim: hidden width of the dense geometry token MLP.
        bps_basis: [bps_points, 3] basis points (metres, relative to the object centre) for the dense mode;
            stored in the state dict. None in dense mode uses ``mamihoi.format.bps_basis``' fixed basis.
    """

    kha: KHA | None  # registered by kha.attach(..., host=self, name="kha") when use_kha
    gapa: GAPA | None  # registered by gapa.attach(..., host=self, name="gapa") when use_gapa

    def __init__(
        self,
        *,
        feature_dim: int = 220,
        text_dim: int = 512,
        bps_points: int = 1024,
        bps_hidden: int = 512,
        bps_code_dim: int = 256,
        dim: int = 512,
        depth: int = 4,
        heads: int = 4,
        dim_head: int = 256,
        ff_dim: int = 512,
        dropout: float = 0.1,
        activation: Activation = "relu",
        attention_bias: bool = True,
        position_offset: int = 1,
        time_sinusoid_dim: int = 64,
        time_hidden_dim: int = 256,
        max_frames: int = 511,
        cond_mask_input: bool = False,
        use_kha: bool = True,
        kha_hint_hidden: int | None = None,
        kha_scale: float = 1.0,
        kha_injection: KhaInjection = "attention",
        kha_input_proj: bool = True,
        waypoint_time_fusion: TimeFusion = "first",
        use_gapa: bool = True,
        gapa_tokens: GapaTokens = "global",
        gapa_geometry_dim: int = 512,
        gapa_heads: int = 4,
        gapa_dim_head: int = 256,
        gapa_coord_dim: int = 3,
        gapa_psi_hidden: int = 128,
        gapa_gamma_init: float = 10.0,
        gapa_dropout: float = 0.0,
        gapa_chunk_size: int | None = None,
        dense_hidden_dim: int = 256,
        bps_basis: Tensor | None = None,
    ) -> None:
        super().__init__()
        if gapa_tokens not in ("global", "dense"):
            raise ValueError(f"gapa_tokens must be 'global' or 'dense', got {gapa_tokens!r}")
        if kha_injection not in ("attention", "block"):
            raise ValueError(f"kha_injection must be 'attention' or 'block', got {kha_injection!r}")
        if waypoint_time_fusion not in ("none", "first", "mean"):
            raise ValueError(f"waypoint_time_fusion must be 'none', 'first' or 'mean', got {waypoint_time_fusion!r}")
        self._hparams = {key: value for key, value in locals().items()
                         if key not in {"self", "__class__", "bps_basis"}}
        self.feature_dim, self.text_dim, self.bps_points = feature_dim, text_dim, bps_points
        self.cond_mask_input = cond_mask_input
        self.use_kha, self.use_gapa, self.gapa_tokens = use_kha, use_gapa, gapa_tokens
        self.kha_injection, self.waypoint_time_fusion = kha_injection, waypoint_time_fusion
        self.hint_dim = feature_dim * (2 if cond_mask_input else 1)

        self.time_encoder = TimestepEncoder(dim, sinusoid_dim=time_sinusoid_dim, hidden_dim=time_hidden_dim)
        self.text_proj = nn.Linear(text_dim, dim)
        self.bps_encoder = BPSEncoder(bps_points, hidden_dim=bps_hidden, out_dim=bps_code_dim)
        self.backbone = TransformerBackbone(
            feature_dim + bps_code_dim + self.hint_dim, feature_dim, dim=dim, depth=depth, heads=heads,
            dim_head=dim_head, ff_dim=ff_dim, dropout=dropout, activation=activation,
            attention_bias=attention_bias, prefix_tokens=1, max_tokens=max_frames + 1,
            position_offset=position_offset,
        )
        # The adapters hook into the backbone's blocks and register as self.kha / self.gapa (same state-dict keys
        # as plain attributes), so the model's forward runs the path a user's attached model runs.
        self.kha_input_proj: nn.Linear | None = None
        if use_kha:
            kha = KHA.from_blocks(self.backbone.blocks, hint_dim=self.hint_dim, hint_hidden=kha_hint_hidden,
                                  dim=dim, scale=kha_scale)
            kha.attach(self.backbone.blocks, prefix_tokens=1, host=self, name="kha",
                       inject_into="attn_norm" if kha_injection == "attention" else None)
            if kha_input_proj:
                self.kha_input_proj = copy.deepcopy(self.backbone.input_proj)
        else:
            self.kha = None
        self.bps_to_geometry: nn.Linear | None = None
        self.dense_geometry: DenseGeometryEncoder | None = None
        if use_gapa:
            gapa = GAPA(dim, gapa_geometry_dim, heads=gapa_heads, dim_head=gapa_dim_head, coord_dim=gapa_coord_dim,
                        psi_hidden=gapa_psi_hidden, gamma_init=gapa_gamma_init, dropout=gapa_dropout,
                        chunk_size=gapa_chunk_size)
            gapa.attach(self.backbone.blocks, prefix_tokens=1, host=self, name="gapa")
            if gapa_tokens == "global":
                self.bps_to_geometry = nn.Linear(bps_code_dim, gapa_geometry_dim)
            else:
                basis = basis_points(bps_points) if bps_basis is None else bps_basis
                if basis.shape != (bps_points, 3):
                    raise ValueError(f"bps_basis must have shape [{bps_points}, 3], got {tuple(basis.shape)}")
                self.dense_geometry = DenseGeometryEncoder(basis, out_dim=gapa_geometry_dim,
                                                           hidden_dim=dense_hidden_dim)
        else:
            self.gapa = None

    # -- construction helpers --------------------------------------------------------------------------------
    @property
    def hparams(self) -> dict[str, Any]:
        """The constructor's keyword arguments (``bps_basis`` excepted: it travels in the state dict)."""
        return dict(self._hparams)

    @classmethod
    def paper(cls, variant: str = "full", **overrides: Any) -> MaMiHOI:
        """A paper configuration: ``"baseline"`` (CHOIS), ``"no_kha"`` (+GAPA), ``"no_gapa"`` (+KHA), ``"full"``,
        ``"dense"`` (full with one GAPA token per basis point); ``overrides`` change any constructor argument."""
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
            baseline: a ``MaMiHOI`` without adapters, or its ``state_dict`` (then ``overrides`` must give the sizes
                it was built with when they differ from the defaults, or ``baseline_hparams`` holds them).
            freeze_backbone: freeze every parameter outside the adapters (KHA, GAPA and GAPA's geometry tokens).
            baseline_hparams: the baseline's constructor arguments (its ``hparams``, as a checkpoint stores them),
                for a state-dict baseline: they are the defaults of the new model's settings and are checked.
            overrides: constructor arguments; default ``use_kha=True, use_gapa=True``, sizes from the baseline.

        Raises:
            ValueError: when a hyperparameter that keeps every weight shape (:data:`SHAPELESS_HPARAMS`:
                activation, heads and head width, dropout, position offset) differs from the baseline's.
                Without ``baseline_hparams`` a state dict cannot be checked for these.
        """
        if isinstance(baseline, MaMiHOI):
            if baseline.use_kha or baseline.use_gapa:
                raise ValueError("from_baseline expects a model without adapters (use_kha=False, use_gapa=False), "
                                 f"got use_kha={baseline.use_kha}, use_gapa={baseline.use_gapa}")
            stored: dict[str, Any] | None = baseline.hparams
            state = baseline.state_dict()
        elif isinstance(baseline, Mapping):
            stored = None if baseline_hparams is None else dict(baseline_hparams)
            state = dict(baseline)
        else:
            raise TypeError(f"baseline must be a MaMiHOI or a state dict, got {type(baseline).__name__}")
        settings = {**(stored or {}), "use_kha": True, "use_gapa": True, **overrides}
        if stored is not None:
            _check_shapeless(stored, settings)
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
        """Per-frame waypoint input [B, T, hint_dim]: masked condition (| mask as 0/1 when cond_mask_input)."""
        cond, cond_mask = conditions["cond"], conditions["cond_mask"]
        masked = torch.where(cond_mask, cond, torch.zeros((), dtype=cond.dtype, device=cond.device))
        if self.cond_mask_input:
            return torch.cat([masked, cond_mask.to(cond.dtype)], dim=-1)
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
            conditions: ``cond`` [B,T,F], ``cond_mask`` [B,T,F] bool, ``bps`` [B,N,3] (m), ``text_embedding``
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
            "cond": (batch, frames, self.feature_dim),
            "cond_mask": (batch, frames, self.feature_dim),
            "bps": (batch, self.bps_points, 3),
            "text_embedding": (batch, self.text_dim),
        }
        if self.dense_geometry is not None:
            expected["bps_centre"] = (batch, 3)
        if conditions.get("mask") is not None:
            expected["mask"] = (batch, frames)
        for key, shape in expected.items():
            if key not in conditions:
                raise KeyError(f"conditions lacks {key!r} (expected shape {list(shape)}); "
                               f"got keys {sorted(conditions)}")
            value = conditions[key]
            if not isinstance(value, Tensor) or tuple(value.shape) != shape:
                got = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
                raise ValueError(f"conditions[{key!r}] must have shape {list(shape)}, got {got}")
        for key in ("cond_mask", "mask"):
            if key in expected and conditions[key].dtype != torch.bool:
                raise TypeError(f"conditions[{key!r}] must be a bool tensor, got {conditions[key].dtype}")

    # -- introspection ---------------------------------------------------------------------------------------
    def parameter_counts(self) -> dict[str, int]:
        """Parameters per component (names as in the README's table) plus ``"total"``."""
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


def _check_shapeless(stored: Mapping[str, Any], settings: Mapping[str, Any]) -> None:
    """Refuse settings that differ from the baseline's in a hyperparameter no weight shape reveals."""
    import inspect

    defaults = {name: p.default for name, p in inspect.signature(MaMiHOI.__init__).parameters.items()}
    for key in SHAPELESS_HPARAMS:
        old, new = stored.get(key, defaults[key]), settings.get(key, defaults[key])
        if old != new:
            raise ValueError(f"from_baseline: {key}={new!r} but the baseline was trained with {key}={old!r}; weight "
                             f"shapes cannot show this, so the loaded backbone would compute something else: pass "
                             f"{key}={old!r}")
