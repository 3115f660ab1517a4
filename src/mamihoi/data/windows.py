"""Windows of sequences: world-frame per-frame features, window slicing, canonicalisation and masks.

The per-frame features of many sequences are computed once (forward kinematics over all frames at once) and
kept in world coordinates in a :class:`FrameStore`; a window is then just ``(sequence, start, length)`` plus its
world -> canonical transform (:class:`WindowIndex`), and :func:`gather_windows` builds the raw 220-d canonical
frames of any set of windows in one vectorised pass (a gather over frame indices, no loop over frames).

Canonical frame of a window (``canonical = canon_rot @ world + canon_trans``): :mod:`mamihoi.format.canonical`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal, Sequence

import numpy as np
import torch

from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d
from mamihoi.body.skeleton import NUM_JOINTS, NUM_ROT_JOINTS, PELVIS, forward_kinematics
from mamihoi.format.canonical import (
    canonical_transform,
    from_canonical,
    left_multiply,
    rotations_from_canonical,
    rotations_to_canonical,
    to_canonical,
)
from mamihoi.format.representation import (
    CONTACTS,
    FEATURE_DIM,
    HUMAN,
    JOINT_POS,
    JOINT_ROT6D,
    NUM_NORMALISED,
    OBJ_COM,
    OBJ_ROT,
    OBJECT,
    MinMaxStats,
)
from mamihoi.format.protocol import WAYPOINT_FRAMES, WINDOW_FRAMES, WINDOW_STRIDE_FRAMES

__all__ = [
    "WindowConfig", "FrameStore", "WindowIndex", "compute_frames", "window_starts", "make_window_index",
    "canonical_transform", "to_canonical", "from_canonical", "rotations_to_canonical", "rotations_from_canonical",
    "frame_indices", "gather_windows", "waypoint_mask", "padding_mask", "window_stats",
]

_OBJ_COM_XY = slice(OBJ_COM.start, OBJ_COM.start + 2)  # the waypoints give the object centre's x, y


@dataclass(frozen=True)
class WindowConfig:
    """How sequences are cut into windows.

    Attributes:
        window: frames per window (120 = 4 s at 30 fps).
        stride: frames between training window starts.
        min_length: fewest valid frames a (padded tail) training window may have.
        tail_windows: keep the padded windows that run past a sequence's end (starts every ``stride`` frames
            while at least ``min_length`` frames remain); False keeps only full windows (plus one padded window
            for a sequence shorter than ``window``).
        waypoint_frames: frames whose object COM x, y is given in the waypoint condition.
        full_test_windows: test windows only from sequences with at least ``window`` frames (the released
            evaluation drops shorter ones: chois_release ``CanoObjectTrajDataset.filter_out_short_sequences``);
            False also keeps shorter sequences (of at least ``min_length`` frames) as one padded window.
        heading: canonical heading rule, ``"root_x"`` (the release's) or ``"left_hip"`` (see the module docstring).
    """

    window: int = WINDOW_FRAMES
    stride: int = WINDOW_STRIDE_FRAMES
    min_length: int = 30
    tail_windows: bool = True
    waypoint_frames: tuple[int, ...] = WAYPOINT_FRAMES
    full_test_windows: bool = True
    heading: Literal["root_x", "left_hip"] = "root_x"

    def __post_init__(self) -> None:
        if self.window < 2 or self.stride < 1:
            raise ValueError(f"WindowConfig: need window >= 2 and stride >= 1, got {self.window}, {self.stride}")
        if not 1 <= self.min_length <= self.window:
            raise ValueError(f"WindowConfig: min_length must be in [1, window={self.window}], got {self.min_length}")
        bad = [f for f in self.waypoint_frames if not 0 < f < self.window]
        if bad:
            raise ValueError(f"WindowConfig: waypoint_frames {bad} are outside (0, window={self.window})")
        if self.heading not in ("root_x", "left_hip"):
            raise ValueError(f"WindowConfig: heading must be 'root_x' or 'left_hip', got {self.heading!r}")


@dataclass
class FrameStore:
    """World-frame features of S sequences concatenated along F frames (float32, metres).

    Attributes:
        joints: ``[F, 24, 3]`` global joint positions.
        joint_rot6d: ``[F, 22, 6]`` global joint rotations, 6D (first two rows).
        object_com: ``[F, 3]`` posed rest-vertex mean ``s R m + t``.
        object_rot: ``[F, 3, 3]`` object rotation, rest -> world.
        contacts: ``[F, 4]`` labels (left hand, right hand, left foot, right foot).
        seq_offset: ``[S]`` long, first frame of each sequence; seq_length: ``[S]`` long.
    """

    joints: torch.Tensor
    joint_rot6d: torch.Tensor
    object_com: torch.Tensor
    object_rot: torch.Tensor
    contacts: torch.Tensor
    seq_offset: torch.Tensor
    seq_length: torch.Tensor

    def to_dict(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class WindowIndex:
    """N windows: ``seq_index``, ``start``, ``length`` (valid frames), all ``[N]`` long, and the world ->
    canonical transforms ``canon_rot [N, 3, 3]``, ``canon_trans [N, 3]``."""

    seq_index: torch.Tensor
    start: torch.Tensor
    length: torch.Tensor
    canon_rot: torch.Tensor
    canon_trans: torch.Tensor

    def __len__(self) -> int:
        return int(self.seq_index.shape[0])

    def to_dict(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def compute_frames(
    records: Sequence, object_rest_mean: dict[str, torch.Tensor | np.ndarray], *, chunk: int = 65536
) -> FrameStore:
    """World-frame features of ``records`` (:class:`~mamihoi.data.fullbody.SequenceRecord`).

    FK runs once over all frames of all sequences (float32, chunks of ``chunk`` frames; rounding stays below
    1e-6 m); the root joint is ``trans - trans2joint``. ``object_rest_mean[name]`` is the rest vertex mean ``m``.
    """
    if len(records) == 0:
        raise ValueError("compute_frames: no records")
    missing = sorted({r.object_name for r in records} - set(object_rest_mean))
    if missing:
        raise KeyError(f"compute_frames: object_rest_mean has no entry for object(s) {missing}")
    lengths = np.array([r.num_frames for r in records], dtype=np.int64)
    seq_of_frame = torch.from_numpy(np.repeat(np.arange(len(records)), lengths))
    cat = lambda name: torch.from_numpy(np.concatenate([getattr(r, name) for r in records]))  # noqa: E731
    # joint-major memory ([22, F, 3] viewed as [F, 22, 3]): FK's per-joint slices are then contiguous (~30% faster)
    local_aa = torch.cat([cat("root_orient"), cat("pose_body")], dim=1).float().reshape(-1, NUM_ROT_JOINTS, 3)
    local_aa = local_aa.transpose(0, 1).contiguous()
    root = (cat("trans") - torch.from_numpy(np.stack([r.trans2joint for r in records]))[seq_of_frame]).float()
    rest = torch.from_numpy(np.stack([r.rest_offsets for r in records])).float().transpose(0, 1).contiguous()
    F = root.shape[0]
    joints = torch.empty(F, NUM_JOINTS, 3)
    rot6d = torch.empty(F, NUM_ROT_JOINTS, 6)
    for lo in range(0, F, chunk):
        sl = slice(lo, min(lo + chunk, F))
        local_rot = axis_angle_to_matrix(local_aa[:, sl]).transpose(0, 1)
        glob, pos = forward_kinematics(local_rot, rest[:, seq_of_frame[sl]].transpose(0, 1), root[sl])
        joints[sl] = pos
        rot6d[sl] = matrix_to_rot6d(glob[:, :NUM_ROT_JOINTS])
    means = torch.stack([torch.as_tensor(np.asarray(object_rest_mean[r.object_name]), dtype=torch.float64)
                         for r in records])
    scale = torch.tensor([r.obj_scale for r in records], dtype=torch.float64)
    obj_rot = cat("obj_rot")
    # s R m + t, with (s, m) per sequence: one bmm per sequence would loop, so use the per-frame gather
    com = scale[seq_of_frame, None] * torch.einsum("fij,fj->fi", obj_rot, means[seq_of_frame]) + cat("obj_trans")
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return FrameStore(
        joints=joints, joint_rot6d=rot6d, object_com=com.float(), object_rot=obj_rot.float(),
        contacts=cat("contacts").float(),
        seq_offset=torch.from_numpy(offsets), seq_length=torch.from_numpy(lengths),
    )


def window_starts(
    lengths: Sequence[int] | np.ndarray | torch.Tensor, config: WindowConfig, *, train: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows of sequences with ``lengths`` frames: ``(seq_index, start, valid_length)``, ``[N]`` int64 each.

    Training: starts ``0, stride, 2 stride, ...`` (see :class:`WindowConfig` for the tail rule). Test: the first
    window of each sequence with at least ``window`` frames (``full_test_windows``), or with at least
    ``min_length`` frames, padded when shorter than ``window``. Sequences shorter than ``min_length`` give no window.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    W, stride, min_len = config.window, config.stride, config.min_length
    if not train:
        keep = np.nonzero(lengths >= (W if config.full_test_windows else min_len))[0]
        return keep, np.zeros_like(keep), np.minimum(lengths[keep], W)
    last_start = np.where(lengths >= W, lengths - W, 0) if not config.tail_windows else lengths - min_len
    counts = np.where(lengths >= min_len, last_start // stride + 1, 0)
    seq_index = np.repeat(np.arange(len(lengths)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    start = (np.arange(len(seq_index)) - first) * stride
    return seq_index, start, np.minimum(lengths[seq_index] - start, W)


def frame_indices(store: FrameStore, seq_index: torch.Tensor, start: torch.Tensor, length: torch.Tensor,
                  window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Global frame indices ``[N, W]`` (padded frames repeat the last valid one) and the valid mask ``[N, W]``."""
    steps = torch.arange(window)
    valid = steps[None, :] < length[:, None]
    local = torch.minimum(steps[None, :], (length - 1)[:, None])
    return store.seq_offset[seq_index][:, None] + start[:, None] + local, valid


def make_window_index(store: FrameStore, config: WindowConfig, *, train: bool,
                      trans2joint: torch.Tensor | None = None) -> WindowIndex:
    """All windows of the sequences in ``store`` with their canonical transforms.

    ``trans2joint [S, 3]`` (one row per sequence) is needed by the ``"root_x"`` heading rule.
    """
    seq_index, start, length = (torch.from_numpy(a) for a in window_starts(store.seq_length, config, train=train))
    first_frame = store.seq_offset[seq_index] + start
    offsets = None if trans2joint is None else torch.as_tensor(trans2joint)[seq_index]
    rot, trans = canonical_transform(store.joints[first_frame], store.joint_rot6d[first_frame, PELVIS], offsets,
                                     heading=config.heading)
    return WindowIndex(seq_index=seq_index, start=start, length=length, canon_rot=rot, canon_trans=trans)


def gather_windows(store: FrameStore, index: WindowIndex, rows: torch.Tensor | None = None, *,
                   window: int, ref_frame: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Raw canonical 220-d frames of windows ``rows`` (default all) of ``index``.

    The object-rotation channels are ``R_t R_ref^T`` with ``R_ref`` the canonical object rotation at window frame
    ``ref_frame [n]`` (default 0; it must be a valid frame of each window).

    Returns a dict with ``features [n, W, 220]`` (zeros on padded frames), ``mask [n, W]``,
    ``obj_rot_ref [n, 3, 3]`` (object rotation rest -> canonical at the reference frame), ``object_com_ref [n, 3]``
    (canonical object COM at the reference frame) and ``object_com0 [n, 3]`` (at frame 0).
    """
    rows = torch.arange(len(index)) if rows is None else torch.as_tensor(rows, dtype=torch.long)
    n = rows.shape[0]
    ref_frame = torch.zeros(n, dtype=torch.long) if ref_frame is None else torch.as_tensor(ref_frame).long()
    if ref_frame.shape != (n,) or (n and bool(((ref_frame < 0) | (ref_frame >= index.length[rows])).any())):
        raise ValueError(f"gather_windows: ref_frame must be [{n}] valid frame numbers of the windows, got "
                         f"{ref_frame.tolist()} for lengths {index.length[rows].tolist()}")
    rot, trans = index.canon_rot[rows], index.canon_trans[rows]
    frames, valid = frame_indices(store, index.seq_index[rows], index.start[rows], index.length[rows], window)
    joints = to_canonical(store.joints[frames], rot, trans)
    com = to_canonical(store.object_com[frames], rot, trans)
    obj_rot = rotations_to_canonical(store.object_rot[frames], rot)
    arange = torch.arange(n)
    ref = obj_rot[arange, ref_frame]
    rel = torch.bmm(obj_rot.reshape(n, window * 3, 3), ref.transpose(1, 2)).reshape(n, window, 3, 3)
    six = store.joint_rot6d[frames].reshape(n, window, NUM_ROT_JOINTS, 2, 3)
    six = left_multiply(rot[:, :2, :2], six)  # rows 0, 1 of canon_rot @ G (canon_rot is a z rotation)
    features = com.new_empty(n, window, FEATURE_DIM)
    features[..., OBJ_COM] = com
    features[..., OBJ_ROT] = rel.flatten(-2)
    features[..., JOINT_POS] = joints.flatten(-2)
    features[..., JOINT_ROT6D] = six.flatten(-3)
    features[..., CONTACTS] = store.contacts[frames]
    features = features * valid[..., None]
    return {"features": features, "mask": valid, "obj_rot_ref": ref, "object_com_ref": com[arange, ref_frame],
            "object_com0": com[:, 0]}


def padding_mask(lengths: torch.Tensor, window: int) -> torch.Tensor:
    """``[N, W]`` bool, True on the first ``lengths[n]`` frames."""
    return torch.arange(window)[None, :] < lengths[:, None]


def waypoint_mask(lengths: torch.Tensor, window: int, waypoint_frames: Sequence[int] = WAYPOINT_FRAMES) -> torch.Tensor:
    """Where the waypoint condition is given: ``[N, W, 220]`` bool.

    Frame 0: all object and human channels (``OBJECT``, ``HUMAN``). Each waypoint frame before the last valid frame: object
    COM x, y. The last valid frame: object COM x, y, z. Contacts and everything else: never.
    """
    lengths = torch.as_tensor(lengths, dtype=torch.long)
    N = lengths.shape[0]
    mask = torch.zeros(N, window, FEATURE_DIM, dtype=torch.bool)
    mask[:, 0, OBJECT] = True
    mask[:, 0, HUMAN] = True
    for f in waypoint_frames:
        if not 0 < f < window:
            raise ValueError(f"waypoint_mask: waypoint frame {f} is outside (0, window={window})")
        mask[:, f, _OBJ_COM_XY] = (f < lengths - 1)[:, None]
    mask[torch.arange(N), lengths - 1, OBJ_COM] = True
    return mask


def window_stats(store: FrameStore, index: WindowIndex, *, window: int, chunk: int = 1024) -> MinMaxStats:
    """Min-max statistics of the COM and joint channels over the valid frames of all windows in ``index``.

    Padded frames repeat their window's last valid frame (same transform), so they never change a min or max.
    """
    if len(index) == 0:
        raise ValueError("window_stats: no windows")
    lo = torch.full((NUM_NORMALISED,), float("inf"))
    hi = torch.full((NUM_NORMALISED,), float("-inf"))
    for first in range(0, len(index), chunk):
        rows = torch.arange(first, min(first + chunk, len(index)))
        rot, trans = index.canon_rot[rows], index.canon_trans[rows]
        frames, _ = frame_indices(store, index.seq_index[rows], index.start[rows], index.length[rows], window)
        com = to_canonical(store.object_com[frames], rot, trans).reshape(-1, 3)
        joints = to_canonical(store.joints[frames], rot, trans).reshape(-1, NUM_JOINTS * 3)
        lo = torch.minimum(lo, torch.cat([com.amin(0), joints.amin(0)]))
        hi = torch.maximum(hi, torch.cat([com.amax(0), joints.amax(0)]))
    return MinMaxStats(min=lo, max=hi)
