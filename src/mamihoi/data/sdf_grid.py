"""Signed distance grids of rigid objects: query, computation, the two on-disk conventions, checks.

Every :class:`SDFGrid` answers :meth:`SDFGrid.query` in the **mesh frame** (the frame of
``captured_objects/{name}_cleaned_simplified.obj``, unscaled), in mesh-frame units, negative inside. Inside, the
array ``values[i, j, k]`` samples ``(x_i, y_j, z_k)`` of the grid's own frame, indexed (x, y, z), with the first and
last samples exactly on the bounds (``align_corners=True``); ``grid point = scale * R (p - origin)`` maps mesh-frame
points there and ``value * value_scale / scale`` turns samples back into mesh-frame distances.

Files are ``{name}.ply.npy`` (float32 ``[G, G, G]``) next to ``{name}.ply.json`` (``centroid [3]``,
``extents [3]``, ``grid_dim``); the grid is the cube ``centroid -/+ max(extents) / 2`` on every axis. Two
conventions share that layout:

* **Release** (``rest_object_sdf_256_npy_files`` of FullBodyManipulation; json without a ``"frame"`` key). Built by
  lijiaman/chois_release ``utils/manipdata_utils/compute_rest_pose_object_sdf.py`` (``generate_sdf``) from
  ``rest_object_geo/{name}.ply``: the object posed at frame 0 of its first training sequence and centred on its
  vertex mean (``cano_traj_dataset.py``, ``convert_rest_pose_obj_geometry``), so grid point
  ``= s_ref R_ref (p - m)``. mesh_to_sdf's ``mesh_to_voxels`` first scales that mesh into the unit cube
  (``2 / max(extents)``), so samples are unit-cube distances: ``trainer_chois.py`` (``compute_signed_distances``)
  multiplies them by ``max(extents) / 2``. :func:`load_sdf_grid` needs the :class:`ReferencePose` for these.
* **Mesh frame, metres** (what this library computes, caches and its synthetic generator writes when asked;
  json with ``"frame": "mesh"``): grid point = p, value_scale 1.

:func:`compute_sdf_grid` computes grids with libigl (nearest-face distances, the fast winding number's sign), every
sample within :data:`SDF_TOLERANCE` voxels of :func:`mesh_signed_distance`. Outside the box a query returns the
value at the nearest box point plus the distance to the box (an upper bound of the true distance that stays
continuous and positive far away). :func:`check_sdf_grid` catches a grid read in the
wrong frame (mesh vertices off its zero level set) or the wrong unit (distances not those of the mesh).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mamihoi._io import atomic_write

__all__ = ["SDFGrid", "ReferencePose", "compute_sdf_grid", "save_sdf_grid", "save_release_sdf_grid", "load_sdf_grid",
           "check_sdf_grid", "SDFLayoutError", "MESH_FRAME", "SDF_GRID_DIM", "SDF_PADDING", "SDF_TOLERANCE",
           "mesh_signed_distance", "mesh_arrays", "sdf_backend"]

MESH_FRAME = "mesh"  # json "frame" value of files in the mesh frame, in metres
#: samples per axis of the SDF grids computed here (the release ships 256)
SDF_GRID_DIM = 64
#: margin of a computed grid on each side, a fraction of the mesh's largest extent
SDF_PADDING = 0.1
#: largest error of a computed sample, a fraction of the voxel size (:func:`compute_sdf_grid`)
SDF_TOLERANCE = 0.25


class SDFLayoutError(ValueError):
    """An SDF file does not match its mesh (wrong axis order, bounds, frame, unit or sign convention)."""


@dataclass(frozen=True)
class ReferencePose:
    """The pose that defines an object's release rest frame: ``rest_object_geo = scale * rotation (v - mean)``.

    Attributes:
        rotation: ``[3, 3]`` object rotation at frame 0 of the object's first training sequence (file order).
        scale: that sequence's object scale.
        seq_name: which sequence it came from.
    """

    rotation: np.ndarray
    scale: float
    seq_name: str = ""


@dataclass
class SDFGrid:
    """A cubic-voxel SDF sampled on a regular grid in the object's rest frame.

    Attributes:
        values: ``[G, G, G]`` float tensor indexed (x, y, z) in the grid's frame, negative inside.
        bounds_min, bounds_max: ``[3]`` positions of the first and last samples in the grid's frame.
        rotation, origin, scale: mesh frame -> grid frame, ``g = scale * rotation @ (p - origin)``
            (``rotation [3, 3]``, ``origin [3]``; None = identity / zero).
        value_scale: samples times ``value_scale`` are distances in the grid frame's units.
    """

    values: torch.Tensor
    bounds_min: torch.Tensor
    bounds_max: torch.Tensor
    rotation: torch.Tensor | None = None
    origin: torch.Tensor | None = None
    scale: float = 1.0
    value_scale: float = 1.0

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
        for name, shape in (("rotation", (3, 3)), ("origin", (3,))):
            t = getattr(self, name)
            if t is not None and (not isinstance(t, torch.Tensor) or t.shape != shape):
                raise ValueError(f"SDFGrid.{name}: expected a tensor of shape {list(shape)} or None, got "
                                 f"{list(np.shape(t))}")
        if not (self.scale > 0 and self.value_scale > 0):
            raise ValueError(f"SDFGrid: scale and value_scale must be positive, got {self.scale}, {self.value_scale}")

    @property
    def grid_dim(self) -> int:
        return self.values.shape[0]

    @property
    def voxel_size(self) -> torch.Tensor:
        """``[3]`` spacing between samples in mesh-frame units."""
        return (self.bounds_max - self.bounds_min) / (self.grid_dim - 1) / self.scale

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> SDFGrid:
        move = lambda t: None if t is None else t.to(device=device, dtype=dtype)  # noqa: E731
        return SDFGrid(move(self.values), move(self.bounds_min), move(self.bounds_max), move(self.rotation),
                       move(self.origin), self.scale, self.value_scale)

    def to_grid_frame(self, points: torch.Tensor) -> torch.Tensor:
        """Mesh-frame points ``[N, 3]`` -> grid-frame points ``[N, 3]``."""
        if self.origin is not None:
            points = points - self.origin.to(points)
        if self.rotation is not None:
            points = points @ self.rotation.to(points).T
        return points * self.scale if self.scale != 1.0 else points

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Trilinear signed distance at mesh-frame points. ``[..., 3]`` -> ``[...]``, mesh-frame units."""
        if points.shape[-1:] != (3,):
            raise ValueError(f"SDFGrid.query: points must have shape [..., 3], got {list(points.shape)}")
        lead = points.shape[:-1]
        p = self.to_grid_frame(points.reshape(-1, 3))
        values, lo, hi = (t.to(device=p.device, dtype=p.dtype) for t in (self.values, self.bounds_min,
                                                                          self.bounds_max))
        inside = torch.minimum(torch.maximum(p, lo), hi)
        normalised = (inside - lo) / (hi - lo) * 2.0 - 1.0
        # grid_sample's last coordinate indexes the last (W) axis: values is (x, y, z) = (D, H, W), so pass (z, y, x).
        grid = normalised.flip(-1).reshape(1, 1, 1, -1, 3)
        sampled = F.grid_sample(values[None, None], grid, mode="bilinear", padding_mode="border",
                                align_corners=True)
        outside_distance = (p - inside).norm(dim=-1)
        distance = sampled.reshape(-1) * self.value_scale + outside_distance
        return (distance / self.scale if self.scale != 1.0 else distance).reshape(lead)


