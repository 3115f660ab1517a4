"""The object of a generation: any mesh trimesh reads (``.obj``, ``.ply``, ``.glb``...) or a library object by name.

:func:`load_object` validates the mesh (a clear one-line error for a file that is not a mesh, an empty or a
non-finite one; warnings for holes and non-manifold edges), picks its unit (:func:`guess_unit`: a 2,000-unit
chair is millimetres, scaled by 0.001 with a warning saying so, unless ``scale`` is given), turns it z up (glTF
files are y up) and
canonicalises it like the synthetic library's objects: metres, resting on ``z = 0``, its footprint (bounding-box
x, y centre) on the z axis. :func:`object_assets` then computes what the model and the metrics need of it, the BPS
target points and the SDF grid, once per mesh content: both are cached under a folder named by the mesh's hash.
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mamihoi._io import atomic_write
from mamihoi.data.bps import SURFACE_SAMPLES, BPSTarget, bps_target_points
from mamihoi.data.cache import code_fingerprint
from mamihoi.data.objects import cached_sdf_grid, mesh_hash, mesh_path
from mamihoi.data.sdf_grid import SDF_GRID_DIM, SDF_PADDING, SDFGrid, mesh_arrays

__all__ = ["GenerationObject", "ObjectAssets", "load_object", "object_assets", "default_object_cache_dir",
           "library_object_names", "guess_unit", "MESH_SUFFIXES", "UNITS", "TRAINING_SIZE_RANGE_M"]

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
#: The sizes (largest bounding-box extent, metres) of the objects the models are trained on: the synthetic
#: catalogue (:data:`mamihoi.synthetic.CATALOG`, named and sized after the FullBodyManipulation objects, the real
#: meshes not being shipped) from its smallest, ``smallbox`` (0.34 m), to its largest, ``clothesstand``
#: (1.74 m), times the per-sequence object scale range 0.95-1.05; tests/pipeline derives it from the catalogue.
TRAINING_SIZE_RANGE_M = (0.32, 1.83)
#: the units :func:`guess_unit` considers, metres per unit, in the order preferred when several fit the range
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
#: a mesh whose best unit still leaves it more than this factor outside the range is refused
_REFUSE_FACTOR = 10.0


@dataclass
class GenerationObject:
    """A canonicalised rest mesh: metres, z up, resting on ``z = 0``, footprint centred on the z axis.

    Attributes:
        name: short name (letters and digits: it becomes part of ``seq_name``).
        vertices: ``[V, 3]`` float64, metres. faces: ``[F, 3]`` int64.
        source: the file it came from, or ``library:<name>``.
        scale: factor applied to the source's units (1 for metres, 0.001 for millimetres).
        unit: the unit :func:`guess_unit` chose (``"m"``, ``"cm"``, ``"mm"``, ``"inch"``); None when ``scale`` was
            given.
        content_hash: SHA-256 of the canonical vertices and faces (names the cache entry).
        warnings: what validation found (also issued as ``UserWarning`` s).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    source: str
    scale: float = 1.0
    unit: str | None = None
    content_hash: str = ""
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.content_hash:
            self.content_hash = mesh_hash(self)

    @property
    def mesh(self):
        """The mesh as a ``trimesh.Trimesh`` (vertices as stored)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)

    @property
    def extents(self) -> np.ndarray:
        """``[3]`` bounding-box size, metres."""
        return np.ptp(self.vertices, axis=0)

    def describe(self) -> dict[str, Any]:
        """What a result records about the object (JSON-ready)."""
        return {"name": self.name, "source": self.source, "scale": self.scale,
                "unit": self.unit,
                "content_hash": self.content_hash,
                "extents_m": [round(float(e), 4) for e in self.extents], "warnings": list(self.warnings)}


@dataclass
class ObjectAssets:
    """What generation needs of an object: BPS targets ``[M, 3]`` (rest frame, metres) and its SDF grid."""

    bps_points: np.ndarray
    sdf: SDFGrid


def default_object_cache_dir() -> Path:
    """``$MAMIHOI_CACHE_DIR/objects``, else ``~/.cache/mamihoi/objects``."""
    root = os.environ.get("MAMIHOI_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "mamihoi") / "objects"


def library_object_names() -> tuple[str, ...]:
    """Names :func:`load_object` resolves without a file: the synthetic catalogue (and any dataset's objects)."""
    from mamihoi.synthetic import object_names

    return object_names()


def _short_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9]", "", text).lower()
    return name or "object"


