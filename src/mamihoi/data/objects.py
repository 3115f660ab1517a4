"""Object meshes, their SDF grids and fixed surface samples: :class:`ObjectLibrary`.

Meshes are read from ``{root}/captured_objects/{name}_cleaned_simplified.obj`` with trimesh's default processing
(duplicate vertices merged), as the release loads them (lijiaman/chois_release ``manip/data/cano_traj_dataset.py``,
``apply_transformation_to_obj_geometry``: ``trimesh.load_mesh(path)``); the vertex mean, the BPS targets and the
metrics all use those vertices. ``process=False`` keeps the file's vertices as they are.
SDF grids come from ``{root}/rest_object_sdf_256_npy_files`` when shipped (read in their own frame and unit, then
checked against the mesh), otherwise they are computed (:func:`mamihoi.data.sdf_grid.compute_sdf_grid`, libigl)
and cached, keyed by the mesh content, the grid settings, the backend and its version
(:func:`mamihoi.data.sdf_grid.sdf_backend`) and the source of :mod:`mamihoi.data.sdf_grid`
(:func:`mamihoi.data.cache.code_fingerprint`), whose docstring gives the grid conventions.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from mamihoi.data.cache import code_fingerprint
from mamihoi.data.sdf_grid import (
    MESH_FRAME,
    SDF_GRID_DIM,
    SDF_PADDING,
    ReferencePose,
    SDFGrid,
    SDFLayoutError,
    check_sdf_grid,
    compute_sdf_grid,
    load_sdf_grid,
    read_sdf_metadata,
    save_sdf_grid,
    sdf_backend,
)

__all__ = [
    "ObjectLibrary", "SDFGrid", "SDFLayoutError", "compute_sdf_grid", "save_sdf_grid", "load_sdf_grid",
    "check_sdf_grid", "load_object_mesh", "mesh_path", "MESH_FOLDER", "SHIPPED_SDF_FOLDER", "mesh_hash",
    "SDF_GRID_DIM",
]

MESH_FOLDER = "captured_objects"
SHIPPED_SDF_FOLDER = "rest_object_sdf_256_npy_files"
#: the code that computes and writes a cached SDF grid (its source fingerprint is part of the cache key)
_SDF_BUILDERS = ("mamihoi.data.sdf_grid",)


def mesh_path(root: str | os.PathLike, name: str) -> Path:
    """``{root}/captured_objects/{name}_cleaned_simplified.obj``."""
    return Path(root) / MESH_FOLDER / f"{name}_cleaned_simplified.obj"


def load_object_mesh(root: str | os.PathLike, name: str, *, process: bool = True):
    """Load an object's rest mesh as a ``trimesh.Trimesh``: with trimesh's default processing (duplicate vertices
    merged, as the release), or with ``process=False`` the file's vertices as they are."""
    import trimesh

    path = mesh_path(root, name)
    if not path.is_file():
        raise FileNotFoundError(f"object mesh for {name!r} not found: expected {path}")
    mesh = trimesh.load_mesh(path, process=process)
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"{path}: expected a single mesh, got a {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError(f"{path}: mesh has no faces")
    return mesh


