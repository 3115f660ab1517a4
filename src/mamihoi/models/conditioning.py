"""Condition encoders of the denoiser: diffusion timestep, object geometry (global BPS code, dense tokens).

Shapes are batch-first; geometry is in metres in the canonical window frame (see ``docs/internals.md``).
The text condition needs no module of its own here: the model projects the frozen CLIP feature with one
``nn.Linear`` (see :class:`mamihoi.models.MaMiHOI`), and :mod:`mamihoi.data.text_encoder` produces it.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

# the keyword defaults below are the paper's sizes, declared once as the option groups' field defaults
from mamihoi.models.options import BackboneOptions, GAPAOptions

__all__ = [
    "BPSEncoder",
    "DenseGeometryEncoder",
    "TimestepEncoder",
    "sinusoidal_position_table",
    "timestep_sinusoid",
]


def _check_even(dim: int, what: str) -> None:
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 2 or dim % 2:
        raise ValueError(f"{what} must be an even int >= 2, got {dim!r}")


def timestep_sinusoid(timesteps: Tensor, dim: int, *, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding of diffusion timesteps.

    ``[sin(t w_0) .. sin(t w_{h-1}), cos(t w_0) .. cos(t w_{h-1})]`` with ``h = dim / 2`` and
    ``w_i = max_period ** (-i / (h - 1))`` (so the fastest frequency is 1 rad per step).

    Args:
        timesteps: [B] integer or float timesteps.
        dim: even embedding width.
    Returns:
        [B, dim] float32.
    """
    _check_even(dim, "dim")
    if timesteps.dim() != 1:
        raise ValueError(f"timesteps must have shape [B], got {tuple(timesteps.shape)}")
    half = dim // 2
    exponent = torch.arange(half, device=timesteps.device, dtype=torch.float32) / max(half - 1, 1)
    frequencies = torch.exp(-math.log(max_period) * exponent)
    angles = timesteps.to(torch.float32)[:, None] * frequencies[None, :]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def sinusoidal_position_table(length: int, dim: int, *, max_period: float = 10000.0) -> Tensor:
    """Fixed transformer position table (Vaswani et al.): ``P[p, 2i] = sin(p / max_period^(2i/dim))``,
    ``P[p, 2i+1] = cos(...)``.

    Returns:
        [length, dim] float32.
    """
    _check_even(dim, "dim")
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
        raise ValueError(f"length must be an int >= 1, got {length!r}")
    positions = torch.arange(length, dtype=torch.float64)[:, None]
    inverse = torch.exp(-math.log(max_period) * torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    table = torch.empty(length, dim, dtype=torch.float64)
    table[:, 0::2] = torch.sin(positions * inverse)
    table[:, 1::2] = torch.cos(positions * inverse)
    return table.to(torch.float32)


class TimestepEncoder(nn.Module):
    """Diffusion timestep -> token: sinusoid (``sinusoid_dim``) -> Linear -> GELU -> Linear (``out_dim``).

    Paper sizes 64 -> 256 -> 512 (148,224 parameters).

    Args:
        out_dim: output width (the transformer width).
        sinusoid_dim: width of the fixed sinusoidal code (even).
        hidden_dim: hidden width of the MLP.
    """

    def __init__(self, out_dim: int = BackboneOptions.dim, *, sinusoid_dim: int = BackboneOptions.time_sinusoid_dim,
                 hidden_dim: int = BackboneOptions.time_hidden_dim) -> None:
        super().__init__()
        _check_even(sinusoid_dim, "sinusoid_dim")
        self.sinusoid_dim = sinusoid_dim
        self.mlp = nn.Sequential(nn.Linear(sinusoid_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))

    def forward(self, timesteps: Tensor) -> Tensor:
        """[B] timesteps (long) -> [B, out_dim]."""
        return self.mlp(timestep_sinusoid(timesteps, self.sinusoid_dim).to(self.mlp[0].weight.dtype))


class BPSEncoder(nn.Module):
    """Global object code from the Basis Point Set: flatten [B, N, 3] -> N*3 -> hidden -> ReLU -> ``out_dim``.

    Paper sizes 1024 points, 3072 -> 512 -> 256 (1,704,704 parameters). One code per sequence; the model
    broadcasts it over frames.

    Args:
        num_points: number of basis points N.
        hidden_dim: hidden width.
        out_dim: code width.
    """

    def __init__(self, num_points: int = BackboneOptions.bps_points, *, hidden_dim: int = BackboneOptions.bps_hidden,
                 out_dim: int = BackboneOptions.bps_code_dim) -> None:
        super().__init__()
        self.num_points = num_points
        self.out_dim = out_dim
        self.mlp = nn.Sequential(nn.Linear(num_points * 3, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, out_dim))

    def forward(self, bps: Tensor) -> Tensor:
        """bps: [B, N, 3] nearest-surface offsets in metres -> [B, out_dim]."""
        if bps.dim() != 3 or bps.shape[1:] != (self.num_points, 3):
            raise ValueError(f"bps must have shape [B, {self.num_points}, 3], got {tuple(bps.shape)}")
        return self.mlp(bps.flatten(1))


class DenseGeometryEncoder(nn.Module):
    """One geometry token per basis point, for GAPA's dense mode.

    Token features of basis point j (9 numbers, metres, canonical window frame):
    ``[b_j + c, d_j, b_j]`` with ``b_j`` the basis point relative to the object centre, ``c`` the object
    centre (``bps_centre``), ``d_j`` the offset from the basis point to its nearest surface point. So the
    token knows where it is in the frame the motion lives in (``b_j + c``), where the surface is
    (``b_j + c + d_j``, a linear function of the features) and its place on the object (``b_j``); GAPA's
    ``phi_o`` learns the latent coordinates from these features. MLP: 9 -> hidden -> ReLU -> hidden -> ReLU ->
    ``out_dim``.

    Args:
        basis: [N, 3] basis points relative to the object centre, metres. Stored as a buffer, so a checkpoint
            carries the basis it was trained with and strict loading catches a different one.
        out_dim: token width (GAPA's ``geometry_dim``).
        hidden_dim: hidden width of the MLP.
    """

    feature_dim = 9

    def __init__(self, basis: Tensor, *, out_dim: int = GAPAOptions.geometry_dim,
                 hidden_dim: int = GAPAOptions.dense_hidden_dim) -> None:
        super().__init__()
        if not isinstance(basis, Tensor) or basis.dim() != 2 or basis.shape[1] != 3 or basis.shape[0] < 1:
            shape = tuple(basis.shape) if isinstance(basis, Tensor) else type(basis).__name__
            raise ValueError(f"basis must be a tensor of shape [N, 3] (basis points, metres), got {shape}")
        self.register_buffer("basis", basis.detach().to(torch.float32).clone())
        self.out_dim = out_dim
        self.mlp = nn.Sequential(
            nn.Linear(self.feature_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, out_dim),
        )

    @property
    def num_points(self) -> int:
        return self.basis.shape[0]

    def token_features(self, bps: Tensor, bps_centre: Tensor) -> Tensor:
        """bps [B, N, 3], bps_centre [B, 3] -> raw token features [B, N, 9] (see the class docstring)."""
        if bps.dim() != 3 or bps.shape[1:] != (self.num_points, 3):
            raise ValueError(f"bps must have shape [B, {self.num_points}, 3], got {tuple(bps.shape)}")
        if bps_centre.shape != (bps.shape[0], 3):
            raise ValueError(f"bps_centre must have shape [{bps.shape[0]}, 3], got {tuple(bps_centre.shape)}")
        basis = self.basis.to(bps.dtype).expand(bps.shape[0], -1, -1)
        absolute = basis + bps_centre[:, None, :]
        return torch.cat([absolute, bps, basis], dim=-1)

    def forward(self, bps: Tensor, bps_centre: Tensor) -> Tensor:
        """bps [B, N, 3], bps_centre [B, 3] -> tokens [B, N, out_dim]."""
        return self.mlp(self.token_features(bps, bps_centre))
