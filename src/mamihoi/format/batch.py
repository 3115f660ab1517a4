"""The two data types every stage shares: the training batch (:class:`HOIBatch`) and decoded motion
(:class:`HOIMotion`). Shapes use B = batch, T = frames, P = hand points per hand. Metres, radians, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Literal, TypedDict

try:
    from typing import NotRequired
except ImportError:  # Python 3.10; typing_extensions comes with torch
    from typing_extensions import NotRequired

import torch

__all__ = ["HOIBatch", "HOIMotion", "validate_batch", "batch_to", "BATCH_TENSOR_KEYS", "BATCH_LIST_KEYS",
           "RENAMED_BATCH_KEYS"]


class HOIBatch(TypedDict):
    """One collated batch of canonical windows (produced by ``HOIDataModule``)."""

    motion: torch.Tensor  # [B,T,220] float: normalised clean representation x0 (zeros on padded frames)
    waypoints: torch.Tensor  # [B,T,220] float: the waypoint condition (normalised values where given, 0 elsewhere)
    waypoint_mask: torch.Tensor  # [B,T,220] bool: True where `waypoints` is given
    mask: torch.Tensor  # [B,T] bool: True on valid (unpadded) frames
    lengths: torch.Tensor  # [B] long: number of valid frames
    bps: torch.Tensor  # [B,1024,3] float: nearest object surface point minus basis point, metres
    bps_centre: torch.Tensor  # [B,3] float: object COM at the window's reference frame, canonical frame
    text_embedding: torch.Tensor  # [B,512] float: frozen CLIP text feature
    rest_offsets: torch.Tensor  # [B,24,3] float: subject's joint offsets from parents, metres
    object_index: torch.Tensor  # [B] long: index into the datamodule's ObjectLibrary
    object_scale: torch.Tensor  # [B] float: per-sequence object scale s
    object_points: torch.Tensor  # [B,100,3] float: s * (v_rest - m), fixed surface sample, object's local frame
    obj_rot_ref: torch.Tensor  # [B,3,3] float: object rotation (rest -> canonical) at the reference frame
    ref_frame: NotRequired[torch.Tensor]  # [B] long: the reference frame of bps / obj_rot_ref (HOIDataModule sets it)
    canon_rot: torch.Tensor  # [B,3,3] float: world -> canonical rotation (canonical = canon_rot @ world + trans)
    canon_trans: torch.Tensor  # [B,3] float: world -> canonical translation
    window_start: torch.Tensor  # [B] long: first frame of the window in its sequence
    seq_name: list[str]  # [B] sequence names
    text: list[str]  # [B] sentences
    object_name: list[str]  # [B] object names


# Expected trailing shapes; "B", "T" are symbolic and must agree across keys. None = any size there.
_BATCH_SPEC: dict[str, tuple[tuple[str | int | None, ...], str]] = {
    "motion": (("B", "T", 220), "float"),
    "waypoints": (("B", "T", 220), "float"),
    "waypoint_mask": (("B", "T", 220), "bool"),
    "mask": (("B", "T"), "bool"),
    "lengths": (("B",), "int"),
    "bps": (("B", None, 3), "float"),
    "bps_centre": (("B", 3), "float"),
    "text_embedding": (("B", None), "float"),
    "rest_offsets": (("B", 24, 3), "float"),
    "object_index": (("B",), "int"),
    "object_scale": (("B",), "float"),
    "object_points": (("B", None, 3), "float"),
    "obj_rot_ref": (("B", 3, 3), "float"),
    "canon_rot": (("B", 3, 3), "float"),
    "canon_trans": (("B", 3), "float"),
    "window_start": (("B",), "int"),
}
BATCH_TENSOR_KEYS: tuple[str, ...] = tuple(_BATCH_SPEC)
BATCH_LIST_KEYS: tuple[str, ...] = ("seq_name", "text", "object_name")
#: batch keys of earlier releases -> today's; :func:`mamihoi.diffusion.conditions_from_batch` still reads the old
#: ones (with a DeprecationWarning) for this release
RENAMED_BATCH_KEYS: dict[str, str] = {"cond": "waypoints", "cond_mask": "waypoint_mask"}


def _fmt(shape: tuple) -> str:
    return "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"


def _check(
    name: str, value: object, spec: tuple, kind: str, sizes: dict[str, int], owner: str
) -> None:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{owner}.{name}: expected a torch.Tensor, got {type(value).__name__}")
    if value.dim() != len(spec):
        raise ValueError(f"{owner}.{name}: expected shape {_fmt(spec)}, got {list(value.shape)}")
    for axis, (want, got) in enumerate(zip(spec, value.shape)):
        if want is None:
            continue
        if isinstance(want, str):
            if want not in sizes:
                sizes[want] = got
            elif sizes[want] != got:
                resolved = tuple(sizes.get(s, s) if isinstance(s, str) else s for s in spec)
                raise ValueError(
                    f"{owner}.{name}: expected shape {_fmt(resolved)} ({want}={sizes[want]} from the other "
                    f"fields), got {list(value.shape)}"
                )
        elif want != got:
            raise ValueError(f"{owner}.{name}: expected shape {_fmt(spec)}, got {list(value.shape)}")
    ok = {
        "float": value.is_floating_point(),
        "bool": value.dtype == torch.bool,
        "int": not value.is_floating_point() and not value.is_complex() and value.dtype != torch.bool,
    }[kind]
    if not ok:
        raise TypeError(f"{owner}.{name}: expected a {kind} tensor, got dtype {value.dtype}")


def validate_batch(batch: HOIBatch) -> HOIBatch:
    """Check every key of :class:`HOIBatch` for presence, shape and dtype; returns the batch unchanged.

    Raises:
        KeyError: a key is missing. ValueError / TypeError: naming the key, expected and received shape/dtype.
    """
    missing = [k for k in (*BATCH_TENSOR_KEYS, *BATCH_LIST_KEYS) if k not in batch]
    if missing:
        renamed = [f"{old!r} is now {new!r}" for old, new in RENAMED_BATCH_KEYS.items() if old in batch]
        raise KeyError(f"HOIBatch: missing keys {missing}" + (f" ({', '.join(renamed)})" if renamed else ""))
    sizes: dict[str, int] = {}
    for key, (spec, kind) in _BATCH_SPEC.items():
        _check(key, batch[key], spec, kind, sizes, "HOIBatch")
    for key in BATCH_LIST_KEYS:
        value = batch[key]
        if not isinstance(value, (list, tuple)) or len(value) != sizes["B"]:
            got = f"{type(value).__name__} of length {len(value)}" if hasattr(value, "__len__") else type(value)
            raise ValueError(f"HOIBatch.{key}: expected a list of {sizes['B']} strings, got {got}")
    return batch


def batch_to(batch: HOIBatch, device: torch.device | str) -> HOIBatch:
    """A copy of ``batch`` with every tensor moved to ``device`` (lists are shared)."""
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}  # type: ignore


_MOTION_SPEC: dict[str, tuple[tuple[str | int | None, ...], str]] = {
    "joints": (("B", "T", 24, 3), "float"),
    "joint_rot": (("B", "T", 22, 3, 3), "float"),
    "object_com": (("B", "T", 3), "float"),
    "object_rot": (("B", "T", 3, 3), "float"),
    "contacts": (("B", "T", 4), "float"),
    "mask": (("B", "T"), "bool"),
    "object_index": (("B",), "int"),
    "object_scale": (("B",), "float"),
    "hand_points": (("B", "T", 2, None, 3), "float"),
}


@dataclass
class HOIMotion:
    """Decoded human-object motion, what metrics and export consume. Validated on construction.

    A point of the object in this motion's frame: ``p = object_com + object_rot @ (s * (v_rest - m))``;
    back to the rest frame: ``v_rest = object_rot^T (p - object_com) / s + m``.

    Attributes:
        joints: ``[B, T, 24, 3]`` joint positions, metres.
        joint_rot: ``[B, T, 22, 3, 3]`` global joint rotations.
        object_com: ``[B, T, 3]`` object centre (rest vertex mean mapped to the frame), metres.
        object_rot: ``[B, T, 3, 3]`` object rotation, rest -> frame.
        contacts: ``[B, T, 4]`` contact labels or probabilities (left hand, right hand, left foot, right foot).
        mask: ``[B, T]`` bool, True on valid frames.
        object_index: ``[B]`` integer index into the ``ObjectLibrary``.
        object_scale: ``[B]`` object scale s.
        hand_points: ``[B, T, 2, P, 3]`` (left, right) hand points, metres, or None.
        hand_points_source: ``"smplx"`` (SMPL-X hand vertices) or ``"proxy"`` (``mamihoi.body.proxies``);
            required when ``hand_points`` is given, None otherwise.
    """

    joints: torch.Tensor
    joint_rot: torch.Tensor
    object_com: torch.Tensor
    object_rot: torch.Tensor
    contacts: torch.Tensor
    mask: torch.Tensor
    object_index: torch.Tensor
    object_scale: torch.Tensor
    hand_points: torch.Tensor | None = None
    hand_points_source: Literal["smplx", "proxy"] | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, dtypes and the hand-point source. Raises ValueError/TypeError naming the field."""
        sizes: dict[str, int] = {}
        for name, (spec, kind) in _MOTION_SPEC.items():
            value = getattr(self, name)
            if name == "hand_points" and value is None:
                continue
            _check(name, value, spec, kind, sizes, "HOIMotion")
        if self.hand_points is None and self.hand_points_source is not None:
            raise ValueError(
                f"HOIMotion.hand_points_source: is {self.hand_points_source!r} but hand_points is None"
            )
        if self.hand_points is not None and self.hand_points_source not in ("smplx", "proxy"):
            raise ValueError(
                "HOIMotion.hand_points_source: expected 'smplx' or 'proxy' when hand_points is given, "
                f"got {self.hand_points_source!r}"
            )

    @property
    def batch_size(self) -> int:
        return self.joints.shape[0]

    @property
    def num_frames(self) -> int:
        return self.joints.shape[1]

    def to(self, device: torch.device | str) -> HOIMotion:
        """A copy with every tensor on ``device``."""
        return self._map(lambda t: t.to(device))

    def detach(self) -> HOIMotion:
        """A copy with every tensor detached from the autograd graph."""
        return self._map(lambda t: t.detach())

    def _map(self, fn) -> HOIMotion:
        changes = {
            f.name: fn(getattr(self, f.name))
            for f in fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return replace(self, **changes)
