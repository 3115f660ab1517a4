"""The 220-number per-frame representation, its min-max normalisation and its decoding.

Layout of one frame (everything in the canonical window frame, metres):

======== ======= ====================================================================== ============
slice    size    content                                                                normalised
======== ======= ====================================================================== ============
0:3      3       object centre of mass (posed rest-vertex mean ``s R m + t``)           min-max
3:12     9       object rotation relative to window frame 0, ``R_t R_0^T`` row-major    no
12:84    72      24 global joint positions                                              min-max
84:216   132     22 global joint rotations, 6D (first two rows of each matrix)          no
216:220  4       contacts: left hand, right hand, left foot, right foot                 no
======== ======= ====================================================================== ============

Min-max normalisation maps each of the 75 position channels (COM 3 + joints 72) from ``[min, max]`` of the
training windows to ``[-1, 1]``: ``x_n = (x - centre) / half`` with ``centre = (max + min) / 2`` and
``half = max((max - min) / 2, eps)``; a degenerate (constant) channel thus maps to 0 instead of NaN.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

import torch
from torch import nn

from mamihoi.body.rotations import matrix_to_rot6d, rot6d_to_matrix

if TYPE_CHECKING:
    from mamihoi.format.batch import HOIBatch, HOIMotion

__all__ = [
    "OBJ_COM", "OBJ_ROT", "OBJECT", "JOINT_POS", "JOINT_ROT6D", "CONTACTS", "HUMAN", "FEATURE_DIM",
    "NUM_NORMALISED", "NORMALISED_CHANNELS", "MinMaxStats", "Representation", "pack_features",
    "unpack_features", "project_to_rotation",
]

OBJ_COM = slice(0, 3)
OBJ_ROT = slice(3, 12)
OBJECT = slice(0, 12)
JOINT_POS = slice(12, 84)
JOINT_ROT6D = slice(84, 216)
CONTACTS = slice(216, 220)
HUMAN = slice(12, 216)
FEATURE_DIM = 220
NUM_NORMALISED = 75
#: indices of the 75 min-max normalised channels (COM, then joint positions) in the 220-d frame
NORMALISED_CHANNELS: tuple[int, ...] = (*range(0, 3), *range(12, 84))


def _check_features(x: torch.Tensor, name: str = "x") -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 1 or x.shape[-1] != FEATURE_DIM:
        raise ValueError(f"{name}: expected shape [..., {FEATURE_DIM}], got {list(x.shape)}")


def pack_features(
    object_com: torch.Tensor, object_rot_rel: torch.Tensor, joints: torch.Tensor, joint_rot: torch.Tensor,
    contacts: torch.Tensor,
) -> torch.Tensor:
    """Assemble raw (unnormalised) frames.

    Args:
        object_com: ``[..., 3]``; object_rot_rel: ``[..., 3, 3]``; joints: ``[..., 24, 3]``;
        joint_rot: ``[..., 22, 3, 3]`` global rotations; contacts: ``[..., 4]``.

    Returns:
        ``[..., 220]``.
    """
    lead = object_com.shape[:-1]
    expected = {"object_rot_rel": (3, 3), "joints": (24, 3), "joint_rot": (22, 3, 3), "contacts": (4,)}
    for name, value in zip(expected, (object_rot_rel, joints, joint_rot, contacts)):
        want = (*lead, *expected[name])
        if tuple(value.shape) != want:
            raise ValueError(f"pack_features: {name} has shape {list(value.shape)}, expected {list(want)}")
    return torch.cat([
        object_com, object_rot_rel.reshape(*lead, 9), joints.reshape(*lead, 72),
        matrix_to_rot6d(joint_rot).reshape(*lead, 132), contacts.to(object_com.dtype),
    ], dim=-1)


def unpack_features(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Split raw frames ``[..., 220]`` into ``object_com [...,3]``, ``object_rot_rel [...,3,3]`` (as stored),
    ``joints [...,24,3]``, ``joint_rot6d [...,22,6]`` and ``contacts [...,4]`` (views)."""
    _check_features(x)
    lead = x.shape[:-1]
    return {
        "object_com": x[..., OBJ_COM],
        "object_rot_rel": x[..., OBJ_ROT].reshape(*lead, 3, 3),
        "joints": x[..., JOINT_POS].reshape(*lead, 24, 3),
        "joint_rot6d": x[..., JOINT_ROT6D].reshape(*lead, 22, 6),
        "contacts": x[..., CONTACTS],
    }


