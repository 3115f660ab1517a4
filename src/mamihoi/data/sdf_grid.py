"""Signed distance grids of rigid objects in their rest frame: query, computation, on-disk format.

Conventions (also those assumed for the real release's ``rest_object_sdf_256_npy_files``):

* ``values[i, j, k]`` is the signed distance (metres, **negative inside**) at ``(x_i, y_j, z_k)``, i.e. the array
  is indexed (x, y, z); ``x_i = bounds_min[0] + i * (bounds_max[0] - bounds_min[0]) / (G - 1)`` -- the first
  and last samples lie exactly on the bounds (``align_corners=True``).
* On disk: ``{name}.ply.npy`` (float32 ``[G, G, G]``) next to ``{name}.ply.json`` with ``centroid [3]``,
  ``extents [3]`` and ``grid_dim``. The grid is the cube centred on ``centroid`` with side ``max(extents)``:
  ``bounds = centroid -/+ max(extents) / 2`` on every axis. Files we write store the grid's own box as
  ``extents`` (equal sides), which this rule maps back to the same bounds; extra keys are ignored on reading.
* Outside the box a query returns the value at the nearest box point plus the distance to the box (an upper
  bound of the true distance that stays continuous and positive far away).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["SDFGrid", "compute_sdf_grid", "save_sdf_grid", "load_sdf_grid", "check_sdf_grid", "SDFLayoutError"]


class SDFLayoutError(ValueError):
    """An SDF file does not match its mesh (wrong axis order, bounds or sign convention)."""


@dataclass
class SDFGrid:
    """A cubic-voxel SDF sampled on a regular grid in the object's rest frame.

    Attributes:
        values: ``[G, G, G]`` float tensor indexed (x, y, z), metres, negative inside.
        bounds_min, bounds_max: ``[3]`` positions of the first and last samples, metres.
    """

    values: torch.Tensor
    bounds_min: torch.Tensor
    bounds_max: torch.Tensor

    def __post_init__(self) -> None:
        v = self.values
        if not isinstance(v, torch.Tensor) or v.dim() != 3 or v.shape[0] < 2 or len(set(v.shape)) != 1:
            raise ValueError(f"SDFGrid.values: expected shape [G,G,G] with G >= 2, got {list(np.shape(v))}")
        for name in ("bounds_min", "bounds_max"):
            b = getattr(self, name)
            if not isinstance(b, torch.Tensor) or b.shape != (3,):
                raise ValueError(f"SDFGrid.{name}: expected shape [3], got {list(np.shape(b))}")
        if not bool((self.bounds_max > self.bounds_min).all()):
            raise ValueError(f"SDFGrid: bounds_max {self.bounds_max.tolist()} must exceed bounds_min "
                             f"{self.bounds_min.tolist()} on every axis")

    @property
    def grid_dim(self) -> int:
        return self.values.shape[0]

    @property
    def voxel_size(self) -> torch.Tensor:
        """``[3]`` spacing between samples, metres."""
        return (self.bounds_max - self.bounds_min) / (self.grid_dim - 1)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> SDFGrid:
        return SDFGrid(*(t.to(device=device, dtype=dtype) for t in (self.values, self.bounds_min, self.bounds_max)))

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear signed distance at rest-frame points. ``[..., 3]`` metres -> ``[...]`` metres."""
        if points.shape[-1:] != (3,):
            raise ValueError(f"SDFGrid.query: points must have shape [..., 3], got {list(points.shape)}")
        lead = points.shape[:-1]
        p = points.reshape(-1, 3)
        values, lo, hi = (t.to(device=p.device, dtype=p.dtype) for t in (self.values, self.bounds_min,
                                                                          self.bounds_max))
        inside = torch.minimum(torch.maximum(p, lo), hi)
        normalised = (inside - lo) / (hi - lo) * 2.0 - 1.0
        # grid_sample's last coordinate indexes the last (W) axis: values is (x, y, z) = (D, H, W), so pass (z, y, x).
        grid = normalised.flip(-1).reshape(1, 1, 1, -1, 3)
        sampled = F.grid_sample(values[None, None], grid, mode="bilinear", padding_mode="border",
                                align_corners=True)
        outside_distance = (p - inside).norm(dim=-1)
        return (sampled.reshape(-1) + outside_distance).reshape(lead)


def grid_points(bounds_min: torch.Tensor, bounds_max: torch.Tensor, grid_dim: int) -> torch.Tensor:
    """Sample positions of a grid, ``[G, G, G, 3]`` indexed (x, y, z)."""
    axes = [torch.linspace(float(bounds_min[d]), float(bounds_max[d]), grid_dim, dtype=torch.float64)
            for d in range(3)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)


def compute_sdf_grid(mesh, grid_dim: int = 64, *, padding: float = 0.1, chunk_size: int = 20000) -> SDFGrid:
    """SDF grid of a trimesh mesh with ``trimesh.proximity.signed_distance`` (sign flipped: negative inside).

    The grid is a cube centred on the mesh's bounding-box centre, side ``max(extents) * (1 + 2 * padding)``.

    Args:
        mesh: a ``trimesh.Trimesh`` (watertight for a meaningful sign).
        grid_dim: samples per axis G.
        padding: margin on each side as a fraction of the largest bounding-box extent.
        chunk_size: points per ``signed_distance`` call (memory bound).
    """
    import trimesh

    if grid_dim < 2:
        raise ValueError(f"compute_sdf_grid: grid_dim must be >= 2, got {grid_dim}")
    if padding < 0:
        raise ValueError(f"compute_sdf_grid: padding must be >= 0, got {padding}")
    bmin, bmax = np.asarray(mesh.bounds[0], np.float64), np.asarray(mesh.bounds[1], np.float64)
    centre, side = (bmin + bmax) / 2.0, float((bmax - bmin).max()) * (1.0 + 2.0 * padding)
    lo, hi = torch.from_numpy(centre - side / 2.0), torch.from_numpy(centre + side / 2.0)
    points = grid_points(lo, hi, grid_dim).reshape(-1, 3).numpy()
    out = np.empty(len(points), dtype=np.float64)
    for start in range(0, len(points), chunk_size):
        out[start:start + chunk_size] = -trimesh.proximity.signed_distance(mesh, points[start:start + chunk_size])
    values = torch.from_numpy(out.reshape(grid_dim, grid_dim, grid_dim).astype(np.float32))
    return SDFGrid(values, lo.float(), hi.float())


