"""Object-frame geometry for the interaction metrics: world -> rest frame, nearest-vertex distances.

A world point of an object is ``p = c + R (s (v_rest - m))`` (``c`` COM, ``R`` rest -> frame rotation, ``s`` scale,
``m`` rest vertex mean), so ``v_rest = R^T (p - c) / s + m``. Distances are computed in the rest frame and scaled
back by ``s``: the object's vertices never have to be posed per frame.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from torch import Tensor

DEFAULT_CHUNK_ELEMENTS = 1 << 23  # pairwise distances held in memory at once (~32 MB in fp32)
NearestBackend = Literal["auto", "kdtree", "brute"]


def world_to_object(
    points: Tensor,
    object_com: Tensor,
    object_rot: Tensor,
    object_scale: Tensor,
    *,
    vertex_mean: Tensor | None = None,
    released_rotation_bug: bool = False,
) -> Tensor:
    """Map world points into the object's rest frame.

    Args:
        points: ``[B, T, N, 3]`` world points, metres.
        object_com: ``[B, T, 3]`` object centre of mass.
        object_rot: ``[B, T, 3, 3]`` rest -> frame rotation R.
        object_scale: ``[B]`` object scale s.
        vertex_mean: ``[B, 3]`` rest vertex mean m; ``None`` returns centred rest coordinates ``v_rest - m``.
        released_rotation_bug: apply ``R (p - c)`` as the paper's released code does, instead of the correct
            ``R^T (p - c)``; only for matching published numbers.

    Returns:
        ``[B, T, N, 3]`` rest-frame points (unscaled object units).
    """
    rel = points - object_com[:, :, None, :]
    # rel @ R is R^T rel for row vectors; rel @ R^T is R rel
    rot = object_rot.transpose(-1, -2) if released_rotation_bug else object_rot
    local = (rel @ rot) / object_scale[:, None, None, None]
    if vertex_mean is not None:
        local = local + vertex_mean[:, None, None, :]
    return local


def nearest_vertex_distance(
    points: Tensor,
    vertices: Tensor,
    vertex_mask: Tensor | None = None,
    *,
    groups: Tensor | None = None,
    max_distance: Tensor | float | None = None,
    backend: NearestBackend = "auto",
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> Tensor:
    """Exact distance from each point to its nearest vertex of the same batch element.

    Two exact backends: ``"kdtree"`` (scipy's cKDTree, one tree per distinct vertex set; the fast choice on
    the CPU, O(log V) per point) and ``"brute"`` (batched matrix multiplies in chunks, the choice on GPUs).
    ``"auto"`` picks the k-d tree for CPU tensors and brute force otherwise.

    Args:
        points: ``[B, N, 3]``.
        vertices: ``[B, V, 3]`` (padded).
        vertex_mask: ``[B, V]`` bool, True on real vertices; ``None`` means all are real.
        groups: ``[B]`` integer ids; batch elements with the same id must have the same vertices (e.g. the
            object index). Lets the k-d tree backend build one tree per object instead of one per element.
        max_distance: a float or ``[B]``; distances at or beyond it come back as ``inf`` (the k-d tree then
            prunes its search, much faster when only "closer than a threshold?" matters). ``None``: all exact.
        backend: ``"auto"``, ``"kdtree"`` or ``"brute"``.
        chunk_elements: pairwise distances held in memory at once (brute force).

    Returns:
        ``[B, N]`` distances (same units and dtype as the inputs).
    """
    if backend not in ("auto", "kdtree", "brute"):
        raise ValueError(f"backend: expected 'auto', 'kdtree' or 'brute', got {backend!r}")
    if vertices.shape[1] == 0:
        raise ValueError("vertices: the object has no vertices")
    if vertex_mask is not None and bool((vertex_mask.sum(dim=1) == 0).any()):
        raise ValueError("vertex_mask: a batch element has no real vertex")
    if points.shape[0] == 0 or points.shape[1] == 0:
        return points.new_empty(points.shape[:2])
    bound = None
    if max_distance is not None:
        bound = torch.as_tensor(max_distance, dtype=torch.float64).expand(points.shape[0]).detach().cpu()
    if backend == "kdtree" or (backend == "auto" and points.device.type == "cpu"):
        return _kdtree_distance(points, vertices, vertex_mask, groups, bound)
    out = _brute_distance(points, vertices, vertex_mask, chunk_elements)
    if bound is not None:
        out = out.masked_fill(out >= bound.to(out)[:, None], float("inf"))
    return out


def _kdtree_distance(
    points: Tensor, vertices: Tensor, vertex_mask: Tensor | None, groups: Tensor | None, bound: Tensor | None
) -> Tensor:
    from scipy.spatial import cKDTree

    ids = torch.arange(points.shape[0]) if groups is None else groups.detach().cpu()
    query = points.detach().cpu().double().numpy()
    verts = vertices.detach().cpu().double().numpy()
    mask = None if vertex_mask is None else vertex_mask.detach().cpu().numpy()
    limit = None if bound is None else bound.numpy()
    out = np.empty(query.shape[:2])
    workers = max(1, torch.get_num_threads())
    for group in torch.unique(ids).tolist():  # one tree per distinct object
        rows = (ids == group).nonzero().flatten().numpy()
        first = rows[0]
        tree = cKDTree(verts[first] if mask is None else verts[first][mask[first]])
        upper = np.inf if limit is None else float(limit[rows].max())
        found = tree.query(query[rows].reshape(-1, 3), workers=workers, distance_upper_bound=upper)[0]
        out[rows] = found.reshape(len(rows), -1)
    if limit is not None:
        out[out >= limit[:, None]] = np.inf
    return torch.from_numpy(out).to(device=points.device, dtype=points.dtype)


def _brute_distance(points: Tensor, vertices: Tensor, vertex_mask: Tensor | None, chunk_elements: int) -> Tensor:
    # argmin of |y|^2 - 2 x.y (|x|^2 does not change it) by one batched matmul per chunk, then the distance
    # to the chosen vertex directly, which stays exact to rounding even very close to a vertex
    batch, count, _ = points.shape
    num_vertices = vertices.shape[1]
    out = points.new_empty(batch, count)
    squared = (vertices * vertices).sum(dim=-1)  # [B, V]
    if vertex_mask is not None:
        squared = squared.masked_fill(~vertex_mask, float("inf"))
    b_step = max(1, min(batch, chunk_elements // max(1, count * num_vertices)))
    n_step = max(1, min(count, chunk_elements // max(1, b_step * num_vertices)))
    for b0 in range(0, batch, b_step):
        verts = vertices[b0 : b0 + b_step]
        verts_t = verts.transpose(1, 2)
        bias = squared[b0 : b0 + b_step, None, :]
        for n0 in range(0, count, n_step):
            chunk = points[b0 : b0 + b_step, n0 : n0 + n_step]
            nearest = torch.baddbmm(bias, chunk, verts_t, alpha=-2.0).min(dim=-1).indices  # [b, n]
            picked = torch.gather(verts, 1, nearest[..., None].expand(-1, -1, 3))
            out[b0 : b0 + b_step, n0 : n0 + n_step] = torch.linalg.vector_norm(chunk - picked, dim=-1)
    return out