def grid_points(bounds_min: torch.Tensor, bounds_max: torch.Tensor, grid_dim: int) -> torch.Tensor:
    """Sample positions of a grid, ``[G, G, G, 3]`` indexed (x, y, z)."""
    axes = [torch.linspace(float(bounds_min[d]), float(bounds_max[d]), grid_dim, dtype=torch.float64)
            for d in range(3)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)


def sdf_backend() -> str:
    """What computes the signed distances here (part of the SDF cache key): libigl and its version."""
    from importlib.metadata import version

    return f"libigl {version('libigl')}: AABB distances, fast winding number sign"


def mesh_arrays(mesh, what: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """``(vertices [V, 3] float64, faces [F, 3] int64)`` of ``mesh`` (anything with ``vertices`` and ``faces``),
    keeping the faces of non-zero area. Raises a one-line ValueError for an empty mesh, non-finite vertices, faces
    indexing missing vertices, or no face of non-zero area (a point cloud or a degenerate mesh)."""
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64).reshape(-1, 3)
    if len(faces) == 0 or len(vertices) == 0:
        raise ValueError(f"{what}: the mesh is empty ({len(vertices)} vertices, {len(faces)} faces); a signed "
                         "distance needs a surface")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{what}: {int((~np.isfinite(vertices)).any(axis=1).sum())} vertices are NaN or infinite")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"{what}: faces index vertices outside 0..{len(vertices) - 1}")
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    size = float(np.ptp(vertices, axis=0).max())
    keep = np.linalg.norm(np.cross(b - a, c - a), axis=1) > np.finfo(np.float64).eps * size ** 2
    if not keep.any():
        raise ValueError(f"{what}: all {len(faces)} faces have zero area (a point cloud or a degenerate mesh); a "
                         "signed distance needs a surface")
    return vertices, faces[keep]