def mesh_hash(mesh) -> str:
    """SHA-256 of the mesh's vertices and faces (float64 / int64 bytes)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mamihoi" / "sdf"


def sdf_cache_key(mesh, *, grid_dim: int, padding: float) -> str:
    """16 hex digits keying a cached grid: the mesh's content, the settings, :func:`sdf_backend` (a new libigl
    rebuilds) and the code of :data:`_SDF_BUILDERS` (:func:`mamihoi.data.cache.code_fingerprint`)."""
    code = code_fingerprint(_SDF_BUILDERS)
    text = f"{code}|{sdf_backend()}|{mesh_hash(mesh)}|{grid_dim}|{padding!r}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cached_sdf_grid(mesh, name: str, cache_dir: str | os.PathLike, *, grid_dim: int, padding: float) -> SDFGrid:
    """Load the cached grid of ``mesh`` for these settings (:func:`sdf_cache_key`), or compute and cache it
    (atomic write)."""
    key = sdf_cache_key(mesh, grid_dim=grid_dim, padding=padding)
    file_name = f"{name}_{key}"
    npy = Path(cache_dir) / f"{file_name}.ply.npy"
    if npy.is_file():
        try:
            if read_sdf_metadata(cache_dir, file_name).get("cache_key") == key:
                return load_sdf_grid(cache_dir, file_name, mesh=None, check=False)
        except (OSError, ValueError, KeyError):
            pass  # unreadable or stale entry: rebuild it below
    grid = compute_sdf_grid(mesh, grid_dim, padding=padding)
    save_sdf_grid(grid, cache_dir, file_name, extra={"cache_key": key, "object": name, "padding": padding,
                                                     "backend": sdf_backend()})
    return grid


class ObjectLibrary:
    """Rest meshes, rest vertex means, SDF grids and fixed surface samples of a set of objects.

    Index ``i`` refers to ``names[i]`` everywhere (batches carry ``object_index``).

    Attributes:
        names: object names.
        vertices: list of ``[V_i, 3]`` float32 rest vertices, metres. ``faces``: list of ``[F_i, 3]`` long.
        rest_means: ``[N, 3]`` rest vertex means m (the object "COM" of the representation).
        sdf_grids: list of :class:`SDFGrid` (queried in the mesh frame).
        reference_rotations: ``[N, 3, 3]`` rotation of each object's release rest frame
            (:class:`~mamihoi.data.sdf_grid.ReferencePose`; identity where none was given).
        surface_points: ``[N, num_surface_points, 3]`` fixed rest-frame surface sample (seeded).
    """

    def __init__(
        self,
        names: Sequence[str],
        meshes: Sequence,
        sdf_grids: Sequence[SDFGrid],
        *,
        num_surface_points: int = 100,
        surface_seed: int = 0,
        reference_rotations: torch.Tensor | None = None,
    ) -> None:
        import trimesh

        if not (len(names) == len(meshes) == len(sdf_grids)):
            raise ValueError(f"ObjectLibrary: got {len(names)} names, {len(meshes)} meshes and "
                             f"{len(sdf_grids)} SDF grids; they must match")
        if len(set(names)) != len(names):
            raise ValueError(f"ObjectLibrary: duplicate object names in {list(names)}")
        self.names: list[str] = list(names)
        self.meshes = list(meshes)
        self.vertices = [torch.as_tensor(np.asarray(m.vertices), dtype=torch.float32) for m in meshes]
        self.faces = [torch.as_tensor(np.asarray(m.faces), dtype=torch.long) for m in meshes]
        self.rest_means = torch.stack([v.mean(0) for v in self.vertices]) if meshes else torch.zeros(0, 3)
        self.sdf_grids = list(sdf_grids)
        if reference_rotations is None:
            reference_rotations = torch.eye(3).expand(len(meshes), 3, 3).clone()
        if reference_rotations.shape != (len(meshes), 3, 3):
            raise ValueError(f"ObjectLibrary: reference_rotations must be [{len(meshes)}, 3, 3], got "
                             f"{list(reference_rotations.shape)}")
        self.reference_rotations = reference_rotations.float()
        samples = [trimesh.sample.sample_surface(m, num_surface_points, seed=surface_seed + i)[0]
                   for i, m in enumerate(meshes)]
        self.surface_points = torch.as_tensor(np.asarray(samples, dtype=np.float32)).reshape(
            len(meshes), num_surface_points, 3)
        counts = torch.tensor([len(v) for v in self.vertices], dtype=torch.long)
        v_max = int(counts.max()) if len(counts) else 0
        self._padded = torch.zeros(len(meshes), v_max, 3)
        self._padded_mask = torch.arange(v_max)[None, :] < counts[:, None]
        for i, v in enumerate(self.vertices):
            self._padded[i, : len(v)] = v
        self._counts = counts

    @classmethod
    def from_root(
        cls,
        root: str | os.PathLike,
        names: Sequence[str],
        *,
        sdf_grid_dim: int = SDF_GRID_DIM,
        sdf_padding: float = SDF_PADDING,
        cache_dir: str | os.PathLike | None = None,
        use_shipped_sdf: bool = True,
        check_shipped_sdf: bool = True,
        reference_poses: Mapping[str, ReferencePose] | None = None,
        process_meshes: bool = True,
        num_surface_points: int = 100,
        surface_seed: int = 0,
    ) -> ObjectLibrary:
        """Load the meshes under ``root`` and their SDF grids.

        Args:
            root: dataset folder holding ``captured_objects/`` (and optionally ``rest_object_sdf_256_npy_files/``).
            names: object names, in index order.
            sdf_grid_dim: samples per axis of grids computed here (shipped grids keep their own size).
            sdf_padding: margin of computed grids, a fraction of the largest extent on each side.
            cache_dir: where computed grids are cached; default ``$XDG_CACHE_HOME/mamihoi/sdf``.
            use_shipped_sdf: use ``rest_object_sdf_256_npy_files/{name}.ply.npy`` when it exists; False ignores
                the folder and computes grids here.
            check_shipped_sdf: verify shipped grids against their meshes (raises :class:`SDFLayoutError`).
            reference_poses: each object's release rest frame (``FullBodyData.reference_poses``); needed to read
                release SDF files, and kept as ``reference_rotations``. None: read from the dataset under ``root``
                (``read_fullbody(root).reference_poses``) when a shipped file needs them.
            process_meshes: load meshes with trimesh's default processing (see :func:`load_object_mesh`).
            num_surface_points: size of the fixed surface sample per object (object-point loss).
            surface_seed: seed of that sample (object i uses ``surface_seed + i``).
        """
        cache = Path(cache_dir) if cache_dir is not None else _default_cache_dir()
        shipped = Path(root) / SHIPPED_SDF_FOLDER
        use = [use_shipped_sdf and (shipped / f"{n}.ply.npy").is_file() for n in names]
        release = [u and read_sdf_metadata(shipped, n).get("frame") != MESH_FRAME for n, u in zip(names, use)]
        if reference_poses is None and any(release):
            from mamihoi.data.fullbody import read_fullbody  # fullbody imports this module

            reference_poses = read_fullbody(root).reference_poses
        poses = dict(reference_poses or {})
        meshes, grids = [], []
        for name, shipped_grid in zip(names, use):
            mesh = load_object_mesh(root, name, process=process_meshes)
            if shipped_grid:
                grid = load_sdf_grid(shipped, name, mesh=mesh, check=check_shipped_sdf, reference_pose=poses.get(name))
            else:
                grid = cached_sdf_grid(mesh, name, cache, grid_dim=sdf_grid_dim, padding=sdf_padding)
            meshes.append(mesh)
            grids.append(grid)
        rotations = torch.stack([torch.as_tensor(np.asarray(poses[n].rotation), dtype=torch.float32) if n in poses
                                 else torch.eye(3) for n in names]) if names else torch.zeros(0, 3, 3)
        return cls(names, meshes, grids, num_surface_points=num_surface_points, surface_seed=surface_seed,
                   reference_rotations=rotations)

    def __len__(self) -> int:
        return len(self.names)

    def index_of(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"object {name!r} not in the library {self.names}") from None

    def _check_index(self, index: torch.Tensor, name: str = "index") -> torch.Tensor:
        if not isinstance(index, torch.Tensor) or index.dim() != 1 or index.is_floating_point():
            raise ValueError(f"{name}: expected an integer tensor [B], got "
                             f"{getattr(index, 'dtype', type(index))} {list(getattr(index, 'shape', []))}")
        if len(index) and (int(index.min()) < 0 or int(index.max()) >= len(self)):
            raise IndexError(f"{name}: values must lie in [0, {len(self) - 1}], got {index.tolist()}")
        return index.cpu()

    def padded_vertices(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest vertices of the selected objects, zero-padded to the largest among them.

        ``index [B]`` -> ``(vertices [B, V, 3], mask [B, V] bool)``, on ``index``'s device.
        """
        idx = self._check_index(index)
        v_max = int(self._counts[idx].max()) if len(idx) else 0
        return (self._padded[idx, :v_max].to(index.device), self._padded_mask[idx, :v_max].to(index.device))

    def object_points(self, index: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """The fixed surface sample in each object's local frame, ``s * (p_rest - m)``. ``[B], [B] -> [B, P, 3]``."""
        idx = self._check_index(index)
        if scale.shape != index.shape:
            raise ValueError(f"scale: expected shape {list(index.shape)}, got {list(scale.shape)}")
        local = self.surface_points[idx] - self.rest_means[idx, None, :]
        return local.to(device=scale.device, dtype=scale.dtype) * scale[:, None, None]

    def sdf(self, points_rest: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """Signed distance (mesh-frame units, negative inside) of mesh-frame points. ``[B, N, 3], [B] -> [B, N]``.

        Loops over the distinct objects in ``index`` only.
        """
        if points_rest.dim() != 3 or points_rest.shape[-1] != 3 or points_rest.shape[0] != len(index):
            raise ValueError(f"points_rest: expected shape [{len(index)}, N, 3], got {list(points_rest.shape)}")
        idx = self._check_index(index).to(points_rest.device)
        out = points_rest.new_empty(points_rest.shape[:2])
        for obj in torch.unique(idx).tolist():
            rows = idx == obj
            out[rows] = self.sdf_grids[obj].query(points_rest[rows])
        return out

    def to(self, device: torch.device | str) -> ObjectLibrary:
        """Move tensors (vertices, grids, samples) to ``device`` in place; returns self."""
        self.vertices = [v.to(device) for v in self.vertices]
        self.faces = [f.to(device) for f in self.faces]
        self.sdf_grids = [g.to(device) for g in self.sdf_grids]
        self.reference_rotations = self.reference_rotations.to(device)
        self.rest_means = self.rest_means.to(device)
        self.surface_points = self.surface_points.to(device)
        return self