def project_to_rotation(matrix: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (Frobenius) of ``[..., 3, 3]`` matrices via SVD, determinant +1 (computed in >= fp32)."""
    dtype = matrix.dtype
    matrix = matrix.to(torch.promote_types(dtype, torch.float32))
    u, _, vh = torch.linalg.svd(matrix)
    det = torch.linalg.det(u @ vh)
    fix = torch.ones_like(matrix[..., 0, :])
    fix[..., 2] = torch.sign(det) + (det == 0).to(det.dtype)
    return ((u * fix[..., None, :]) @ vh).to(dtype)


@dataclass
class MinMaxStats:
    """Per-channel minimum and maximum of the 75 normalised channels (COM 3 + joints 72), metres."""

    min: torch.Tensor  # [75]
    max: torch.Tensor  # [75]

    def __post_init__(self) -> None:
        for name in ("min", "max"):
            value = getattr(self, name)
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != (NUM_NORMALISED,):
                got = list(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
                raise ValueError(f"MinMaxStats.{name}: expected a tensor of shape [{NUM_NORMALISED}], got {got}")
            if not torch.isfinite(value).all():
                raise ValueError(f"MinMaxStats.{name}: contains NaN/inf")
        if (self.max < self.min).any():
            bad = torch.nonzero(self.max < self.min).flatten().tolist()
            raise ValueError(f"MinMaxStats: max < min on channel(s) {bad[:10]}")

    @classmethod
    def identity(cls) -> MinMaxStats:
        """min = -1, max = 1: normalisation is the identity."""
        return cls(min=-torch.ones(NUM_NORMALISED), max=torch.ones(NUM_NORMALISED))

    @classmethod
    def from_features(cls, x: torch.Tensor, mask: torch.Tensor | None = None) -> MinMaxStats:
        """Statistics of raw frames ``x [..., 220]`` over the frames where ``mask [...]`` is True."""
        _check_features(x)
        values = x[..., list(NORMALISED_CHANNELS)].reshape(-1, NUM_NORMALISED)
        if mask is not None:
            values = values[mask.reshape(-1).to(torch.bool)]
        if values.shape[0] == 0:
            raise ValueError("MinMaxStats.from_features: no valid frames to compute statistics from")
        return cls(min=values.amin(0).float(), max=values.amax(0).float())

    def merge(self, other: MinMaxStats) -> MinMaxStats:
        return MinMaxStats(min=torch.minimum(self.min, other.min), max=torch.maximum(self.max, other.max))

    def to_dict(self) -> dict[str, list[float]]:
        return {"min": self.min.tolist(), "max": self.max.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MinMaxStats:
        return cls(min=torch.as_tensor(data["min"], dtype=torch.float32),
                   max=torch.as_tensor(data["max"], dtype=torch.float32))


class Representation(nn.Module):
    """Owns the 220-d layout, the normalisation statistics (as buffers, so checkpoints carry them) and decoding.

    Args:
        stats: min-max statistics of the training windows; None gives the identity normalisation (to be
            replaced by ``set_stats`` or by loading a state dict).
        eps: smallest half-range used for a channel, metres (degenerate channels map to 0).
    """

    stat_min: torch.Tensor
    stat_max: torch.Tensor

    def __init__(self, stats: MinMaxStats | None = None, *, eps: float = 1e-6) -> None:
        super().__init__()
        stats = stats or MinMaxStats.identity()
        self.eps = float(eps)
        self.register_buffer("stat_min", stats.min.detach().clone().float())
        self.register_buffer("stat_max", stats.max.detach().clone().float())
        self.register_buffer("channels", torch.tensor(NORMALISED_CHANNELS, dtype=torch.long), persistent=False)

    @property
    def stats(self) -> MinMaxStats:
        return MinMaxStats(min=self.stat_min.detach().cpu(), max=self.stat_max.detach().cpu())

    def set_stats(self, stats: MinMaxStats) -> None:
        self.stat_min.copy_(stats.min)
        self.stat_max.copy_(stats.max)

    def _shift_scale(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[220]`` shift (centre; 0 on other channels) and scale (half range; 1 on other channels)."""
        shift = torch.zeros(FEATURE_DIM, dtype=x.dtype, device=x.device)
        scale = torch.ones(FEATURE_DIM, dtype=x.dtype, device=x.device)
        shift[self.channels] = ((self.stat_max + self.stat_min) / 2).to(x.dtype)
        scale[self.channels] = ((self.stat_max - self.stat_min) / 2).clamp_min(self.eps).to(x.dtype)
        return shift, scale

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        """Raw ``[..., 220]`` -> normalised (COM and joint channels to [-1, 1]; other channels unchanged)."""
        _check_features(x)
        shift, scale = self._shift_scale(x)
        return (x - shift) / scale

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalise`."""
        _check_features(x)
        shift, scale = self._shift_scale(x)
        return x * scale + shift

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """The earlier (US) name of :meth:`normalise`, kept for this release (``DeprecationWarning``)."""
        warnings.warn("Representation.normalize() is deprecated, use normalise()", DeprecationWarning, stacklevel=2)
        return self.normalise(x)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """The earlier (US) name of :meth:`denormalise`, kept for this release (``DeprecationWarning``)."""
        warnings.warn("Representation.denormalize() is deprecated, use denormalise()", DeprecationWarning,
                      stacklevel=2)
        return self.denormalise(x)

    # slicing helpers on (raw or normalised) frames
    @staticmethod
    def object_com(x: torch.Tensor) -> torch.Tensor:
        return x[..., OBJ_COM]

    @staticmethod
    def object_rot_rel(x: torch.Tensor) -> torch.Tensor:
        return x[..., OBJ_ROT].reshape(*x.shape[:-1], 3, 3)

    @staticmethod
    def joints(x: torch.Tensor) -> torch.Tensor:
        return x[..., JOINT_POS].reshape(*x.shape[:-1], 24, 3)

    @staticmethod
    def joint_rot6d(x: torch.Tensor) -> torch.Tensor:
        return x[..., JOINT_ROT6D].reshape(*x.shape[:-1], 22, 6)

    @staticmethod
    def contacts(x: torch.Tensor) -> torch.Tensor:
        return x[..., CONTACTS]

    def decode(
        self, x_normalised: torch.Tensor, batch: HOIBatch | Mapping[str, Any], *, project_object_rot: bool = True,
    ) -> HOIMotion:
        """Normalised frames ``[B, T, 220]`` -> :class:`HOIMotion` in the canonical window frame.

        Joints come from the joint-position channels, joint rotations via ``rot6d_to_matrix``, and
        ``object_rot = R_rel @ batch["obj_rot_ref"]``. With ``project_object_rot`` the predicted 3x3 ``R_rel``
        is first projected to the nearest rotation (exact rotations are unchanged up to rounding). Contacts
        are the raw channel values. ``mask``, ``object_index`` and ``object_scale`` come from ``batch``.
        """
        from mamihoi.format.batch import HOIMotion

        _check_features(x_normalised, "x_normalised")
        if x_normalised.dim() != 3:
            raise ValueError(f"x_normalised: expected shape [B, T, {FEATURE_DIM}], got {list(x_normalised.shape)}")
        B, T = x_normalised.shape[:2]
        ref = batch["obj_rot_ref"]
        if tuple(ref.shape) != (B, 3, 3):
            raise ValueError(f"batch['obj_rot_ref']: expected shape [{B}, 3, 3], got {list(ref.shape)}")
        x = self.denormalise(x_normalised)
        rel = self.object_rot_rel(x)
        if project_object_rot:
            rel = project_to_rotation(rel)
        mask = batch["mask"]
        if tuple(mask.shape) != (B, T):
            raise ValueError(f"batch['mask']: expected shape [{B}, {T}], got {list(mask.shape)}")
        return HOIMotion(
            joints=self.joints(x),
            joint_rot=rot6d_to_matrix(self.joint_rot6d(x)),
            object_com=self.object_com(x),
            object_rot=rel @ ref[:, None].to(x.dtype),
            contacts=self.contacts(x),
            mask=mask.to(torch.bool),
            object_index=batch["object_index"],
            object_scale=batch["object_scale"],
        )

    def extra_repr(self) -> str:
        return f"feature_dim={FEATURE_DIM}, normalised_channels={NUM_NORMALISED}, eps={self.eps:g}"
