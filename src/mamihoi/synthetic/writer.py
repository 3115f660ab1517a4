"""Writing a generated dataset in the FullBodyManipulation on-disk format (same files, keys, shapes, dtypes).

Layout under ``root``::

    train_diffusion_manip_seq_joints24.p / test_diffusion_manip_seq_joints24.p   joblib {int: record}
    captured_objects/{object}_cleaned_simplified.obj
    rest_object_sdf_256_npy_files/{object}.ply.npy + {object}.ply.json     (release convention, grid_dim configurable)
    omomo_text_anno_json_data/{seq_name}.json                              {seq_name: sentence}
    contact_labels_w_semantics_npy_files/{seq_name}.npy                    [T, 4] float32
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path

import joblib
import numpy as np
import torch

from mamihoi._io import atomic_write
from mamihoi.data.fullbody import CONTACT_DIR, MESH_DIR, SDF_DIR, TEST_FILE, TEXT_DIR, TRAIN_FILE
from mamihoi.data.objects import load_object_mesh, mesh_path
from mamihoi.data.sdf_grid import ReferencePose, grid_points, save_release_sdf_grid
from mamihoi.synthetic.objects import ObjectSpec, write_obj

__all__ = ["DATASET_ENTRIES", "prepare_root", "write_object_files", "release_sdf_values",
           "write_object_meshes", "write_release_sdf_files", "reference_poses", "write_split", "write_annotations",
           "MESH_MAX_EDGE"]

DATASET_ENTRIES = (TRAIN_FILE, TEST_FILE, MESH_DIR, SDF_DIR, TEXT_DIR, CONTACT_DIR)
MESH_MAX_EDGE = 0.035  # metres: every surface point is within ~2.5 cm of a mesh vertex


def prepare_root(root: str | Path, *, overwrite: bool) -> Path:
    """Create ``root``; refuse (or with ``overwrite``, remove) dataset files already there. Other files stay."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(f"dataset root {root} exists and is not a folder")
    present = [name for name in DATASET_ENTRIES if (root / name).exists()]
    if present and not overwrite:
        raise FileExistsError(f"{root} already holds dataset files {present}; pass overwrite=True "
                              "(--overwrite) to replace them")
    for name in present:
        path = root / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    root.mkdir(parents=True, exist_ok=True)
    return root


def release_sdf_values(spec: ObjectSpec, mesh_vertices: np.ndarray, pose: ReferencePose,
                       grid_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact SDF of an object in the release convention of ``rest_object_sdf_256_npy_files``.

    The release frame is ``rest_object_geo = s R (v - m)`` (``pose``: the object's frame-0 pose in its first
    training sequence; ``m`` the vertex mean of ``mesh_vertices``, as loaded). Like mesh_to_sdf's ``mesh_to_voxels``
    (no padding), the grid spans the cube around that mesh's bounding box, side ``max(extents)``, and stores
    distances in units of half that side. Returns ``(values [G, G, G] float32, centroid [3], extents [3])``.
    """
    if grid_dim < 2:
        raise ValueError(f"release_sdf_values: grid_dim must be >= 2, got {grid_dim}")
    rot, scale, mean = np.asarray(pose.rotation, np.float64), float(pose.scale), mesh_vertices.mean(0)
    geo = scale * (mesh_vertices - mean) @ rot.T
    lo, hi = geo.min(0), geo.max(0)
    centroid, extents = (lo + hi) / 2.0, hi - lo
    half = float(extents.max()) / 2.0
    points = grid_points(torch.from_numpy(centroid - half), torch.from_numpy(centroid + half), grid_dim).numpy()
    in_mesh_frame = points.reshape(-1, 3) @ rot / scale + mean  # R^T g / s + m, row-vector form
    metres = scale * spec.sdf(in_mesh_frame)
    return (metres / half).reshape(grid_dim, grid_dim, grid_dim).astype(np.float32), centroid, extents


def write_object_meshes(root: Path, specs: Iterable[ObjectSpec]) -> None:
    """The mesh (OBJ) of every object."""
    (root / MESH_DIR).mkdir(parents=True, exist_ok=True)
    for spec in specs:
        vertices, faces = spec.surface(MESH_MAX_EDGE)
        write_obj(mesh_path(root, spec.name), vertices, faces)


def reference_poses(train: list[Mapping], test: list[Mapping]) -> dict[str, ReferencePose]:
    """Each object's frame-0 pose in its first record, train file first (the release rest frame)."""
    poses: dict[str, ReferencePose] = {}
    for record in [*train, *test]:
        name = str(record["seq_name"]).split("_")[1]
        if name not in poses:
            poses[name] = ReferencePose(np.asarray(record["obj_rot"][0], np.float64),
                                        float(np.asarray(record["obj_scale"]).reshape(-1)[0]), str(record["seq_name"]))
    return poses


def write_release_sdf_files(root: Path, specs: Iterable[ObjectSpec], poses: Mapping[str, ReferencePose], *,
                            sdf_grid_dim: int) -> None:
    """SDF files of every object in the release convention, on the meshes as the library reads them back."""
    for spec in specs:
        vertices = np.asarray(load_object_mesh(root, spec.name).vertices, np.float64)
        values, centroid, extents = release_sdf_values(spec, vertices, poses[spec.name], sdf_grid_dim)
        save_release_sdf_grid(torch.from_numpy(values), centroid, extents, root / SDF_DIR, spec.name,
                              extra={"source": "mamihoi synthetic (analytic SDF of the primitives)",
                                     "reference_sequence": poses[spec.name].seq_name})


def write_object_files(root: Path, specs: Iterable[ObjectSpec], poses: Mapping[str, ReferencePose], *,
                       sdf_grid_dim: int) -> None:
    """Mesh (OBJ) and release-convention SDF grid of every object."""
    specs = list(specs)
    write_object_meshes(root, specs)
    write_release_sdf_files(root, specs, poses, sdf_grid_dim=sdf_grid_dim)


def write_split(root: Path, split: str, records: list[Mapping]) -> Path:
    """``joblib.dump`` of ``{0: record, 1: record, ...}`` to the split's pickle."""
    if split not in ("train", "test"):
        raise ValueError(f"write_split: split must be 'train' or 'test', got {split!r}")
    path = root / (TRAIN_FILE if split == "train" else TEST_FILE)
    return atomic_write(path, lambda f: joblib.dump({i: dict(r) for i, r in enumerate(records)}, f))


def write_annotations(root: Path, seq_name: str, sentence: str, contacts: np.ndarray) -> None:
    """Text json and contact labels of one sequence."""
    (root / TEXT_DIR).mkdir(parents=True, exist_ok=True)
    (root / CONTACT_DIR).mkdir(parents=True, exist_ok=True)
    atomic_write(root / TEXT_DIR / f"{seq_name}.json", json.dumps({seq_name: sentence}))
    atomic_write(root / CONTACT_DIR / f"{seq_name}.npy", lambda f: np.save(f, np.asarray(contacts, dtype=np.float32)))
