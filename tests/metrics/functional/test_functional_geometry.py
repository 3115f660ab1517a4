"""World -> rest frame mapping and the chunked nearest-vertex distance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.metrics.functional import nearest_vertex_distance, world_to_object


def _pose(batch: int = 2, frames: int = 3):
    torch.manual_seed(0)
    rot = axis_angle_to_matrix(torch.randn(batch, frames, 3, dtype=torch.float64))
    com = torch.randn(batch, frames, 3, dtype=torch.float64)
    scale = torch.tensor([0.7, 1.3], dtype=torch.float64)[:batch]
    mean = torch.randn(batch, 3, dtype=torch.float64)
    return rot, com, scale, mean


def test_world_to_object_inverts_the_object_pose() -> None:
    rot, com, scale, mean = _pose()
    rest = torch.randn(2, 3, 5, 3, dtype=torch.float64)
    # p = c + R s (v - m), row vectors
    world = com[:, :, None] + scale[:, None, None, None] * (rest - mean[:, None, None]) @ rot.transpose(-1, -2)
    back = world_to_object(world, com, rot, scale, vertex_mean=mean)
    torch.testing.assert_close(back, rest)
    centred = world_to_object(world, com, rot, scale)
    torch.testing.assert_close(centred, rest - mean[:, None, None])


def test_released_rotation_bug_applies_r_instead_of_r_transpose() -> None:
    rot, com, scale, mean = _pose()
    world = torch.randn(2, 3, 4, 3, dtype=torch.float64)
    buggy = world_to_object(world, com, rot, scale, vertex_mean=mean, released_rotation_bug=True)
    expected = torch.einsum("btij,btnj->btni", rot, world - com[:, :, None]) / scale[:, None, None, None]
    torch.testing.assert_close(buggy, expected + mean[:, None, None])
    correct = world_to_object(world, com, rot, scale, vertex_mean=mean)
    assert not torch.allclose(buggy, correct)


@pytest.mark.parametrize(
    ("backend", "chunk_elements", "grouped"),
    [("brute", 7, False), ("brute", 64, True), ("brute", 1 << 20, False), ("kdtree", 0, False), ("kdtree", 0, True)],
)
def test_nearest_vertex_distance_matches_numpy_with_padding(backend: str, chunk_elements: int, grouped: bool) -> None:
    rng = np.random.default_rng(1)
    points = rng.normal(size=(3, 11, 3))
    vertices = rng.normal(size=(3, 9, 3))
    counts = [9, 4, 6]
    mask = np.arange(9)[None, :] < np.array(counts)[:, None]
    if grouped:  # elements 0 and 2 share an object
        vertices[2], counts[2] = vertices[0], counts[0]
        mask[2] = mask[0]
    vertices[~mask] = 0.0  # padding at the origin must never be the nearest vertex
    expected = np.stack(
        [np.linalg.norm(points[b][:, None] - vertices[b, : counts[b]][None], axis=-1).min(1) for b in range(3)]
    )
    groups = torch.tensor([0, 1, 0]) if grouped else None
    got = nearest_vertex_distance(
        torch.from_numpy(points), torch.from_numpy(vertices), torch.from_numpy(mask), groups=groups,
        backend=backend, chunk_elements=max(chunk_elements, 1),
    )
    # a 3-term norm of coordinate differences (rounding relative to the coordinates) against NumPy's
    assert_rounding_close(got, expected, n=4, scale=float(np.abs(points).max() + np.abs(vertices).max()))


@pytest.mark.parametrize("backend", ["brute", "kdtree"])
def test_nearest_vertex_distance_is_exact_close_to_a_vertex(backend: str) -> None:
    # coordinates ~1 m away from the origin, offsets of micrometres: matrix-multiply distances alone would be
    # off by ~1e-4 m in fp32; the recomputation keeps them exact
    far = 1.0 + torch.rand(1, 40, 3) + 0.1  # > 25 vertices: cdist switches to matrix-multiply mode
    vertices = torch.cat([torch.tensor([[[1.0, 1.0, 1.0]]]), far], dim=1)
    points = torch.tensor([[[1.0, 1.0, 1.0 + 3e-6], [1.0, 1.0 + 1e-3, 1.0]]])
    got = nearest_vertex_distance(points, vertices, backend=backend)
    exact = torch.linalg.vector_norm(points.double() - vertices[:, :1].double(), dim=-1)  # the fp32 inputs
    assert_rounding_close(got.double(), exact, n=4, dtype=torch.float32)  # relative to the distance itself
    plain = torch.cdist(points, vertices, compute_mode="use_mm_for_euclid_dist").amin(dim=-1)
    assert (plain.double() - exact).abs().max() > 100 * (got.double() - exact).abs().max()


def test_auto_backend_agrees_with_brute_force_and_rejects_unknown_names() -> None:
    torch.manual_seed(0)
    points, vertices = torch.randn(2, 50, 3), torch.randn(2, 30, 3)
    torch.testing.assert_close(
        nearest_vertex_distance(points, vertices), nearest_vertex_distance(points, vertices, backend="brute")
    )
    with pytest.raises(ValueError, match="backend"):
        nearest_vertex_distance(points, vertices, backend="faiss")  # type: ignore[arg-type]


@pytest.mark.parametrize("backend", ["brute", "kdtree"])
def test_max_distance_turns_far_points_into_inf(backend: str) -> None:
    torch.manual_seed(1)
    points, vertices = torch.randn(2, 40, 3, dtype=torch.float64), torch.randn(2, 30, 3, dtype=torch.float64)
    exact = nearest_vertex_distance(points, vertices, backend="brute")
    bound = torch.tensor([0.3, 0.5], dtype=torch.float64)
    got = nearest_vertex_distance(points, vertices, max_distance=bound, backend=backend)
    near = exact < bound[:, None]
    assert near.any() and (~near).any()
    torch.testing.assert_close(got[near], exact[near])
    assert torch.isinf(got[~near]).all()