def _paths(folder: str | os.PathLike, name: str) -> tuple[Path, Path]:
    folder = Path(folder)
    return folder / f"{name}.ply.npy", folder / f"{name}.ply.json"


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_sdf_grid(grid: SDFGrid, folder: str | os.PathLike, name: str, *, extra: dict | None = None) -> Path:
    """Write ``{folder}/{name}.ply.npy`` + ``.ply.json`` atomically (temp file + rename). Returns the npy path.

    ``extra`` adds keys to the json (e.g. a cache key). The grid must be a cube (equal sides).
    """
    side = grid.bounds_max - grid.bounds_min
    if not torch.allclose(side, side.max().expand(3), rtol=1e-5):
        raise ValueError(f"save_sdf_grid: the file format stores cubic grids only, got sides {side.tolist()}")
    npy_path, json_path = _paths(folder, name)
    meta = {
        "centroid": ((grid.bounds_min + grid.bounds_max) / 2).double().tolist(),
        "extents": side.double().tolist(),
        "grid_dim": grid.grid_dim,
        **(extra or {}),
    }
    _atomic_write(npy_path, lambda f: np.save(f, grid.values.cpu().numpy().astype(np.float32)))
    _atomic_write(json_path, lambda f: f.write(json.dumps(meta, indent=1).encode()))
    return npy_path


def read_sdf_metadata(folder: str | os.PathLike, name: str) -> dict:
    """The json beside an SDF file (``centroid``, ``extents``, ``grid_dim`` and any extra keys)."""
    _, json_path = _paths(folder, name)
    if not json_path.is_file():
        raise FileNotFoundError(f"SDF metadata not found: {json_path} (expected next to {name}.ply.npy)")
    meta = json.loads(json_path.read_text())
    for key in ("centroid", "extents", "grid_dim"):
        if key not in meta:
            raise KeyError(f"{json_path}: missing key {key!r} (found {sorted(meta)})")
    return meta


def load_sdf_grid(folder: str | os.PathLike, name: str, *, mesh=None, check: bool = True) -> SDFGrid:
    """Read an SDF written in the format above; with ``mesh`` and ``check``, verify it matches (see
    :func:`check_sdf_grid`) so that a grid with another axis order or sign is caught instead of used."""
    npy_path, json_path = _paths(folder, name)
    if not npy_path.is_file():
        raise FileNotFoundError(f"SDF grid not found: {npy_path}")
    meta = read_sdf_metadata(folder, name)
    g = int(meta["grid_dim"])
    values = np.load(npy_path)
    if values.size != g ** 3:
        raise ValueError(f"{npy_path}: {values.size} values, but grid_dim={g} in {json_path.name} needs {g ** 3}")
    centroid = torch.tensor(meta["centroid"], dtype=torch.float64).reshape(3)
    half = float(np.max(meta["extents"])) / 2.0
    grid = SDFGrid(torch.from_numpy(values.reshape(g, g, g).astype(np.float32)),
                   (centroid - half).float(), (centroid + half).float())
    if check and mesh is not None:
        check_sdf_grid(grid, mesh, source=str(npy_path))
    return grid


def check_sdf_grid(grid: SDFGrid, mesh, *, source: str = "SDF grid", num_probe: int = 256,
                   seed: int = 0) -> None:
    """Cheap consistency check of a grid against its mesh; raises :class:`SDFLayoutError` on mismatch.

    1. The mesh vertices must lie on the zero level set: median ``|sdf|`` below one voxel, 90th percentile
       below three.
    2. Signs must agree with trimesh at probe points far from the surface (``|d| >`` 2 voxels): at least 80 %
       of them, and there must be negative probes (a point well inside reads negative).
    """
    import trimesh

    voxel = float(grid.voxel_size.max())
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
    at_vertices = grid.query(verts).abs()
    median, p90 = float(at_vertices.median()), float(torch.quantile(at_vertices, 0.9))
    if median > voxel or p90 > 3 * voxel:
        raise SDFLayoutError(
            f"{source}: mesh vertices are not on the zero level set (median |sdf| {median:.4f} m, 90th "
            f"percentile {p90:.4f} m, voxel {voxel:.4f} m). The file's axis order, bounds or centring do not "
            "match the mesh (expected values indexed (x, y, z), bounds = centroid -/+ max(extents)/2)."
        )
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    probes = rng.uniform(lo, hi, size=(num_probe, 3))
    truth = -trimesh.proximity.signed_distance(mesh, probes)
    far = np.abs(truth) > 2 * voxel
    if not far.any() or not (truth[far] < 0).any():
        return  # too thin to probe its inside at this resolution; the vertex test above still applies
    got = grid.query(torch.from_numpy(probes[far]).float()).numpy()
    agree = float((np.sign(got) == np.sign(truth[far])).mean())
    if agree < 0.8:
        raise SDFLayoutError(
            f"{source}: signs agree with the mesh at only {agree:.0%} of probe points far from the surface. "
            "Expected negative inside, values indexed (x, y, z); the file is transposed, flipped or of "
            "another object."
        )
