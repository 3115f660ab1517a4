"""One split of windows as arrays (what the window cache holds) and the torch ``Dataset`` that serves batches.

:func:`build_split` turns validated records into :class:`SplitArrays`: world-frame per-frame features, the window
index with canonical transforms, per-sequence metadata, and each window's *reference frame* with the object's
pose and BPS there (object posed at that frame in the canonical frame, basis centred at its COM; one rest-frame
k-d tree per object, :class:`WindowGeometry`). The object-rotation channels are relative to the same frame.

Reference frame (``bps_frame``): ``"random"`` is the release's ``--use_random_frame_bps`` (lijiaman/chois_release
``manip/data/cano_traj_dataset.py``, ``CanoObjectTrajDataset.__getitem__``): a frame drawn uniformly among the
window's valid frames *each time the window is served* in training, so its BPS is computed then; evaluation
windows get one frame each, drawn once with the split's seed (the release draws it unseeded on every call).
``"first"`` always uses frame 0 (then the frame-0 rotation condition is the identity).
:class:`HOIWindowDataset` builds the batch table of ``docs/internals.md`` for any set of windows in one
vectorised pass (``__getitems__``, which torch's ``DataLoader`` calls with a whole batch of indices).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from mamihoi.format.batch import BATCH_LIST_KEYS, HOIBatch
from mamihoi.data.bps import BPS_TARGETS, SURFACE_SAMPLES, BPSTarget, RestFrameBPS, basis_points, bps_target_points
from mamihoi.data.objects import ObjectLibrary
from mamihoi.format.representation import Representation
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

__all__ = ["SplitArrays", "WindowGeometry", "build_split", "HOIWindowDataset", "collate_hoi", "BPS_FRAMES"]

logger = logging.getLogger(__name__)
BPSFrame = Literal["random", "first"]
BPS_FRAMES: tuple[str, ...] = ("random", "first")


@dataclass
class SplitArrays:
    """Windows of one split. S sequences, N windows, F frames in total.

    Attributes:
        frames: world-frame features (:class:`FrameStore`). windows: :class:`WindowIndex`.
        seq_names, texts, object_names: ``[S]`` lists.
        object_index, object_scale, rest_offsets: ``[S]`` long (ObjectLibrary order), ``[S]``, ``[S, 24, 3]``.
        ref_frame: ``[N]`` long, each window's reference frame (see the module docstring).
        obj_rot_ref: ``[N, 3, 3]`` object rotation rest -> canonical at the reference frame.
        bps: ``[N, n, 3]`` offsets at the reference frame, metres, or None when the frame is drawn per call
            (``bps_frame="random"`` training windows); bps_centre: ``[N, 3]`` canonical COM at the reference frame.
        random_frame: True when the reference frame is drawn anew each time a window is served.
    """

    frames: FrameStore
    windows: WindowIndex
    seq_names: list[str]
    texts: list[str]
    object_names: list[str]
    object_index: torch.Tensor
    object_scale: torch.Tensor
    rest_offsets: torch.Tensor
    ref_frame: torch.Tensor
    obj_rot_ref: torch.Tensor
    bps: torch.Tensor | None
    bps_centre: torch.Tensor
    random_frame: bool = False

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


class WindowGeometry:
    """The object's pose and BPS at chosen frames of windows: one rest-frame k-d tree per object, built on first use.

    Args:
        library: the objects (meshes, rest vertex means).
        basis: ``[n, 3]`` BPS basis relative to the centre (default :func:`mamihoi.data.bps.basis_points`).
        target: what the offsets point to, ``"vertices"`` or ``"surface"`` (:func:`~mamihoi.data.bps.bps_target_points`).
        surface_samples: area-uniform samples added to the vertices for ``target="surface"``.
        workers: threads of the k-d tree queries (-1: all cores).
    """

    def __init__(self, library: ObjectLibrary, *, basis: torch.Tensor | None = None, target: BPSTarget = "vertices",
                 surface_samples: int = SURFACE_SAMPLES, workers: int = -1) -> None:
        self.library = library
        self.basis = basis_points() if basis is None else basis
        self.target, self.surface_samples, self.workers = target, surface_samples, workers
        if target not in BPS_TARGETS:
            raise ValueError(f"bps_target must be one of {BPS_TARGETS}, got {target!r}")
        self._trees: dict[int, RestFrameBPS] = {}

    def _tree(self, obj: int) -> RestFrameBPS:
        if obj not in self._trees:
            points = bps_target_points(self.library.meshes[obj], self.target, surface_samples=self.surface_samples)
            self._trees[obj] = RestFrameBPS(points, workers=self.workers)
        return self._trees[obj]

    @staticmethod
    def pose(frames: FrameStore, windows: WindowIndex, rows: torch.Tensor,
             frame: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Object rotation rest -> canonical ``[n, 3, 3]`` and canonical COM ``[n, 3]`` at window frame ``frame [n]``."""
        index = frames.seq_offset[windows.seq_index[rows]] + windows.start[rows] + frame
        rot = rotations_to_canonical(frames.object_rot[index], windows.canon_rot[rows])
        com = to_canonical(frames.object_com[index], windows.canon_rot[rows], windows.canon_trans[rows])
        return rot, com

    def bps(self, object_index: torch.Tensor, scale: torch.Tensor, rot: torch.Tensor,
            centre: torch.Tensor) -> torch.Tensor:
        """BPS offsets ``[n, nb, 3]`` (metres) of objects ``object_index [n]`` with scales ``[n]``, posed by rotations
        ``rot [n, 3, 3]`` with their vertex mean at ``centre [n, 3]`` (the basis centre)."""
        out = torch.empty(len(object_index), self.basis.shape[0], 3)
        for obj in torch.unique(object_index).tolist():
            rows = torch.nonzero(object_index == obj).flatten()
            r, c, s = rot[rows].double(), centre[rows].double(), scale[rows].double()
            translation = c - s[:, None] * (r @ self.library.rest_means[obj].double())
            out[rows] = self._tree(obj).posed(self.basis, r, translation, c, s)
        return out