def mesh_signed_distance(mesh, points: np.ndarray) -> np.ndarray:
    """Exact signed distance of ``points [N, 3]`` to ``mesh``, ``[N]`` float64, mesh units, negative inside.

    With libigl: the distance to the nearest face (``point_mesh_squared_distance``, an AABB tree), negated where
    the fast winding number exceeds 1/2. The winding number gives open, non-manifold and self-intersecting meshes
    an inside too (libigl's own ``signed_distance`` scales the distance by ``1 - 2|w|`` instead, which shrinks it
    near a hole).
    """
    import igl

    vertices, faces = mesh_arrays(mesh)
    points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    distance = np.sqrt(np.maximum(igl.point_mesh_squared_distance(points, vertices, faces)[0], 0.0))
    return np.where(igl.fast_winding_number(vertices, faces, points) > 0.5, -distance, distance)


def _is_closed(faces: np.ndarray, num_vertices: int) -> bool:
    """Every directed edge matched by its reverse: the faces bound a volume, so the winding number is an integer
    and constant on every ball that holds no face."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    forward = np.sort(directed[:, 0] * num_vertices + directed[:, 1])
    return bool(np.array_equal(forward, np.sort(directed[:, 1] * num_vertices + directed[:, 0])))


def _level_indices(grid_dim: int, stride: int) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, grid_dim, stride), grid_dim - 1])


def compute_sdf_grid(mesh, grid_dim: int = SDF_GRID_DIM, *, padding: float = SDF_PADDING,
                     tolerance: float = SDF_TOLERANCE) -> SDFGrid:
    """SDF grid of a mesh (negative inside), every sample within ``tolerance`` voxels of the exact signed distance.

    The grid is a cube centred on the mesh's bounding-box centre, side ``max(extents) * (1 + 2 * padding)``.
    Exact values are :func:`mesh_signed_distance`'s (libigl: nearest face, fast-winding-number sign; faces of
    zero area dropped). Far from the surface most samples need no query of their own: the grid is filled coarse
    to fine (every 8th sample per axis, then every 4th, 2nd, 1st), and a new sample ``x`` takes
    ``U = min_i |x - p_i|`` over the closest surface points ``p_i`` of its 8 enclosing coarser samples ``c_i``
    (a distance to a surface point, so an upper bound) when a lower bound ``L`` proves ``U - L <= tolerance *
    voxel``. ``L`` is the larger of ``max_i (lo_i - |x - c_i|)`` (distances are 1-Lipschitz) and
    ``sqrt(sum_i w_i (lo_i^2 - |x - c_i|^2))`` with ``w_i`` the trilinear weights (``d(y)^2 - |y - x|^2`` is a minimum of affine functions of ``y``, hence
    concave), ``lo_i`` the corners' own lower bounds. Other samples are queried exactly. On a closed mesh (every
    edge matched by its reverse) the winding number is constant on each ball that holds no face, so ``x`` takes
    the sign of a corner whose ball of radius ``lo_i`` contains it; on open meshes, and where no ball contains
    it, the sign is the winding number's at ``x``. So the result equals the exact SDF within the tolerance (tested
    against libigl at every sample, against analytic spheres and boxes, and against trimesh's proximity query).

    Args:
        mesh: anything with ``vertices [V, 3]`` and ``faces [F, 3]`` (a ``trimesh.Trimesh``); open,
            non-manifold and self-intersecting meshes work (their inside is where the winding number exceeds 1/2).
        grid_dim: samples per axis G.
        padding: margin on each side as a fraction of the largest bounding-box extent.
        tolerance: largest error of a sample, in voxels (0: every sample queried exactly).

    Raises:
        ValueError: ``grid_dim < 2``, ``padding < 0``, ``tolerance < 0``, or a mesh without a surface
        (:func:`mesh_arrays`).
    """
    import igl

    if grid_dim < 2:
        raise ValueError(f"compute_sdf_grid: grid_dim must be >= 2, got {grid_dim}")
    if padding < 0:
        raise ValueError(f"compute_sdf_grid: padding must be >= 0, got {padding}")
    if not tolerance >= 0:
        raise ValueError(f"compute_sdf_grid: tolerance must be >= 0 voxels, got {tolerance}")
    vertices, faces = mesh_arrays(mesh, "compute_sdf_grid")
    surface = vertices[np.unique(faces)]
    bmin, bmax = surface.min(0), surface.max(0)
    centre, side = (bmin + bmax) / 2.0, float((bmax - bmin).max()) * (1.0 + 2.0 * padding)
    lo_t, hi_t = torch.from_numpy(centre - side / 2.0), torch.from_numpy(centre + side / 2.0)
    axes = np.stack([np.linspace(centre[d] - side / 2.0, centre[d] + side / 2.0, grid_dim) for d in range(3)])
    slack = tolerance * side / (grid_dim - 1)
    closed = _is_closed(faces, len(vertices))
    tree = igl.AABB()
    tree.init(vertices, faces)

    n = grid_dim ** 3
    lower, upper = np.zeros(n), np.zeros(n)  # bounds of the unsigned distance at the samples filled so far
    closest = np.zeros((n, 3))  # a surface point at distance `upper`
    sign_of = np.arange(n)  # the sample whose winding number gives this one's sign

    def flat(ijk: np.ndarray) -> np.ndarray:
        return (ijk[..., 0] * grid_dim + ijk[..., 1]) * grid_dim + ijk[..., 2]

    def position(ijk: np.ndarray) -> np.ndarray:
        return np.stack([axes[d][ijk[..., d]] for d in range(3)], axis=-1)

    stride = 1
    while (grid_dim - 1) // (2 * stride) >= 4:
        stride *= 2
    previous = None
    while True:
        level = _level_indices(grid_dim, stride)
        ijk = np.stack(np.meshgrid(level, level, level, indexing="ij"), axis=-1).reshape(-1, 3)
        if previous is not None:
            ijk = ijk[~np.isin(ijk, previous).all(axis=1)]
        x, index = position(ijk), flat(ijk)
        exact = np.ones(len(ijk), bool)
        if previous is not None:
            above = np.searchsorted(previous, ijk, side="right")  # previous[above - 1] <= i
            low_c = previous[above - 1]
            high_c = np.where(low_c == ijk, low_c, previous[np.minimum(above, len(previous) - 1)])
            t = (ijk - low_c) / np.maximum(high_c - low_c, 1)
            up, best = np.full(len(ijk), np.inf), np.zeros((len(ijk), 3))
            lipschitz, concave = np.zeros(len(ijk)), np.zeros(len(ijk))
            signed = np.zeros(len(ijk), bool)
            for corner in np.ndindex(2, 2, 2):
                pick = np.array(corner, bool)
                c_ijk = np.where(pick, high_c, low_c)
                c = flat(c_ijk)
                r = np.linalg.norm(x - position(c_ijk), axis=1)
                lipschitz = np.maximum(lipschitz, lower[c] - r)
                concave += np.prod(np.where(pick, t, 1.0 - t), axis=1) * (lower[c] ** 2 - r ** 2)
                u = np.linalg.norm(x - closest[c], axis=1)
                nearer = u < up
                up[nearer], best[nearer] = u[nearer], closest[c[nearer]]
                if closed:
                    free = (r < lower[c]) & ~signed
                    sign_of[index[free]] = sign_of[c[free]]
                    signed |= free
            low = np.maximum(lipschitz, np.sqrt(np.maximum(concave, 0.0)))
            exact = up - low > slack
            accepted = index[~exact]
            lower[accepted], upper[accepted], closest[accepted] = low[~exact], up[~exact], best[~exact]
        if exact.any():
            squared, _, points = tree.squared_distance(vertices, faces, x[exact])
            distance = np.sqrt(np.maximum(squared, 0.0))
            lower[index[exact]], upper[index[exact]], closest[index[exact]] = distance, distance, points
        previous = level
        if stride == 1:
            break
        stride //= 2
    own = np.flatnonzero(sign_of == np.arange(n))  # one winding number query for every sample not signed by a ball
    inside = np.zeros(n, bool)
    inside[own] = igl.fast_winding_number(vertices, faces, position(np.stack(np.unravel_index(own, (grid_dim,) * 3),
                                                                             axis=-1))) > 0.5
    inside = inside[sign_of]
    values = np.where(inside, -upper, upper).reshape(grid_dim, grid_dim, grid_dim)
    return SDFGrid(torch.from_numpy(values.astype(np.float32)), lo_t.float(), hi_t.float())


def _paths(folder: str | os.PathLike, name: str) -> tuple[Path, Path]:
    folder = Path(folder)
    return folder / f"{name}.ply.npy", folder / f"{name}.ply.json"


def save_sdf_grid(grid: SDFGrid, folder: str | os.PathLike, name: str, *, extra: dict | None = None) -> Path:
    """Write a mesh-frame grid (metres, no frame transform) as ``{folder}/{name}.ply.npy`` + ``.ply.json``
    atomically (temp file + rename), marked ``"frame": "mesh"``. Returns the npy path.

    ``extra`` adds keys to the json (e.g. a cache key). The grid must be a cube (equal sides). Release-convention
    files are written by :func:`save_release_sdf_grid`.
    """
    if grid.rotation is not None or grid.origin is not None or grid.scale != 1.0 or grid.value_scale != 1.0:
        raise ValueError("save_sdf_grid: the grid has a frame transform; write it with save_release_sdf_grid")
    side = grid.bounds_max - grid.bounds_min
    if not torch.allclose(side, side.max().expand(3), rtol=1e-5):
        raise ValueError(f"save_sdf_grid: the file format stores cubic grids only, got sides {side.tolist()}")
    meta = {
        "centroid": ((grid.bounds_min + grid.bounds_max) / 2).double().tolist(),
        "extents": side.double().tolist(),
        "grid_dim": grid.grid_dim,
        "frame": MESH_FRAME,
        **(extra or {}),
    }
    return _write_pair(folder, name, grid.values, meta)


def save_release_sdf_grid(values: torch.Tensor, centroid, extents, folder: str | os.PathLike, name: str, *,
                          extra: dict | None = None) -> Path:
    """Write a grid in the release convention: ``values [G, G, G]`` in unit-cube units of the release rest frame,
    over the cube ``centroid -/+ max(extents) / 2`` (``centroid``, ``extents``: that frame's mesh bounding box,
    metres). The json holds ``centroid``, ``extents``, ``grid_dim`` (plus ``extra``), as the release's do."""
    if values.dim() != 3 or len(set(values.shape)) != 1:
        raise ValueError(f"save_release_sdf_grid: values must be [G, G, G], got {list(values.shape)}")
    meta = {"centroid": np.asarray(centroid, np.float64).reshape(3).tolist(),
            "extents": np.asarray(extents, np.float64).reshape(3).tolist(), "grid_dim": int(values.shape[0]),
            **(extra or {})}
    if "frame" in meta:
        raise ValueError("save_release_sdf_grid: 'frame' marks mesh-frame files; do not pass it in extra")
    return _write_pair(folder, name, values, meta)


