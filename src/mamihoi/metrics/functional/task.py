"""Task-level interaction metrics: D_hand (hand-object distance on ground-truth contact frames) and the
heuristic task success rate TSR.

TSR (a heuristic; the paper gives no exact rule): a sequence succeeds when
1. the predicted object COM at the last valid frame lies within ``target_radius`` (20 cm) of the ground-truth
   final COM, and
2. on every *transport* frame (a frame t whose ground-truth object COM moves faster than ``transport_speed``
   to frame t + 1) the predicted hand-object distance (closest hand) is below ``hand_radius`` (15 cm).
A sequence without transport frames only needs condition 1.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mamihoi.metrics.functional._results import MaskedValue

TARGET_RADIUS = 0.20
HAND_RADIUS = 0.15
TRANSPORT_SPEED = 0.15  # m/s
FPS = 30.0


def hand_distance_on_contact(
    distance: Tensor, target_contact: Tensor, mask: Tensor, *, drop_zero: bool = False
) -> MaskedValue:
    """D_hand: per sequence, mean over ground-truth contact frames of the closest hand's distance.

    With the distances of all body vertices (``H = 1``, the per-frame minimum over the whole body) and
    ``drop_zero=True`` this is the MaMi-HOI release's D_hand (DON738110198/MaMi-HOI
    ``t2m_eval/evaluation_metrics.py``, ``compute_metrics``; ``train/trainer_control_GAPA_chois.py`` averages
    only the sequences whose value is > 0).

    Args:
        distance: ``[B, T, H]`` predicted distances to the object (H hands, or 1 for the whole body), metres.
        target_contact: ``[B, T]`` bool ground-truth contact frames.
        mask: ``[B, T]`` bool.
        drop_zero: also mark sequences whose value is exactly 0 as not valid (the release's final filter).

    Returns:
        :class:`MaskedValue` ``(value [B] metres, valid [B] bool)``; ``valid`` is False (value 0) without
        ground-truth contact.
    """
    frames = target_contact & mask
    closest = distance.amin(dim=-1)
    total = torch.where(frames, closest, torch.zeros_like(closest)).sum(dim=1)
    count = frames.sum(dim=1)
    value = total / count.clamp(min=1).to(total.dtype)
    valid = (count > 0) & (value > 0) if drop_zero else count > 0
    return MaskedValue(value, valid)


def transport_frames(target_com: Tensor, mask: Tensor, *, speed: float = TRANSPORT_SPEED, fps: float = FPS) -> Tensor:
    """Frames t whose ground-truth object COM moves more than ``speed / fps`` metres to frame t + 1, ``[B, T]``."""
    step = torch.linalg.vector_norm(target_com[:, 1:] - target_com[:, :-1], dim=-1)
    moving = (step > speed / fps) & mask[:, 1:]
    return torch.cat([moving, torch.zeros_like(moving[:, :1])], dim=1)


def task_success(
    pred_com: Tensor,
    target_com: Tensor,
    distance: Tensor,
    mask: Tensor,
    *,
    target_radius: float = TARGET_RADIUS,
    hand_radius: float = HAND_RADIUS,
    transport_speed: float = TRANSPORT_SPEED,
    fps: float = FPS,
) -> Tensor:
    """TSR per sequence (see the module docstring), ``[B]`` float in {0, 1}.

    Args:
        pred_com, target_com: ``[B, T, 3]`` metres.
        distance: ``[B, T, H]`` predicted hand-object distances, metres.
        mask: ``[B, T]`` bool prefix mask.
    """
    lengths = mask.sum(dim=1)
    batch = torch.arange(pred_com.shape[0], device=pred_com.device)
    last = (lengths - 1).clamp(min=0)
    reached = torch.linalg.vector_norm(pred_com[batch, last] - target_com[batch, last], dim=-1) < target_radius
    transport = transport_frames(target_com, mask, speed=transport_speed, fps=fps)
    held = (distance.amin(dim=-1) < hand_radius) | ~transport
    return (reached & held.all(dim=1)).to(torch.float64)