def build_split(
    records: Sequence, library: ObjectLibrary, config: WindowConfig, *, train: bool,
    basis: torch.Tensor | None = None, bps_workers: int = -1, bps_target: BPSTarget = "vertices",
    surface_samples: int = SURFACE_SAMPLES, bps_frame: BPSFrame = "random", seed: int = 0,
) -> SplitArrays:
    """Windows of ``records`` (train: every ``stride`` frames; test: the first window of each sequence).

    Args:
        records: validated :class:`~mamihoi.data.fullbody.SequenceRecord` s.
        library: the objects (rest vertex means, meshes for the BPS targets).
        config: window settings.
        train: training or test windowing.
        basis: ``[n, 3]`` BPS basis relative to the centre (default :func:`mamihoi.data.bps.basis_points`).
        bps_workers: threads of the k-d tree queries (-1: all cores).
        bps_target: ``"vertices"`` (the release) or ``"surface"`` (see :mod:`mamihoi.data.bps`).
        surface_samples: area-uniform samples of each object's surface (added to its vertices) for ``"surface"``.
        bps_frame: ``"random"`` or ``"first"`` reference frame (see the module docstring).
        seed: seed of the evaluation windows' reference frames (``bps_frame="random"``, ``train=False``).
    """
    if bps_frame not in BPS_FRAMES:
        raise ValueError(f"bps_frame must be one of {BPS_FRAMES}, got {bps_frame!r}")
    geometry = WindowGeometry(library, basis=basis, target=bps_target, surface_samples=surface_samples,
                              workers=bps_workers)
    means = {name: library.rest_means[i] for i, name in enumerate(library.names)}
    clock = time.perf_counter()
    frames = compute_frames(records, means)
    trans2joint = torch.from_numpy(np.stack([r.trans2joint for r in records])).double()
    windows = make_window_index(frames, config, train=train, trans2joint=trans2joint)
    random_frame = bps_frame == "random" and train
    if bps_frame == "random" and not train:
        draw = torch.randint(0, 2 ** 62, (len(windows),), generator=torch.Generator().manual_seed(seed))
        ref_frame = draw % windows.length
    else:
        ref_frame = torch.zeros(len(windows), dtype=torch.long)
    rows = torch.arange(len(windows))
    obj_rot_ref, centre = geometry.pose(frames, windows, rows, ref_frame)
    object_index = torch.tensor([library.index_of(r.object_name) for r in records], dtype=torch.long)
    scale = torch.tensor([r.obj_scale for r in records], dtype=torch.float32)
    frames_s, clock = time.perf_counter() - clock, time.perf_counter()
    bps = None if random_frame else geometry.bps(object_index[windows.seq_index], scale[windows.seq_index],
                                                 obj_rot_ref, centre)
    logger.info("%d windows of %d frames: forward kinematics and windows in %.1f s, BPS in %.1f s%s", len(windows),
                len(frames.joints), frames_s, time.perf_counter() - clock,
                " (drawn per batch: random reference frame)" if random_frame else "")
    return SplitArrays(
        frames=frames, windows=windows, seq_names=[r.seq_name for r in records], texts=[r.text for r in records],
        object_names=[r.object_name for r in records], object_index=object_index, object_scale=scale,
        rest_offsets=torch.from_numpy(np.stack([r.rest_offsets for r in records])).float(),
        ref_frame=ref_frame, obj_rot_ref=obj_rot_ref, bps=bps, bps_centre=centre, random_frame=random_frame,
    )


