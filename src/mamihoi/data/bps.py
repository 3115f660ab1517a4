"""Basis Point Set (BPS) encoding of object geometry.

A fixed set of ``n = 1024`` basis points, uniform inside a ball of radius 1 m (seed :data:`BPS_SEED`), is
placed at the object's centre ``c`` (its vertex mean). The feature of basis point ``b`` is the offset from it to
the nearest target point of the object: ``offset(b) = nearest(c + b) - (c + b)``, metres, ``[n, 3]``.

Two targets (:func:`bps_target_points`):

* ``"vertices"``: the mesh vertices, as the release does (lijiaman/chois_release ``manip/data/cano_traj_dataset.py``,
  ``compute_object_geo_bps``: ``bps_torch.encode(x=obj_verts, feature_type=['deltas'])`` on the posed vertices).
  The default of the paper configs.
* ``"surface"``: a dense, seeded sample of the mesh surface plus its vertices (ours): 4000 area-uniform samples by
  default (:data:`SURFACE_SAMPLES`). Measured on synthetic training windows against a 300k-sample surface, the
  nearest-sample distance exceeds the true surface distance by 0.10 mm on average (99th percentile 1.5 mm);
  10000 samples give 0.07 mm / 0.9 mm for a 1.4x slower cache build (``benchmarks/bench_data.py`` reports both).
  On coarse meshes the nearest vertex can be much farther than the nearest surface point, so this target
  describes the shape better; it is not what the paper's models saw.

For many poses of the same object (one per training window), :func:`bps_offsets_posed` uses that the posed
object is a similarity transform ``q = s R v + t`` of its rest mesh: it queries ONE k-d tree of the rest-frame
sample with the basis points mapped into the rest frame, ``v_b = R^T (c + b - t) / s``, and maps the offsets back,
``offset = s R (nearest_rest(v_b) - v_b)``. Nearest neighbours are preserved by similarity transforms, so this
equals posing the sample and querying directly (tested), at the cost of one vectorised query per object.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Union

import numpy as np
import torch
from scipy.spatial import cKDTree

from mamihoi.format.bps_basis import BPS_NUM_POINTS, BPS_RADIUS, BPS_SEED, basis_points, load_basis

__all__ = [
    "BPS_SEED", "BPS_NUM_POINTS", "BPS_RADIUS", "SURFACE_SAMPLES", "BPS_TARGETS", "basis_points",
    "dense_surface_sample", "bps_target_points", "load_basis",
    "bps_offsets", "bps_offsets_posed", "RestFrameBPS",
]

SURFACE_SAMPLES = 4000
KD_LEAFSIZE = 64  # exact either way; up to 1.5x faster queries than scipy's 16 on thin and round objects

ArrayLike = Union[np.ndarray, torch.Tensor]
BPSTarget = Literal["vertices", "surface"]
BPS_TARGETS: tuple[str, ...] = ("vertices", "surface")


def dense_surface_sample(mesh, count: int = SURFACE_SAMPLES, *, seed: int = 0) -> np.ndarray:
    """``[count + V, 3]`` float64: ``count`` area-uniform surface samples (seeded) followed by the vertices."""
    import trimesh

    if count < 0:
        raise ValueError(f"dense_surface_sample: the sample count (surface_samples) must be >= 0, got {count}")
    samples = trimesh.sample.sample_surface(mesh, count, seed=seed)[0]
    return np.concatenate([np.asarray(samples, np.float64), np.asarray(mesh.vertices, np.float64)], axis=0)


def bps_target_points(mesh, target: BPSTarget = "vertices", *, surface_samples: int = SURFACE_SAMPLES) -> np.ndarray:
    """The points BPS offsets point to, ``[M, 3]`` float64 in the mesh's frame: its vertices (``"vertices"``) or
    :func:`dense_surface_sample` (``"surface"``, ``surface_samples`` samples plus the vertices)."""
    if target == "vertices":
        return np.asarray(mesh.vertices, np.float64)
    if target == "surface":
        return dense_surface_sample(mesh, surface_samples)
    raise ValueError(f"bps_target must be one of {BPS_TARGETS}, got {target!r}")


def _as_points(surface, name: str = "surface", surface_samples: int = SURFACE_SAMPLES) -> np.ndarray:
    if hasattr(surface, "faces") and hasattr(surface, "vertices"):
        return dense_surface_sample(surface, surface_samples)
    pts = surface.detach().cpu().double().numpy() if isinstance(surface, torch.Tensor) else np.asarray(surface,
                                                                                                          np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{name}: expected a trimesh mesh or points [M, 3] with M >= 1, got shape {list(pts.shape)}")
    return pts


def _np(x: ArrayLike, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    a = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, np.float64)
    if a.shape[a.ndim - len(shape_tail):] != shape_tail or a.ndim < len(shape_tail):
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, shape_tail))}], got {list(a.shape)}")
    return a


def bps_offsets(
    surface, basis: ArrayLike, centre: ArrayLike, *, workers: int = 1, surface_samples: int = SURFACE_SAMPLES
) -> torch.Tensor:
    """Nearest surface point minus basis point, for one posed object.

    Args:
        surface: a trimesh mesh (densely sampled with :func:`dense_surface_sample`) or points ``[M, 3]``, metres.
        basis: ``[n, 3]`` basis points relative to the centre (:func:`basis_points`).
        centre: ``[3]`` where the basis is placed (the object's vertex mean), same frame as ``surface``.
        workers: threads for the k-d tree query (-1: all cores).
        surface_samples: area-uniform samples added to the vertices when ``surface`` is a mesh.

    Returns:
        ``[n, 3]`` float32 offsets, metres.
    """
    points = _as_points(surface, surface_samples=surface_samples)
    b = _np(basis, (3,), "basis").reshape(-1, 3)
    c = _np(centre, (3,), "centre").reshape(3)
    query = b + c
    _, idx = cKDTree(points, leafsize=KD_LEAFSIZE).query(query, workers=workers)
    return torch.from_numpy(points[idx] - query).float()


class RestFrameBPS:
    """BPS of many poses of one object from one k-d tree of its rest-frame surface sample.

    Args:
        rest_surface: the rest mesh (sampled with :func:`dense_surface_sample`) or rest points ``[M, 3]``.
        workers: threads for the k-d tree query (-1: all cores).
        surface_samples: area-uniform samples added to the vertices when ``rest_surface`` is a mesh.
        leafsize: points per k-d tree leaf; a speed setting only (queries are exact for every value).
        chunk_windows: windows per query call (bounds memory: ``chunk * n * 3`` doubles).
        eps: approximate search (``cKDTree.query(eps=...)``): the returned point is at most ``1 + eps`` times
            farther than the nearest. 0 (default) is exact. Exact queries deep inside round objects (spheres,
            cylinders) are the slow case, since many surface points are almost equidistant there.
    """

    def __init__(
        self, rest_surface, *, workers: int = -1, chunk_windows: int = 2048, eps: float = 0.0,
        surface_samples: int = SURFACE_SAMPLES, leafsize: int = KD_LEAFSIZE,
    ) -> None:
        if eps < 0:
            raise ValueError(f"eps: must be >= 0, got {eps}")
        if leafsize < 1:
            raise ValueError(f"leafsize: must be >= 1, got {leafsize}")
        self.points = _as_points(rest_surface, "rest_surface", surface_samples)
        self.tree = cKDTree(self.points, leafsize=leafsize)
        self.workers = workers
        self.chunk_windows = chunk_windows
        self.eps = eps

    def posed(
        self,
        basis: ArrayLike,
        rotation: ArrayLike,
        translation: ArrayLike,
        centre: ArrayLike,
        scale: ArrayLike | None = None,
    ) -> torch.Tensor:
        """Offsets for W poses ``q = s R v + t`` of the object.

        Args:
            basis: ``[n, 3]`` basis relative to the centre.
            rotation: ``[W, 3, 3]`` rest -> posed rotations R.
            translation: ``[W, 3]`` translations t, metres.
            centre: ``[W, 3]`` basis centres in the posed frame (normally ``s R m + t``, m the rest vertex mean).
            scale: ``[W]`` uniform scales s (default 1).

        Returns:
            ``[W, n, 3]`` float32 offsets in the posed frame, metres.
        """
        b = _np(basis, (3,), "basis").reshape(-1, 3)
        rot = _np(rotation, (3, 3), "rotation").reshape(-1, 3, 3)
        w = len(rot)
        t = _np(translation, (3,), "translation").reshape(-1, 3)
        c = _np(centre, (3,), "centre").reshape(-1, 3)
        s = np.ones(w) if scale is None else np.asarray(
            scale.detach().cpu() if isinstance(scale, torch.Tensor) else scale, np.float64).reshape(-1)
        for name, arr in (("translation", t), ("centre", c), ("scale", s)):
            if len(arr) != w:
                raise ValueError(f"{name}: expected {w} rows (one per rotation), got {len(arr)}")
        if (s <= 0).any():
            raise ValueError(f"scale: must be positive, got min {s.min()}")
        out = np.empty((w, len(b), 3), np.float32)
        for start in range(0, w, self.chunk_windows):
            sl = slice(start, start + self.chunk_windows)
            # Row-vector form: R^T x == x @ R and R x == x @ R^T.
            v_b = ((c[sl, None, :] + b[None] - t[sl, None, :]) @ rot[sl]) / s[sl, None, None]
            _, idx = self.tree.query(v_b.reshape(-1, 3), eps=self.eps, workers=self.workers)
            nearest = self.points[idx].reshape(v_b.shape)
            out[sl] = (s[sl, None, None] * ((nearest - v_b) @ rot[sl].transpose(0, 2, 1))).astype(np.float32)
        return torch.from_numpy(out)


def bps_offsets_posed(
    rest_surface,
    basis: ArrayLike,
    rotation: ArrayLike,
    translation: ArrayLike,
    centre: ArrayLike,
    scale: ArrayLike | None = None,
    *,
    workers: int = -1,
    eps: float = 0.0,
    surface_samples: int = SURFACE_SAMPLES,
) -> torch.Tensor:
    """Functional form of :meth:`RestFrameBPS.posed` (builds the tree once). Returns ``[W, n, 3]``."""
    bps = RestFrameBPS(rest_surface, workers=workers, eps=eps, surface_samples=surface_samples)
    return bps.posed(basis, rotation, translation, centre, scale)
