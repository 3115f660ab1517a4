"""The text-motion evaluator behind FID and R-precision (paper App. B.1, "HOI-BiGRU").

Architecture (lijiaman/chois_release ``t2m_eval/networks/modules.py``, itself Guo et al. 2022's text-to-motion
evaluator): a movement encoder (``MovementConvEncoder``: two stride-2 1-D convolutions, so one latent step per
``unit_length = 4`` frames) feeds a bidirectional GRU (``MotionEncoderBiGRUCo``) whose last forward and backward
states are projected to the co-embedding (512). Per paper App. B.1 the motion stream reads the 216 HOI channels
of a frame (object centre 3, object rotation relative to the first frame 9, 24 joint positions 72, 22 joint
rotations in 6D 132; the 220-d layout without the 4 contacts) and the text stream is the frozen CLIP embedding
the data module provides, projected by an MLP to the co-embedding. Differences from the reference: the
movement encoder is trained jointly with the BiGRU (CHOIS pre-trains it in a separate autoencoder stage and
freezes it), and padded sequences are packed without sorting (``enforce_sorted=False``).

The loss is the reference's contrastive loss (``ContrastiveLoss`` with ``TextMotionMatchTrainer.backward``):
``mean(d(t_i, m_i)^2) + mean(max(0, margin - d(t_i, m_{i+s}))^2)`` for a random cyclic shift ``s`` of the batch,
margin 10 (the text-to-motion training options). The reference draws ``s`` in ``0..B-2``, where ``s = 0`` makes
every "negative" a positive; here ``s`` is drawn in ``1..B-1``.

Input scaling: positions (object centre, joints) are min-max normalised to [-1, 1] with the statistics of the
training windows, which the evaluator keeps as buffers (:class:`~mamihoi.format.representation.Representation`),
so the same trained evaluator scores any model's samples the same way.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence

from mamihoi.body.rotations import matrix_to_rot6d
from mamihoi.format.batch import HOIMotion
from mamihoi.format.representation import FEATURE_DIM, MinMaxStats, Representation

__all__ = ["MOTION_FEATURE_DIM", "hoi_motion_features", "MovementConvEncoder", "MotionEncoderBiGRU",
           "TextProjection", "TextMotionEvaluator", "contrastive_loss"]

#: channels of one frame the motion stream reads (paper App. B.1)
MOTION_FEATURE_DIM = 216


def hoi_motion_features(motion: HOIMotion) -> Tensor:
    """Raw per-frame HOI features ``[B, T, 216]`` of decoded motion, in the 220-d layout's order.

    Object centre (m), object rotation relative to the window's first frame ``R_t R_0^T`` (row-major 9), 24 joint
    positions (m), 22 global joint rotations as 6D (first two rows). Padded frames are zeroed.
    """
    rel = motion.object_rot @ motion.object_rot[:, :1].transpose(-1, -2)
    lead = motion.joints.shape[:2]
    features = torch.cat([
        motion.object_com, rel.reshape(*lead, 9), motion.joints.reshape(*lead, 72),
        matrix_to_rot6d(motion.joint_rot).reshape(*lead, 132),
    ], dim=-1)
    return features * motion.mask[..., None].to(features.dtype)


class MovementConvEncoder(nn.Module):
    """``[B, T, input] -> [B, T // 4, latent]``: Conv1d(k4, s2) -> Dropout -> LeakyReLU twice, then a Linear.

    Parameter names (``main.0``, ``main.3``, ``out_net``) are the reference's, so its checkpoints load.
    """

    def __init__(self, input_size: int, hidden_size: int = 512, output_size: int = 512, dropout: float = 0.2) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, 4, 2, 1), nn.Dropout(dropout), nn.LeakyReLU(0.2),
            nn.Conv1d(hidden_size, output_size, 4, 2, 1), nn.Dropout(dropout), nn.LeakyReLU(0.2),
        )
        self.out_net = nn.Linear(output_size, output_size)
        for module in (*self.main, self.out_net):
            if isinstance(module, (nn.Conv1d, nn.Linear)):
                nn.init.xavier_normal_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.out_net(self.main(x.transpose(1, 2)).transpose(1, 2))


def _projection(in_size: int, hidden: int, out_size: int) -> nn.Sequential:
    """Linear -> LayerNorm -> LeakyReLU -> Linear (the reference's ``output_net``)."""
    net = nn.Sequential(nn.Linear(in_size, hidden), nn.LayerNorm(hidden), nn.LeakyReLU(0.2),
                        nn.Linear(hidden, out_size))
    for layer in (net[0], net[3]):
        nn.init.xavier_normal_(layer.weight)
        nn.init.zeros_(layer.bias)
    return net


class MotionEncoderBiGRU(nn.Module):
    """``[B, L, input]`` with lengths ``[B]`` -> ``[B, output]``: Linear, BiGRU from a learned initial state, the
    last forward and backward states concatenated and projected (reference ``MotionEncoderBiGRUCo``)."""

    def __init__(self, input_size: int = 512, hidden_size: int = 1024, output_size: int = 512) -> None:
        super().__init__()
        self.input_emb = nn.Linear(input_size, hidden_size)
        nn.init.xavier_normal_(self.input_emb.weight)
        nn.init.zeros_(self.input_emb.bias)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _projection(2 * hidden_size, hidden_size, output_size)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, x: Tensor, lengths: Tensor) -> Tensor:
        emb = self.input_emb(x)
        packed = pack_padded_sequence(emb, lengths.clamp(1, x.shape[1]).cpu(), batch_first=True,
                                      enforce_sorted=False)
        _, last = self.gru(packed, self.hidden.expand(-1, x.shape[0], -1).contiguous())
        return self.output_net(torch.cat([last[0], last[1]], dim=-1))


class TextProjection(nn.Module):
    """Frozen CLIP text features ``[B, text_dim]`` -> co-embedding ``[B, output]`` (an MLP)."""

    def __init__(self, text_dim: int = 512, hidden_size: int = 512, output_size: int = 512) -> None:
        super().__init__()
        self.output_net = _projection(text_dim, hidden_size, output_size)

    def forward(self, text_embedding: Tensor) -> Tensor:
        return self.output_net(text_embedding)


class TextMotionEvaluator(nn.Module):
    """Co-embeds texts (CLIP features) and HOI motions; Euclidean distances in that space give R-precision, FID.

    Args:
        text_dim: size of the CLIP text embedding (512 for ViT-B/32).
        motion_dim: channels per frame (216, :func:`hoi_motion_features`).
        movement_hidden, movement_latent: movement encoder widths (reference 512, 512).
        motion_hidden: BiGRU width (reference 1024). text_hidden: text MLP width (reference 512).
        coemb_dim: co-embedding size (reference 512).
        unit_length: frames per latent step (4: two stride-2 convolutions).
        dropout: movement encoder dropout (reference 0.2).
        stats: min-max statistics of the training windows (set later by ``set_normalisation`` otherwise).
    """

    def __init__(self, *, text_dim: int = 512, motion_dim: int = MOTION_FEATURE_DIM, movement_hidden: int = 512,
                 movement_latent: int = 512, motion_hidden: int = 1024, text_hidden: int = 512,
                 coemb_dim: int = 512, unit_length: int = 4, dropout: float = 0.2,
                 stats: MinMaxStats | None = None) -> None:
        super().__init__()
        if motion_dim != MOTION_FEATURE_DIM:
            raise ValueError(f"motion_dim: the HOI features have {MOTION_FEATURE_DIM} channels, got {motion_dim}")
        if unit_length != 4:
            raise ValueError(f"unit_length: two stride-2 convolutions downsample by 4, got {unit_length}")
        self.config: dict[str, Any] = dict(
            text_dim=text_dim, motion_dim=motion_dim, movement_hidden=movement_hidden,
            movement_latent=movement_latent, motion_hidden=motion_hidden, text_hidden=text_hidden,
            coemb_dim=coemb_dim, unit_length=unit_length, dropout=dropout)
        self.unit_length = unit_length
        self.normalisation = Representation(stats)
        self.movement_encoder = MovementConvEncoder(motion_dim, movement_hidden, movement_latent, dropout)
        self.motion_encoder = MotionEncoderBiGRU(movement_latent, motion_hidden, coemb_dim)
        self.text_encoder = TextProjection(text_dim, text_hidden, coemb_dim)

    def set_normalisation(self, stats: MinMaxStats) -> None:
        """Use these min-max statistics of the training windows for the position channels."""
        self.normalisation.set_stats(stats)

    def normalise(self, features: Tensor) -> Tensor:
        """Raw ``[B, T, 216]`` features -> the encoder's input scale (positions to [-1, 1])."""
        padded = torch.cat([features, features.new_zeros(*features.shape[:-1], FEATURE_DIM - features.shape[-1])], -1)
        return self.normalisation.normalise(padded)[..., :MOTION_FEATURE_DIM]

    def encode_features(self, features: Tensor, lengths: Tensor) -> Tensor:
        """Normalised features ``[B, T, 216]`` and frame counts ``[B]`` -> motion co-embeddings ``[B, coemb]``."""
        if features.dim() != 3 or features.shape[-1] != MOTION_FEATURE_DIM:
            raise ValueError(f"features: expected [B, T, {MOTION_FEATURE_DIM}], got {list(features.shape)}")
        if features.shape[1] < self.unit_length:
            raise ValueError(f"features: at least {self.unit_length} frames are needed, got {features.shape[1]}")
        movements = self.movement_encoder(features)
        return self.motion_encoder(movements, torch.div(lengths, self.unit_length, rounding_mode="floor"))

    def encode_motion(self, motion: HOIMotion) -> Tensor:
        """Decoded motion (canonical window frame, metres) -> motion co-embeddings ``[B, coemb]``."""
        features = self.normalise(hoi_motion_features(motion).to(self.motion_encoder.hidden.dtype))
        features = features * motion.mask[..., None].to(features.dtype)
        return self.encode_features(features, motion.mask.sum(-1))

    def encode_text(self, text_embedding: Tensor) -> Tensor:
        """CLIP text embeddings ``[B, text_dim]`` -> text co-embeddings ``[B, coemb]``."""
        if text_embedding.dim() != 2 or text_embedding.shape[-1] != self.config["text_dim"]:
            raise ValueError(f"text_embedding: expected [B, {self.config['text_dim']}], "
                             f"got {list(text_embedding.shape)}")
        return self.text_encoder(text_embedding.to(self.motion_encoder.hidden.dtype))

    def forward(self, motion: HOIMotion, text_embedding: Tensor) -> tuple[Tensor, Tensor]:
        """``(text co-embeddings, motion co-embeddings)``, both ``[B, coemb]``."""
        return self.encode_text(text_embedding), self.encode_motion(motion)


def contrastive_loss(text: Tensor, motion: Tensor, *, margin: float = 10.0, shift: int = 1) -> dict[str, Tensor]:
    """The reference's contrastive loss on co-embeddings ``[B, D]`` (see the module docstring).

    Returns ``{"loss", "loss_pos", "loss_neg"}``; negatives pair text i with motion ``(i + shift) % B``.
    """
    if text.shape != motion.shape or text.dim() != 2 or text.shape[0] < 2:
        raise ValueError(f"contrastive_loss: expected matching [B >= 2, D] embeddings, got {list(text.shape)} "
                         f"and {list(motion.shape)}")
    if not 0 < shift < text.shape[0]:
        raise ValueError(f"shift: expected 1..{text.shape[0] - 1}, got {shift}")
    positive = (text - motion).norm(dim=-1)
    negative = (text - motion.roll(-shift, dims=0)).norm(dim=-1)
    loss_pos = positive.square().mean()
    loss_neg = (margin - negative).clamp_min(0).square().mean()
    return {"loss": loss_pos + loss_neg, "loss_pos": loss_pos, "loss_neg": loss_neg}