class HOIWindowDataset(Dataset):
    """Batches of canonical windows in the ``HOIBatch`` format.

    Args:
        split: the windows (:class:`SplitArrays`).
        representation: normalisation statistics (from the training windows).
        text_embedding: ``[S, D]`` one text feature per sequence of ``split``.
        library: objects (for ``object_points``).
        config: window settings (window length, waypoint frames).
        geometry: computes the BPS at drawn frames when ``split.random_frame`` (default: vertex targets, all cores).

    Indices are window numbers, or ``(window, draw)`` pairs when the reference frame is random: the frame is then
    ``draw % length`` (so a seeded sampler makes the draws reproducible, see ``EpochSampler`` in
    :mod:`mamihoi.data.datamodule`); a plain index draws it from torch's global generator.
    """

    def __init__(self, split: SplitArrays, representation: Representation, text_embedding: torch.Tensor,
                 library: ObjectLibrary, config: WindowConfig, geometry: WindowGeometry | None = None) -> None:
        if text_embedding.dim() != 2 or text_embedding.shape[0] != len(split.seq_names):
            raise ValueError(f"text_embedding: expected shape [{len(split.seq_names)}, D] (one row per sequence), "
                             f"got {list(text_embedding.shape)}")
        if split.bps is None and not split.random_frame:
            raise ValueError("HOIWindowDataset: split has no BPS and no random reference frame; rebuild it")
        self.split = split
        self.representation = representation
        self.text_embedding = text_embedding.float()
        self.library = library
        self.config = config
        self.geometry = geometry if geometry is not None else WindowGeometry(library)

    def __len__(self) -> int:
        return len(self.split)

    def _rows_and_frames(self, indices: Sequence) -> tuple[torch.Tensor, torch.Tensor]:
        items = list(indices)
        pairs = [isinstance(i, (tuple, list)) for i in items]
        if any(pairs) and not all(pairs):
            raise TypeError("HOIWindowDataset: indices must be all window numbers or all (window, draw) pairs")
        rows = torch.as_tensor([i[0] for i in items] if any(pairs) else items, dtype=torch.long).reshape(-1)
        if rows.numel() and (int(rows.min()) < 0 or int(rows.max()) >= len(self)):
            raise IndexError(f"window indices must lie in [0, {len(self) - 1}], got {rows.tolist()}")
        if not self.split.random_frame:
            return rows, self.split.ref_frame[rows]
        draws = (torch.as_tensor([i[1] for i in items], dtype=torch.long) if any(pairs)
                 else torch.randint(0, 2 ** 62, (len(rows),)))
        return rows, draws % self.split.windows.length[rows]

    def __getitems__(self, indices: Sequence) -> HOIBatch:
        """The batch of windows ``indices`` (already collated)."""
        rows, ref_frame = self._rows_and_frames(indices)
        s, win, W = self.split, self.split.windows, self.config.window
        out = gather_windows(s.frames, win, rows, window=W, ref_frame=ref_frame)
        mask = out["mask"]
        with torch.no_grad():
            motion = self.representation.normalise(out["features"]) * mask[..., None]
        lengths = win.length[rows]
        given = waypoint_mask(lengths, W, self.config.waypoint_frames)
        seq = win.seq_index[rows]
        obj, scale = s.object_index[seq], s.object_scale[seq]
        if s.random_frame:
            rot_ref, centre = out["obj_rot_ref"], out["object_com_ref"]
            bps = self.geometry.bps(obj, scale, rot_ref, centre)
        else:
            rot_ref, centre, bps = s.obj_rot_ref[rows], s.bps_centre[rows], s.bps[rows]
        seq_list = seq.tolist()
        return {
            "motion": motion, "waypoints": motion * given, "waypoint_mask": given, "mask": mask, "lengths": lengths,
            "bps": bps, "bps_centre": centre, "text_embedding": self.text_embedding[seq],
            "rest_offsets": s.rest_offsets[seq], "object_index": obj, "object_scale": scale,
            "object_points": self.library.object_points(obj, scale), "obj_rot_ref": rot_ref, "ref_frame": ref_frame,
            "canon_rot": win.canon_rot[rows], "canon_trans": win.canon_trans[rows], "window_start": win.start[rows],
            "seq_name": [s.seq_names[i] for i in seq_list], "text": [s.texts[i] for i in seq_list],
            "object_name": [s.object_names[i] for i in seq_list],
        }

    def __getitem__(self, index: int | tuple[int, int]) -> dict:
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
