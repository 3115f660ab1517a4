"""Parameter counts of the released layers, derived from their definitions (not from our modules).

Every function mirrors one released constructor, layer by layer; nn.Linear(i, o) and nn.Conv1d(i, o, 1) have
i * o + o parameters, nn.LayerNorm(d) 2 d, a frozen nn.Embedding(n, d) n * d (it is an nn.Parameter, so the
release's ``sum(p.numel() for p in model.parameters())`` counts it).
Files: C = lijiaman/chois_release, M = DON738110198/MaMi-HOI.
"""

from __future__ import annotations


def linear(i: int, o: int) -> int:
    return i * o + o


def layer_norm(d: int) -> int:
    return 2 * d


def decoder_layer(d_model: int = 512, n_head: int = 4, d_k: int = 256, d_v: int = 256) -> int:
    """C manip/model/transformer_module.py ``DecoderLayer``: ``MultiHeadAttention`` (w_q, w_k, w_v, fc with
    bias, layer_norm) + ``PositionwiseFeedForward(d_model, d_model)`` (two Conv1d(k=1), layer_norm)."""
    attention = 2 * linear(d_model, n_head * d_k) + linear(d_model, n_head * d_v) + linear(n_head * d_v, d_model)
    feed_forward = 2 * linear(d_model, d_model)
    return attention + layer_norm(d_model) + feed_forward + layer_norm(d_model)


def decoder(d_feats: int = 696, d_model: int = 512, n_layers: int = 4, max_timesteps: int = 121) -> dict[str, int]:
    """C/M ``Decoder``: start_conv Conv1d(d_feats, d_model, 1), position_vec Embedding(max_timesteps + 1, d_model)
    (frozen), n_layers decoder layers."""
    return {"start_conv": linear(d_feats, d_model), "position_vec": (max_timesteps + 1) * d_model,
            "layers": n_layers * decoder_layer(d_model)}


def gapa(d_model: int = 512, n_head: int = 4, d_k: int = 256, d_v: int = 256) -> int:
    """M manip/model/control_GAPA_transformer_module.py ``GeometryAwareProximityAdapter``."""
    return (2 * linear(d_model, n_head * d_k) + linear(d_model, n_head * d_v)  # w_q, w_k, w_v
            + 2 * linear(d_model, n_head * 3)  # geo_proj_q, geo_proj_k
            + 1  # dist_scale
            + linear(3, d_v // 2) + linear(d_v // 2, d_v)  # rel_geo_encoder
            + linear(n_head * d_v, d_model) + layer_norm(d_model))  # fc, layer_norm


def release_components(full: bool) -> dict[str, int]:
    """C manip/model/transformer_object_motion_cond_diffusion.py (baseline) and M
    manip/model/transformer_control_GAPA_motion_cond_diffusion.py (full): ``ObjectCondGaussianDiffusion``
    (bps_encoder 3072 -> 512 -> 256, clip_encoder 512 -> 512) around ``TransformerDiffusionModel`` (decoder,
    linear_out 512 -> 220, time_mlp 64 -> 256 -> 512; M adds control_transformer = deepcopy(decoder), hint_block
    220 -> 512 -> 512, 4 zero_convs 512 -> 512, gaa_block, bps_proj 256 -> 512)."""
    backbone = sum(decoder().values())
    parts = {"backbone": backbone, "output": linear(512, 220), "time_mlp": linear(64, 256) + linear(256, 512),
             "text_proj": linear(512, 512), "bps_encoder": linear(1024 * 3, 512) + linear(512, 256)}
    if full:
        parts.update({"kha_copy": backbone, "hint_mlp": linear(220, 512) + linear(512, 512),
                      "zero_linears": 4 * linear(512, 512), "gapa": gapa(), "bps_proj": linear(256, 512)})
    return parts