def _write_pair(folder: str | os.PathLike, name: str, values: torch.Tensor, meta: dict) -> Path:
    npy_path, json_path = _paths(folder, name)
    atomic_write(npy_path, lambda f: np.save(f, values.cpu().numpy().astype(np.float32)))
    atomic_write(json_path, json.dumps(meta, indent=1))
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


def load_sdf_grid(folder: str | os.PathLike, name: str, *, mesh=None, check: bool = True,
                  reference_pose: ReferencePose | None = None) -> SDFGrid:
    """Read an SDF file in either convention (see the module docstring).

    Args:
        folder, name: ``{folder}/{name}.ply.npy`` and its json.
        mesh: the object's mesh (``trimesh.Trimesh``, mesh frame). Needed for release files (its vertex mean is
            the release frame's origin) and for the check.
        check: verify the grid against ``mesh`` (:func:`check_sdf_grid`): a grid in the wrong frame, unit, axis
            order or sign raises :class:`SDFLayoutError` instead of being used.
        reference_pose: the release rest frame of the object; required for release files.
    """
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
    values_t = torch.from_numpy(values.reshape(g, g, g).astype(np.float32))
    lo, hi = (centroid - half).float(), (centroid + half).float()
    if str(meta.get("source", "")).startswith("mamihoi synthetic") and "frame" not in meta \
            and "reference_sequence" not in meta:
        raise SDFLayoutError(f"{npy_path} was written by an older mamihoi synthetic generator (mesh frame, before "
                             "the release convention): regenerate the data set (python -m mamihoi.synthetic "
                             "--root ROOT --overwrite)")
    if meta.get("frame") == MESH_FRAME:
        grid = SDFGrid(values_t, lo, hi)
    else:
        if reference_pose is None or mesh is None:
            raise ValueError(
                f"{npy_path} is a release SDF file (its json has no 'frame' key): its grid lives in the frame of "
                f"rest_object_geo/{name}.ply, so reading it needs the mesh and the reference pose (the object's "
                "pose at frame 0 of its first training sequence); HOIDataModule / ObjectLibrary.from_root pass both")
        mean = torch.as_tensor(np.asarray(mesh.vertices, np.float64).mean(0)).float()
        grid = SDFGrid(values_t, lo, hi, rotation=torch.as_tensor(np.asarray(reference_pose.rotation)).float(),
                       origin=mean, scale=float(reference_pose.scale), value_scale=half)
    if check and mesh is not None:
        check_sdf_grid(grid, mesh, source=str(npy_path))
    return grid


