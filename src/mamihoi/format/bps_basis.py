"""The fixed Basis Point Set (BPS) basis: ``n`` points uniform inside a ball, shared by the data pipeline (which
encodes objects against it, :mod:`mamihoi.data.bps`) and the dense GAPA tokens (which embed its coordinates).

The default, ``n = 1024`` points in a ball of radius 1 m drawn with seed :data:`BPS_SEED`, is ours; the release
draws its own once and ships it as ``bps.pt`` (:func:`load_basis` reads it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["BPS_SEED", "BPS_NUM_POINTS", "BPS_RADIUS", "basis_points", "load_basis"]

BPS_SEED = 20240
BPS_NUM_POINTS = 1024
BPS_RADIUS = 1.0


def basis_points(n: int = BPS_NUM_POINTS, radius: float = BPS_RADIUS, seed: int = BPS_SEED) -> torch.Tensor:
    """``[n, 3]`` float32 points uniform inside the ball of ``radius`` metres (deterministic for a seed)."""
    if n < 1 or radius <= 0:
        raise ValueError(f"basis_points: need n >= 1 and radius > 0, got n={n}, radius={radius}")
    g = torch.Generator().manual_seed(seed)
    direction = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    r = radius * torch.rand(n, 1, generator=g, dtype=torch.float64) ** (1.0 / 3.0)
    return (direction * r).float()


def load_basis(path: str | Path) -> torch.Tensor:
    """A BPS basis from a file: the release's ``bps.pt`` (lijiaman/chois_release, DON738110198/MaMi-HOI: a dict with
    ``'obj'`` of shape ``[1, n, 3]``, loaded by ``CanoObjectTrajDataset.prep_bps_data``), a tensor ``[n, 3]`` saved
    with ``torch.save``, or a ``.npy`` array ``[n, 3]``. Returns ``[n, 3]`` float32, metres."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"BPS basis file not found: {path} (the release ships it as bps.pt at its root)")
    if path.suffix == ".npy":
        data = torch.from_numpy(np.load(path))
    else:
        data = torch.load(path, map_location="cpu", weights_only=True)
        data = data["obj"] if isinstance(data, dict) and "obj" in data else data
    basis = torch.as_tensor(data).float()
    basis = basis[0] if basis.dim() == 3 and basis.shape[0] == 1 else basis
    if basis.dim() != 2 or basis.shape[1] != 3 or len(basis) == 0:
        raise ValueError(f"{path}: expected basis points [n, 3] (or the release's {{'obj': [1, n, 3]}}), "
                         f"got shape {list(basis.shape)}")
    return basis
