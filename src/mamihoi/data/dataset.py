"""One split of windows as arrays (what the window cache holds) and the torch ``Dataset`` that serves batches.

:func:`build_split` turns validated records into :class:`SplitArrays`: world-frame per-frame features, the window
index with canonical transforms, per-sequence metadata and the BPS of every window (object posed at window frame
0 in the canonical frame, basis centred at its COM; one rest-frame k-d tree per object).
:class:`HOIWindowDataset` builds the batch table of ``docs/internals.md`` for any set of windows in one
vectorised pass (``__getitems__``, which torch's ``DataLoader`` calls with a whole batch of indices).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch.utils.data import Dataset

from mamihoi.data.batch import BATCH_LIST_KEYS, HOIBatch
from mamihoi.data.bps import SURFACE_SAMPLES, RestFrameBPS, basis_points
from mamihoi.data.objects import ObjectLibrary
from mamihoi.data.representation import Representation
from mamihoi.data.windows import (
    FrameStore,
    WindowConfig,
    WindowIndex,
    compute_frames,
    gather_windows,
    make_window_index,
    rotations_to_canonical,
    to_canonical,
    waypoint_mask,
)

__all__ = ["SplitArrays", "build_split", "HOIWindowDataset", "collate_hoi"]

logger = logging.getLogger(__name__)


@dataclass
class SplitArrays:
    """Windows of one split. S sequences, N windows, F frames in total.

    Attributes:
        frames: world-frame features (:class:`FrameStore`). windows: :class:`WindowIndex`.
        seq_names, texts, object_names: ``[S]`` lists. object_index ``[S]`` long (ObjectLibrary order),
        object_scale ``[S]``, rest_offsets ``[S, 24, 3]``.
        obj_rot_ref: ``[N, 3, 3]`` object rotation rest -> canonical at window frame 0.
        bps: ``[N, n, 3]`` offsets, metres; bps_centre: ``[N, 3]`` canonical COM at window frame 0.
    """

    frames: FrameStore
    windows: WindowIndex
    seq_names: list[str]
    texts: list[str]
    object_names: list[str]
    object_index: torch.Tensor
    object_scale: torch.Tensor
    rest_offsets: torch.Tensor
    obj_rot_ref: torch.Tensor
    bps: torch.Tensor
    bps_centre: torch.Tensor

    def __len__(self) -> int:
        return len(self.windows)

    def to_payload(self) -> dict:
        """Plain nested dict of tensors / lists (loads with ``torch.load(weights_only=True)``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["frames"], out["windows"] = self.frames.to_dict(), self.windows.to_dict()
        return out

    @classmethod
    def from_payload(cls, payload: Mapping) -> SplitArrays:
        data = dict(payload)
        data["frames"], data["windows"] = FrameStore(**data["frames"]), WindowIndex(**data["windows"])
        return cls(**data)


def build_split(
    records: Sequence, library: ObjectLibrary, config: WindowConfig, *, train: bool,
    basis: torch.Tensor | None = None, bps_workers: int = -1, surface_samples: int = SURFACE_SAMPLES,
) -> SplitArrays:
    """Windows of ``records`` (train: every ``stride`` frames; test: the first window of each sequence).

    Args:
        records: validated :class:`~mamihoi.data.fullbody.SequenceRecord` s.
        library: the objects (rest vertex means, meshes for the BPS surface sample).
        config: window settings.
        train: training or test windowing.
        basis: ``[n, 3]`` BPS basis relative to the centre (default :func:`mamihoi.data.bps.basis_points`).
        bps_workers: threads of the k-d tree queries (-1: all cores).
        surface_samples: area-uniform samples of each object's surface (added to its vertices) for the BPS.
    """
    basis = basis_points() if basis is None else basis
    means = {name: library.rest_means[i] for i, name in enumerate(library.names)}
    clock = time.perf_counter()
    frames = compute_frames(records, means)
    windows = make_window_index(frames, config, train=train)
    first = frames.seq_offset[windows.seq_index] + windows.start
    obj_rot_ref = rotations_to_canonical(frames.object_rot[first], windows.canon_rot)
    com0 = to_canonical(frames.object_com[first], windows.canon_rot, windows.canon_trans)
    object_index = torch.tensor([library.index_of(r.object_name) for r in records], dtype=torch.long)
    scale = torch.tensor([r.obj_scale for r in records], dtype=torch.float32)
    window_object = object_index[windows.seq_index]
    window_scale = scale[windows.seq_index].double()
    bps = torch.empty(len(windows), basis.shape[0], 3)
    frames_s, clock = time.perf_counter() - clock, time.perf_counter()
    for obj in torch.unique(window_object).tolist():  # one k-d tree per object
        rows = torch.nonzero(window_object == obj).flatten()
        rot = obj_rot_ref[rows].double()
        centre = com0[rows].double()
        s = window_scale[rows]
        translation = centre - s[:, None] * (rot @ library.rest_means[obj].double())
        tree = RestFrameBPS(library.meshes[obj], workers=bps_workers, surface_samples=surface_samples)
        bps[rows] = tree.posed(basis, rot, translation, centre, s)
    logger.info("%d windows of %d frames: forward kinematics and windows in %.1f s, BPS in %.1f s", len(windows),
                len(frames.joints), frames_s, time.perf_counter() - clock)
    return SplitArrays(
        frames=frames, windows=windows, seq_names=[r.seq_name for r in records], texts=[r.text for r in records],
        object_names=[r.object_name for r in records], object_index=object_index, object_scale=scale,
        rest_offsets=torch.from_numpy(np.stack([r.rest_offsets for r in records])).float(),
        obj_rot_ref=obj_rot_ref, bps=bps, bps_centre=com0,
    )


class HOIWindowDataset(Dataset):
    """Batches of canonical windows in the ``HOIBatch`` format.

    Args:
        split: the windows (:class:`SplitArrays`).
        representation: normalisation statistics (from the training windows).
        text_embedding: ``[S, D]`` one text feature per sequence of ``split``.
        library: objects (for ``object_points``).
        config: window settings (window length, waypoint frames).
    """

    def __init__(self, split: SplitArrays, representation: Representation, text_embedding: torch.Tensor,
                 library: ObjectLibrary, config: WindowConfig) -> None:
        if text_embedding.dim() != 2 or text_embedding.shape[0] != len(split.seq_names):
            raise ValueError(f"text_embedding: expected shape [{len(split.seq_names)}, D] (one row per sequence), "
                             f"got {list(text_embedding.shape)}")
        self.split = split
        self.representation = representation
        self.text_embedding = text_embedding.float()
        self.library = library
        self.config = config

    def __len__(self) -> int:
        return len(self.split)

    def __getitems__(self, indices: Sequence[int]) -> HOIBatch:
        """The batch of windows ``indices`` (already collated)."""
        rows = torch.as_tensor(list(indices), dtype=torch.long)
        if rows.numel() and (int(rows.min()) < 0 or int(rows.max()) >= len(self)):
            raise IndexError(f"window indices must lie in [0, {len(self) - 1}], got {rows.tolist()}")
        s, win, W = self.split, self.split.windows, self.config.window
        out = gather_windows(s.frames, win, rows, window=W)
        mask = out["mask"]
        with torch.no_grad():
            motion = self.representation.normalize(out["features"]) * mask[..., None]
        lengths = win.length[rows]
        cond_mask = waypoint_mask(lengths, W, self.config.waypoint_frames)
        seq = win.seq_index[rows]
        obj, scale = s.object_index[seq], s.object_scale[seq]
        seq_list = seq.tolist()
        return {
            "motion": motion, "cond": motion * cond_mask, "cond_mask": cond_mask, "mask": mask, "lengths": lengths,
            "bps": s.bps[rows], "bps_centre": s.bps_centre[rows], "text_embedding": self.text_embedding[seq],
            "rest_offsets": s.rest_offsets[seq], "object_index": obj, "object_scale": scale,
            "object_points": self.library.object_points(obj, scale), "obj_rot_ref": s.obj_rot_ref[rows],
            "canon_rot": win.canon_rot[rows], "canon_trans": win.canon_trans[rows], "window_start": win.start[rows],
            "seq_name": [s.seq_names[i] for i in seq_list], "text": [s.texts[i] for i in seq_list],
            "object_name": [s.object_names[i] for i in seq_list],
        }

    def __getitem__(self, index: int) -> dict:
        """One window: the batch entries without the batch dimension (strings instead of lists)."""
        batch = self.__getitems__([index])
        return {k: v[0] for k, v in batch.items()}


def collate_hoi(samples: Mapping | Sequence[Mapping]) -> HOIBatch:
    """Collate items of :meth:`HOIWindowDataset.__getitem__` into a batch; a batch from ``__getitems__``
    (a mapping) is returned unchanged."""
    if isinstance(samples, Mapping):
        return samples  # type: ignore[return-value]
    if len(samples) == 0:
        raise ValueError("collate_hoi: no samples")
    keys = samples[0].keys()
    return {k: [s[k] for s in samples] if k in BATCH_LIST_KEYS else torch.stack([s[k] for s in samples])
            for k in keys}  # type: ignore[return-value]
