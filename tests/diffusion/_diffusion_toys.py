"""Small, self-consistent HOI batches and a tiny denoiser following the forward contract, for the diffusion tests.

The batches are built the way the datamodule builds them: joint positions come from FK of the rotations with
the batch's rest offsets (so the FK loss of the clean sample is 0), then the real ``Representation`` normalises.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor, nn

from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d
from mamihoi.body.skeleton import DEFAULT_REST_OFFSETS, forward_kinematics
from mamihoi.format.representation import FEATURE_DIM, MinMaxStats, Representation, pack_features

BPS_POINTS = 64  # the real batch has 1024; the contract leaves the count free


def make_raw(batch_size: int, frames: int, *, seed: int = 0) -> dict[str, Tensor]:
    """Raw (metric) frames [B,T,220] and the per-sequence pieces they were built from."""
    g = torch.Generator().manual_seed(seed)
    rest = DEFAULT_REST_OFFSETS.expand(batch_size, 24, 3) * (1 + 0.05 * torch.randn(batch_size, 1, 1, generator=g))
    time = torch.linspace(0, 1, frames)[None, :, None, None]
    phase = torch.randn(batch_size, 1, 22, 3, generator=g)
    local_aa = 0.3 * torch.sin(2 * math.pi * time + phase)  # smooth per-joint motion
    local_aa[:, :, 0] = torch.tensor([0.0, 0.0, 1.0]) * torch.randn(batch_size, 1, 1, generator=g)
    local_rot = axis_angle_to_matrix(local_aa)
    root = torch.tensor([0.0, 0.0, 0.95]) + 0.5 * time[..., 0] * torch.randn(batch_size, 1, 3, generator=g)
    root[..., 2] = 0.95
    global_rot, joints = forward_kinematics(local_rot, rest[:, None], root)
    obj_rot_ref = axis_angle_to_matrix(torch.randn(batch_size, 3, generator=g))
    rot_rel = axis_angle_to_matrix(0.5 * time[..., 0] * torch.randn(batch_size, 1, 3, generator=g))
    com = joints[:, :, 21] + torch.tensor([0.0, -0.2, 0.0])  # in front of the right hand
    start = torch.randint(0, max(1, frames // 2), (batch_size, 1, 4), generator=g)
    span = torch.randint(1, max(2, frames // 2), (batch_size, 1, 4), generator=g)
    frame = torch.arange(frames)[None, :, None]
    contacts = ((frame >= start) & (frame < start + span)).float()  # one contact interval per channel
    raw = pack_features(com, rot_rel, joints, global_rot[:, :, :22], contacts)
    points = 0.15 * torch.randn(batch_size, 100, 3, generator=g)
    return {"raw": raw, "rest_offsets": rest.contiguous(), "obj_rot_ref": obj_rot_ref, "object_points": points}


def make_batch(
    batch_size: int = 3, frames: int = 12, *, lengths: list[int] | None = None, seed: int = 0
) -> tuple[dict[str, Tensor], Representation]:
    """An HOIBatch-like dict (the tensor keys the diffusion code reads) and its Representation."""
    pieces = make_raw(batch_size, frames, seed=seed)
    lengths_t = torch.tensor(lengths if lengths is not None else [frames] * batch_size)
    mask = torch.arange(frames)[None] < lengths_t[:, None]
    rep = Representation(MinMaxStats.from_features(pieces["raw"], mask))
    motion = rep.normalise(pieces["raw"]) * mask[..., None]
    given = torch.zeros(batch_size, frames, FEATURE_DIM, dtype=torch.bool)
    given[:, 0, :216] = True
    given[:, 8 % frames, 0:2] = True
    g = torch.Generator().manual_seed(seed + 1)
    batch = {
        "motion": motion,
        "waypoints": motion * given,
        "waypoint_mask": given,
        "mask": mask,
        "lengths": lengths_t,
        "bps": 0.3 * torch.randn(batch_size, BPS_POINTS, 3, generator=g),
        "bps_centre": torch.randn(batch_size, 3, generator=g),
        "text_embedding": torch.randn(batch_size, 512, generator=g),
        "rest_offsets": pieces["rest_offsets"],
        "object_points": pieces["object_points"],
        "obj_rot_ref": pieces["obj_rot_ref"],
    }
    return batch, rep


def condition_keys(batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {k: batch[k] for k in ("waypoints", "waypoint_mask", "bps", "bps_centre", "text_embedding", "mask")}


class TinyDenoiser(nn.Module):
    """A per-frame MLP that follows the denoiser contract and uses every condition.

    Input per frame: [x_t | waypoints | waypoint_mask | time features | frame position features | text code | bps code].
    Per frame, so that padded frames cannot change the valid frames' outputs.
    """

    def __init__(self, *, hidden: int = 128, frames: int = 16, bps_points: int = BPS_POINTS) -> None:
        super().__init__()
        self.time_features = 16
        self.position = nn.Parameter(0.1 * torch.randn(frames, 32))
        self.text = nn.Linear(512, 32)
        self.geometry = nn.Linear(bps_points * 3, 32)
        width = 3 * FEATURE_DIM + self.time_features + 32 * 3
        self.net = nn.Sequential(nn.Linear(width, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, FEATURE_DIM))

    def forward(self, x_t: Tensor, timesteps: Tensor, conditions: Mapping[str, Tensor]) -> Tensor:
        bsz, frames, _ = x_t.shape
        freqs = torch.exp(-math.log(1000.0) * torch.arange(self.time_features // 2) / (self.time_features // 2))
        angle = timesteps[:, None].float() * freqs[None]
        t_feat = torch.cat([angle.sin(), angle.cos()], dim=-1)
        per_seq = torch.cat([t_feat, self.text(conditions["text_embedding"]),
                             self.geometry(conditions["bps"].flatten(1))], dim=-1)
        inputs = torch.cat([
            x_t, conditions["waypoints"], conditions["waypoint_mask"].float(),
            per_seq[:, None].expand(bsz, frames, per_seq.shape[-1]),
            self.position[:frames][None].expand(bsz, frames, -1),
        ], dim=-1)
        return self.net(inputs)


class RecordingModel(nn.Module):
    """Wraps a model and records its inputs (x_t, timesteps, conditions) at every call."""

    def __init__(self, inner) -> None:
        super().__init__()
        self.inner = inner
        self.calls: list[tuple[Tensor, Tensor, dict[str, Tensor]]] = []

    def forward(self, x_t: Tensor, timesteps: Tensor, conditions: Mapping[str, Tensor]) -> Tensor:
        self.calls.append((x_t.clone(), timesteps.clone(), {k: v.clone() for k, v in conditions.items()}))
        return self.inner(x_t, timesteps, conditions)