def check_sdf_grid(grid: SDFGrid, mesh, *, source: str = "SDF grid", num_probe: int = 256,
                   seed: int = 0) -> None:
    """Cheap consistency check of a grid against its mesh; raises :class:`SDFLayoutError` on mismatch.

    1. Frame: the mesh vertices must lie on the zero level set: median ``|sdf|`` below one voxel, 90th percentile
       below three.
    2. Sign: signs must agree with the exact signed distance (:func:`mesh_signed_distance`) at probe points far
       from the surface (``|d| >`` 2 voxels): at least 80 % of them, where there are negative probes (a point well
       inside reads negative).
    3. Unit: at those probes the median ratio ``|sdf| / |exact distance|`` must lie in [0.8, 1.25] (a release
       grid read as metres is off by ``2 / max(extents)``, e.g. 5x for a 40 cm box).
    """
    voxel = float(grid.voxel_size.max())
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
    at_vertices = grid.query(verts).abs()
    rng = np.random.default_rng(seed)
    probes = rng.uniform(np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1]), size=(num_probe, 3))
    truth = mesh_signed_distance(mesh, probes)
    far = np.abs(truth) > 2 * voxel
    got = grid.query(torch.from_numpy(probes[far]).float()).numpy().astype(np.float64)
    ratio = float(np.median(np.abs(got) / np.abs(truth[far]))) if far.any() else 1.0
    # A wrong unit scales the vertex residuals too: judge the frame on distances brought back to the mesh's unit.
    unit_ok = 0.8 <= ratio <= 1.25
    residual = at_vertices / (1.0 if unit_ok else ratio)
    median, p90 = float(residual.median()), float(torch.quantile(residual, 0.9))
    if median > voxel or p90 > 3 * voxel:
        raise SDFLayoutError(
            f"{source}: mesh vertices are not on the zero level set (median |sdf| {median:.4f} m, 90th "
            f"percentile {p90:.4f} m, voxel {voxel:.4f} m). The file's axis order, bounds, centring or frame do "
            "not match the mesh (expected values indexed (x, y, z), bounds = centroid -/+ max(extents)/2; "
            "release files live in the frame of rest_object_geo, set by the object's reference pose)."
        )
    if not unit_ok:
        raise SDFLayoutError(
            f"{source}: its distances are {ratio:.2f} times the mesh's (median over {int(far.sum())} probes): the "
            "distance unit is wrong. Release files store unit-cube distances (the loader scales them by "
            "max(extents) / 2 when the json has no 'frame' key); files in metres need \"frame\": \"mesh\"."
        )
    if not far.any() or not (truth[far] < 0).any():
        return  # too thin to probe its inside at this resolution; the vertex test above still applies
    agree = float((np.sign(got) == np.sign(truth[far])).mean())
    if agree < 0.8:
        raise SDFLayoutError(
            f"{source}: signs agree with the mesh at only {agree:.0%} of probe points far from the surface. "
            "Expected negative inside, values indexed (x, y, z); the file is transposed, flipped or of "
            "another object."
        )