def _read_mesh_file(path: Path):
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for unreadable files
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0][:160]
        raise ValueError(f"object {path}: not a mesh trimesh can read ({reason}); give an .obj, .ply or .glb "
                         "file") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"object {path}: holds a {type(mesh).__name__}, not a triangle mesh")
    if len(mesh.faces) == 0 and isinstance(points := trimesh.load(str(path), process=False), trimesh.PointCloud):
        raise ValueError(f"object {path}: a point cloud ({len(points.vertices)} points, no faces), not a triangle "
                         "mesh; mesh it first (an SDF and contacts need a surface)")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def _library_mesh(name: str, dataset_root: str | os.PathLike | None) -> tuple[np.ndarray, np.ndarray] | None:
    if dataset_root is not None and mesh_path(dataset_root, name).is_file():
        return _read_mesh_file(mesh_path(dataset_root, name))
    from mamihoi.synthetic import CATALOG
    from mamihoi.synthetic.writer import MESH_MAX_EDGE

    if name in CATALOG:
        return CATALOG[name].surface(MESH_MAX_EDGE)
    return None


def _non_manifold_edges(faces: np.ndarray) -> int:
    """Edges shared by more than two faces."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts > 2).sum())


def _range_distance(size_m: float) -> float:
    """How far ``size_m`` lies outside :data:`TRAINING_SIZE_RANGE_M`, as ``|log(size / nearest bound)|``."""
    low, high = TRAINING_SIZE_RANGE_M
    return max(np.log(low / size_m), np.log(size_m / high), 0.0)


def guess_unit(extent: float) -> str:
    """The unit of :data:`UNITS` that puts a mesh whose largest bounding-box extent is ``extent`` units closest to
    :data:`TRAINING_SIZE_RANGE_M` (distance: the log ratio to the nearest bound, 0 inside; ties, as centimetres
    and inches both fitting 30-70 units, go to the earlier unit of :data:`UNITS`).

    | largest extent (units) | unit    | size, metres                                      |
    |------------------------|---------|---------------------------------------------------|
    | below 0.032            | refused | under 1/10 of the range as metres                 |
    | 0.032 to 4.8           | m       | 0.032-4.8 (warned outside 0.32-1.83, e.g. 2 units) |
    | 4.8 to 32              | inch    | 0.12-0.81 (5, 8, 12 units)                        |
    | 32 to 242              | cm      | 0.32-2.42 (40 units; inches fit too up to 72)     |
    | 242 to 18,300          | mm      | 0.24-18.3 (300, 2,000 units)                      |
    | above 18,300           | refused | over 10x the range as millimetres                 |

    The boundaries are where two units are equally far from the range (4.8 = sqrt(1.83 * 0.32 / 0.0254), 242 =
    sqrt(183 * 320)); every guess other than metres inside the range is warned about (:func:`load_object`).
    """
    return min(UNITS, key=lambda unit: (round(_range_distance(extent * UNITS[unit]), 12), list(UNITS).index(unit)))


def _unit_scale(extent: float, label: str, scale: float | None, notes: list[str]) -> tuple[float, str | None]:
    """``(factor to metres, unit name or None when given)``: ``scale`` when given, else :func:`guess_unit`'s, with
    a note whenever the unit is a guess that is not metres inside the training range."""
    low, high = TRAINING_SIZE_RANGE_M
    if scale is not None:
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"object_scale must be a positive number, got {scale}")
        size = extent * scale
        if _range_distance(size) > 0:
            notes.append(f"object {label}: {size:.3g} m across after object_scale={scale:g}; the training objects "
                         f"are {low:g}-{high:g} m")
        return float(scale), None
    unit = guess_unit(extent)
    factor, size = UNITS[unit], extent * UNITS[unit]
    if _range_distance(size) > np.log(_REFUSE_FACTOR):
        raise ValueError(f"object {label}: {extent:.3g} units across, and no unit ({', '.join(UNITS)}) brings it "
                         f"within {_REFUSE_FACTOR:g}x of the training objects' {low:g}-{high:g} m; pass "
                         "--object_scale (object_scale=, metres per unit)")
    if unit != "m" or _range_distance(size) > 0:
        where = "inside" if _range_distance(size) == 0 else "the nearest any unit gets to"
        notes.append(f"object {label}: {extent:,.4g} units across, read as {unit} ({size:.2f} m, {where} the "
                     f"training objects' {low:g}-{high:g} m); pass --object_scale (object_scale=, metres per unit) "
                     "if that is not its unit")
    return factor, unit


def load_object(
    source: Any,
    *,
    scale: float | None = None,
    up: Literal["z", "y"] | None = None,
    dataset_root: str | os.PathLike | None = None,
    name: str | None = None,
) -> GenerationObject:
    """A validated, canonicalised :class:`GenerationObject`.

    Args:
        source: a mesh file, a library object name (the synthetic catalogue, or an object of ``dataset_root``),
            a ``trimesh.Trimesh`` or a :class:`GenerationObject` (returned as it is).
        scale: factor to metres (0.001 for millimetres); None guesses the unit from the size (:func:`guess_unit`,
            with a warning unless it is metres inside the training objects' range).
        up: the file's up axis; None: ``"y"`` for glTF (``.glb``/``.gltf``, y up by the format), else ``"z"``.
        dataset_root: a FullBodyManipulation folder whose ``captured_objects`` names resolve too.
        name: the object's name (default: the file stem or library name, letters and digits only).

    Raises:
        FileNotFoundError: ``source`` is neither a file nor a library name.
        ValueError: not a mesh (a point cloud included), empty, non-finite vertices, no face of non-zero area, or
            no plausible unit.
    """
    if isinstance(source, GenerationObject):
        return source
    if hasattr(source, "vertices") and hasattr(source, "faces"):
        vertices, faces = np.asarray(source.vertices, np.float64), np.asarray(source.faces, np.int64)
        label, origin, suffix = name or "mesh", "trimesh object", ""
    elif isinstance(source, (str, os.PathLike)):
        path = Path(source).expanduser()
        if path.is_file():
            vertices, faces = _read_mesh_file(path)
            label, origin, suffix = str(path), str(path.resolve()), path.suffix.lower()
            name = name or path.stem
        else:
            found = _library_mesh(str(source), dataset_root) if path.suffix.lower() not in MESH_SUFFIXES else None
            if found is None:
                raise FileNotFoundError(f"object {str(source)!r}: no such file and not a library object (library: "
                                        f"{', '.join(library_object_names())})")
            vertices, faces = found
            label, origin, suffix = str(source), f"library:{source}", ""
            name = name or str(source)
    else:
        raise TypeError(f"object: expected a mesh file, a library name or a mesh, got {type(source).__name__}")
    if len(faces) == 0 or len(vertices) == 0:
        raise ValueError(f"object {label}: the mesh is empty ({len(vertices)} vertices, {len(faces)} faces)")
    bad = int((~np.isfinite(vertices)).any(axis=1).sum())
    if bad:
        raise ValueError(f"object {label}: {bad} of {len(vertices)} vertices are NaN or infinite; repair or re-export "
                         "the mesh")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"object {label}: faces index vertices outside 0..{len(vertices) - 1}")
    notes: list[str] = []
    if (up or ("y" if suffix in (".glb", ".gltf") else "z")) == "y":
        vertices = np.stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]], axis=1)  # y up -> z up
    extent = float(np.ptp(vertices[np.unique(faces)], axis=0).max())  # of the vertices the faces use
    if extent == 0:
        raise ValueError(f"object {label}: all vertices coincide (the mesh has no size)")
    factor, unit = _unit_scale(extent, label, scale, notes)
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices * factor, faces=faces, process=True)  # merged, as the library loads
    if len(mesh.faces) == 0:
        raise ValueError(f"object {label}: no faces left after removing degenerate ones (is it a point cloud?)")
    mesh_arrays(mesh, f"object {label}")  # a surface to take the SDF of: some face of non-zero area
    if not mesh.is_watertight:
        notes.append(f"object {label}: not watertight (holes): the SDF sign, penetration scores and contact "
                     "guidance are unreliable inside it")
    if (count := _non_manifold_edges(np.asarray(mesh.faces))) > 0:
        notes.append(f"object {label}: {count} non-manifold edges (shared by more than two faces)")
    low, high = mesh.bounds
    canonical = np.asarray(mesh.vertices, np.float64) - np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2,
                                                                   low[2]])
    for note in notes:
        warnings.warn(note, UserWarning, stacklevel=2)
    return GenerationObject(name=_short_name(name or label), vertices=canonical,
                            faces=np.asarray(mesh.faces, np.int64), source=origin, scale=factor, unit=unit,
                            warnings=notes)


#: the modules whose code builds the BPS target points (their source is part of the points' cache key)
_BPS_POINT_BUILDERS = ("mamihoi.data.bps",)


def bps_points_key(bps_target: BPSTarget, surface_samples: int) -> str:
    """12 hex digits keying the cached BPS target points: the target, the sample count and the code of
    :data:`_BPS_POINT_BUILDERS` (:func:`mamihoi.data.cache.code_fingerprint`), so a changed builder rebuilds."""
    code = code_fingerprint(_BPS_POINT_BUILDERS)
    return hashlib.sha256(f"{code}|{bps_target}|{surface_samples}".encode()).hexdigest()[:12]


def _atomic_save(path: Path, array: np.ndarray) -> None:
    atomic_write(path, lambda handle: np.save(handle, array))


def object_assets(
    obj: GenerationObject,
    cache_dir: str | os.PathLike | None = None,
    *,
    bps_target: BPSTarget = "vertices",
    surface_samples: int = SURFACE_SAMPLES,
    sdf_grid_dim: int = SDF_GRID_DIM,
    sdf_padding: float = SDF_PADDING,
) -> ObjectAssets:
    """BPS target points and SDF grid of ``obj``, cached under ``cache_dir/<content hash>/`` (atomic writes).

    The cache entry of the points is keyed by the target, the sample count and the code that samples them
    (:func:`bps_points_key`), the grid's by its settings (see
    :func:`mamihoi.data.objects.cached_sdf_grid`), so a second call with the same mesh recomputes nothing.
    """
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_object_cache_dir()
    folder = folder / obj.content_hash[:24]
    folder.mkdir(parents=True, exist_ok=True)
    mesh = obj.mesh
    if bps_target == "vertices":
        points = bps_target_points(mesh, "vertices")
    else:
        file = folder / f"bps_points_{bps_points_key(bps_target, surface_samples)}.npy"
        if file.is_file():
            points = np.load(file)
        else:
            points = bps_target_points(mesh, bps_target, surface_samples=surface_samples)
            _atomic_save(file, points)
    grid = cached_sdf_grid(mesh, obj.name, folder, grid_dim=sdf_grid_dim, padding=sdf_padding)
    return ObjectAssets(bps_points=points, sdf=grid)
