"""Generation past one window: the pipeline's requests as :func:`~mamihoi.diffusion.long_sequence.sample_long_sequence`
inputs, and its world-frame result as the ``predict_step``-like output :class:`~mamihoi.pipeline.HOIResult` reads.

A request of N > W frames becomes one long sequence: its frame-0 body and object, its waypoints (object centre x, y
at their frames) and its end (x, y, z at frame N - 1) on one world-frame path. Windows of W frames overlap by
``overlap`` frames (paper Table 4: 10 of 120); each is conditioned on the waypoints that fall inside it, so a long
path should have waypoints spread along it (a window without any only knows its start and the text).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mamihoi.data.bps import RestFrameBPS
from mamihoi.data.dataset import WindowGeometry
from mamihoi.data.objects import ObjectLibrary
from mamihoi.diffusion.long_sequence import LongSequence, LongSequenceInputs
from mamihoi.format.representation import FEATURE_DIM, HUMAN, OBJ_COM, OBJECT, pack_features
from mamihoi.pipeline.window import TYPICAL_TRANS2JOINT, WindowRequest

__all__ = ["DEFAULT_OVERLAP", "PosedBPS", "long_inputs", "long_output"]

DEFAULT_OVERLAP = 10  # frames shared by consecutive windows (the paper's 10 of 120)


class PosedBPS(WindowGeometry):
    """The geometry ``sample_long_sequence`` needs for the call's objects: :meth:`WindowGeometry.bps` with one
    k-d tree per object built from its cached BPS target points (``bps_points``, rest frame)."""

    def __init__(self, library: ObjectLibrary, bps_points: Sequence[np.ndarray], basis: Tensor) -> None:
        super().__init__(library, basis=basis, workers=1)
        self._trees = {i: RestFrameBPS(points, workers=1) for i, points in enumerate(bps_points)}


def _stack(values: Sequence[np.ndarray]) -> Tensor:
    return torch.from_numpy(np.stack([np.asarray(v, np.float64) for v in values])).float()


def long_inputs(requests: Sequence[WindowRequest], library: ObjectLibrary,
                text_embedding: Tensor) -> LongSequenceInputs:
    """The world-frame :class:`LongSequenceInputs` of B requests of one length N (``waypoints [B, N, 3]``: x, y
    at the waypoint frames, x, y, z at frame N - 1; ``text_embedding [B, D]``)."""
    lengths = {r.num_frames for r in requests}
    if len(lengths) != 1:
        raise ValueError(f"long_inputs: the requests have lengths {sorted(lengths)}; one call has one num_frames")
    B, N = len(requests), lengths.pop()
    path = torch.zeros(B, N, 3)
    given = torch.zeros(B, N, 3, dtype=torch.bool)
    for b, r in enumerate(requests):
        frames = torch.as_tensor(np.asarray(r.waypoint_frames, np.int64))
        path[b, frames, :2] = torch.as_tensor(np.asarray(r.waypoint_xy, np.float64)).float().reshape(-1, 2)
        given[b, frames, :2] = True
        path[b, N - 1], given[b, N - 1] = torch.as_tensor(r.end_com).float(), True
    index = torch.tensor([r.object_index for r in requests], dtype=torch.long)
    scale = torch.ones(B)
    return LongSequenceInputs(
        joints0=_stack([r.joints0 for r in requests]), joint_rot0=_stack([r.joint_rot0 for r in requests]),
        object_com0=_stack([r.object_com0 for r in requests]), object_rot0=_stack([r.object_rot0 for r in requests]),
        waypoints=path, waypoint_mask=given, text_embedding=text_embedding.float(),
        rest_offsets=_stack([r.rest_offsets for r in requests]),
        trans2joint=torch.tensor(TYPICAL_TRANS2JOINT).expand(B, 3).clone(), object_index=index, object_scale=scale,
        object_points=library.object_points(index, scale))


def long_output(sequence: LongSequence, inputs: LongSequenceInputs, requests: Sequence[WindowRequest],
                library: ObjectLibrary, names: Sequence[str], sampler: dict[str, Any],
                seeds: Sequence[int]) -> dict[str, Any]:
    """The ``predict_step``-like output of a long sequence: ``prediction`` (the world-frame motion on the CPU) and
    ``batch`` metadata whose canonical transform is the identity (the arrays are the motion itself), with the
    given path as the condition (frame 0 in full, the waypoints, the end)."""
    motion = sequence.motion.to("cpu")
    B, N = motion.joints.shape[:2]
    given = torch.zeros(B, N, FEATURE_DIM)
    given[:, 0] = pack_features(inputs.object_com0, torch.eye(3).expand(B, 3, 3), inputs.joints0,
                               inputs.joint_rot0, torch.zeros(B, 4))
    given[..., OBJ_COM] = torch.where(inputs.waypoint_mask, inputs.waypoints, given[..., OBJ_COM])
    given_mask = torch.zeros(B, N, FEATURE_DIM, dtype=torch.bool)
    given_mask[:, 0, OBJECT] = given_mask[:, 0, HUMAN] = True
    given_mask[..., OBJ_COM] |= inputs.waypoint_mask
    meta = {"waypoints": given * given_mask, "waypoint_mask": given_mask, "lengths": torch.full((B,), N, dtype=torch.long),
            "canon_rot": torch.eye(3).expand(B, 3, 3).clone(), "canon_trans": torch.zeros(B, 3),
            "window_start": torch.zeros(B, dtype=torch.long), "rest_offsets": inputs.rest_offsets,
            "object_index": inputs.object_index, "object_scale": inputs.object_scale, "seq_name": list(names),
            "text": [r.text for r in requests], "object_name": [library.names[r.object_index] for r in requests]}
    windows = {"window": int(sequence.window_samples[0].shape[1]), "starts": list(sequence.starts),
               "known": list(sequence.known)}
    return {"prediction": motion, "sample": None, "batch": meta, "sampler": {**sampler, "windows": windows},
            "seed": list(seeds)}
