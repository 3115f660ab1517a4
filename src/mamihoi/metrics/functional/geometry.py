"""Object-frame geometry for the interaction metrics: world -> rest frame, nearest-vertex distances.

A world point of an object is ``p = c + R (s (v_rest - m))`` (``c`` COM, ``R`` rest -> frame rotation, ``s`` scale,
``m`` rest vertex mean), so ``v_rest = R^T (p - c) / s + m``. Distances are computed in the rest frame and scaled
back by ``s``: the object's vertices never have to be posed per frame.
"""

from __future__ import annotations

import torch
from torch import Tensor

DEFAULT_CHUNK_ELEMENTS = 1 << 23  # pairwise distances held in memory at once (~32 MB in fp32)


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
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
) -> Tensor:
    """Distance from each point to its nearest vertex, per batch element, chunked over batch and points.

    The nearest vertex is found with one batched matrix multiply per chunk (``|y|^2 - 2 x.y``, the ``|x|^2``
    term does not change the argmin); the distance to that vertex is then computed directly, so the result is
    exact to float rounding even very close to a vertex.

    Args:
        points: ``[B, N, 3]``.
        vertices: ``[B, V, 3]`` (padded).
        vertex_mask: ``[B, V]`` bool, True on real vertices; ``None`` means all are real.

    Returns:
        ``[B, N]`` distances (same units as the inputs).
    """
    batch, count, _ = points.shape
    num_vertices = vertices.shape[1]
    if num_vertices == 0:
        raise ValueError("vertices: the object has no vertices")
    out = points.new_empty(batch, count)
    if count == 0 or batch == 0:
        return out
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
            nearest = torch.baddbmm(bias, chunk, verts_t, alpha=-2.0).argmin(dim=-1)  # [b, n]
            picked = torch.gather(verts, 1, nearest[..., None].expand(-1, -1, 3))
            out[b0 : b0 + b_step, n0 : n0 + n_step] = torch.linalg.vector_norm(chunk - picked, dim=-1)
    return out
