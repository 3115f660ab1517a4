"""Writing a generated dataset in the FullBodyManipulation on-disk format (same files, keys, shapes, dtypes).

Layout under ``root``::

    train_diffusion_manip_seq_joints24.p / test_diffusion_manip_seq_joints24.p   joblib {int: record}
    captured_objects/{object}_cleaned_simplified.obj
    rest_object_sdf_256_npy_files/{object}.ply.npy + {object}.ply.json     (grid_dim configurable)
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

from mamihoi.data.fullbody import CONTACT_DIR, MESH_DIR, SDF_DIR, TEST_FILE, TEXT_DIR, TRAIN_FILE
from mamihoi.data.objects import mesh_path
from mamihoi.data.sdf_grid import SDFGrid, grid_points, save_sdf_grid
from mamihoi.data.synthetic.objects import ObjectSpec, write_obj

__all__ = ["DATASET_ENTRIES", "prepare_root", "write_object_files", "object_sdf_grid", "write_split",
           "write_annotations", "MESH_MAX_EDGE"]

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


def object_sdf_grid(spec: ObjectSpec, vertices: np.ndarray, grid_dim: int, *, padding: float = 0.1) -> SDFGrid:
    """Exact (analytic union-of-primitives) SDF of the rest object on the grid layout of
    :func:`mamihoi.data.sdf_grid.compute_sdf_grid`: a cube centred on the mesh's bounding box, side
    ``max extent * (1 + 2 padding)``, values indexed (x, y, z), negative inside."""
    if grid_dim < 2:
        raise ValueError(f"object_sdf_grid: grid_dim must be >= 2, got {grid_dim}")
    lo, hi = vertices.min(0), vertices.max(0)
    centre, side = (lo + hi) / 2.0, float((hi - lo).max()) * (1.0 + 2.0 * padding)
    bmin, bmax = torch.from_numpy(centre - side / 2.0), torch.from_numpy(centre + side / 2.0)
    points = grid_points(bmin, bmax, grid_dim).numpy()
    values = spec.sdf(points.reshape(-1, 3)).reshape(grid_dim, grid_dim, grid_dim)
    return SDFGrid(torch.from_numpy(values.astype(np.float32)), bmin.float(), bmax.float())


def write_object_files(root: Path, specs: Iterable[ObjectSpec], *, sdf_grid_dim: int) -> None:
    """Mesh (OBJ) and SDF grid of every object."""
    (root / MESH_DIR).mkdir(parents=True, exist_ok=True)
    for spec in specs:
        vertices, faces = spec.surface(MESH_MAX_EDGE)
        write_obj(mesh_path(root, spec.name), vertices, faces)
        # The grid is built on the vertices as written (6 decimals), like a reader would see them.
        written = np.round(vertices, 6)
        save_sdf_grid(object_sdf_grid(spec, written, sdf_grid_dim), root / SDF_DIR, spec.name,
                      extra={"source": "mamihoi synthetic (analytic SDF of the primitives)"})


def write_split(root: Path, split: str, records: list[Mapping]) -> Path:
    """``joblib.dump`` of ``{0: record, 1: record, ...}`` to the split's pickle."""
    if split not in ("train", "test"):
        raise ValueError(f"write_split: split must be 'train' or 'test', got {split!r}")
    path = root / (TRAIN_FILE if split == "train" else TEST_FILE)
    joblib.dump({i: dict(r) for i, r in enumerate(records)}, path)
    return path


def write_annotations(root: Path, seq_name: str, sentence: str, contacts: np.ndarray) -> None:
    """Text json and contact labels of one sequence."""
    (root / TEXT_DIR).mkdir(parents=True, exist_ok=True)
    (root / CONTACT_DIR).mkdir(parents=True, exist_ok=True)
    (root / TEXT_DIR / f"{seq_name}.json").write_text(json.dumps({seq_name: sentence}))
    np.save(root / CONTACT_DIR / f"{seq_name}.npy", np.asarray(contacts, dtype=np.float32))
