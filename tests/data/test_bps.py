import numpy as np
import pytest
import torch
import trimesh

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.data.bps import (RestFrameBPS, basis_points, bps_offsets, bps_offsets_posed,
                              dense_surface_sample)


def test_basis_points_deterministic_and_in_ball():
    b = basis_points()
    assert b.shape == (1024, 3) and b.dtype == torch.float32
    assert torch.equal(b, basis_points())
    assert not torch.equal(b, basis_points(seed=1))
    r = b.norm(dim=-1)
    assert r.max() <= 1.0 + 1e-6
    # uniform in volume: fraction inside radius 0.5 is 1/8
    assert abs((r < 0.5).float().mean().item() - 0.125) < 0.03
    assert basis_points(16, radius=0.1).norm(dim=-1).max() <= 0.1 + 1e-7


def test_dense_sample_contains_vertices_and_is_seeded():
    mesh = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    s = dense_surface_sample(mesh, 500)
    assert s.shape == (508, 3) and np.allclose(s[500:], mesh.vertices)
    assert np.array_equal(s, dense_surface_sample(mesh, 500))


def test_offsets_match_brute_force():
    g = torch.Generator().manual_seed(0)
    surface = torch.randn(700, 3, generator=g, dtype=torch.float64) * 0.3
    basis = basis_points(128)
    centre = torch.tensor([0.1, -0.2, 0.3])
    got = bps_offsets(surface, basis, centre)
    query = (basis + centre).double()
    nearest = surface[torch.cdist(query, surface).argmin(dim=1)]
    # float32 offsets against float64: differences of coordinates, rounded relative to the coordinates
    scale = max(query.abs().max().item(), surface.abs().max().item())
    assert_rounding_close(got.double(), nearest - query, n=3, dtype=torch.float32, scale=scale)
    # a mesh works too (dense sample)
    mesh = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    off = bps_offsets(mesh, basis, mesh.vertices.mean(0))
    assert off.shape == (128, 3)
    with pytest.raises(ValueError, match="surface"):
        bps_offsets(np.zeros((5, 2)), basis, centre)


def test_rest_frame_trick_equals_direct_posing():
    mesh = trimesh.creation.cylinder(radius=0.15, height=0.5, sections=10)
    rest = dense_surface_sample(mesh, 800)
    basis = basis_points(64)
    g = torch.Generator().manual_seed(1)
    W = 6
    rot = axis_angle_to_matrix(torch.randn(W, 3, generator=g, dtype=torch.float64))
    trans = torch.randn(W, 3, generator=g, dtype=torch.float64)
    scale = torch.rand(W, generator=g, dtype=torch.float64) + 0.5
    m = torch.from_numpy(np.asarray(mesh.vertices)).mean(0)
    centre = scale[:, None] * (rot @ m) + trans
    got = bps_offsets_posed(rest, basis, rot, trans, centre, scale)
    assert got.shape == (W, 64, 3)
    for w in range(W):
        posed = scale[w] * torch.from_numpy(rest) @ rot[w].T + trans[w]
        direct = bps_offsets(posed, basis, centre[w])
        # float32 offsets, posed another way: basis into the rest frame (3-term rotations, scale) and back
        scale_w = max(posed.abs().max().item(), centre[w].abs().max().item())
        assert_rounding_close(got[w], direct, n=3 + 3 + 3 + 2, scale=scale_w)
    # chunking does not change the answer
    chunked = RestFrameBPS(rest, chunk_windows=4).posed(basis, rot, trans, centre, scale)
    assert torch.equal(chunked, got)
    with pytest.raises(ValueError, match="translation"):
        bps_offsets_posed(rest, basis, rot, trans[:2], centre)


def test_leaf_size_is_speed_only_and_sample_count_is_used():
    mesh = trimesh.creation.cylinder(radius=0.1, height=1.2, sections=24)  # thin: many near-equidistant points
    basis = basis_points(256)
    rot = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.7], [0.3, -0.2, 2.0]], dtype=torch.float64))
    m = torch.from_numpy(np.asarray(mesh.vertices)).mean(0)
    centre = rot @ m  # translation 0
    results = [RestFrameBPS(mesh, leafsize=leaf, surface_samples=1500).posed(basis, rot, torch.zeros(2, 3), centre)
               for leaf in (1, 16, 64, 512)]
    assert all(torch.equal(r, results[0]) for r in results[1:])
    assert len(RestFrameBPS(mesh, surface_samples=1500).points) == 1500 + len(mesh.vertices)
    assert len(RestFrameBPS(mesh, surface_samples=0).points) == len(mesh.vertices)
    with pytest.raises(ValueError, match="leafsize"):
        RestFrameBPS(mesh, leafsize=0)
    with pytest.raises(ValueError, match="surface_samples"):
        RestFrameBPS(mesh, surface_samples=-1)


def test_posed_many_windows_equal_one_window_at_a_time():
    """The vectorised path over 200 windows gives each window's own offsets (a few windows posed alone agree);
    its speed is measured in benchmarks/bench_test_timings.py."""
    mesh = trimesh.creation.box(extents=(0.6, 0.4, 0.8))
    bps = RestFrameBPS(mesh)
    W = 200
    gen = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(torch.randn(W, 3, generator=gen))
    trans, centre = torch.randn(W, 3, generator=gen), torch.randn(W, 3, generator=gen) * 0.1
    out = bps.posed(basis_points(), rot, trans, centre)
    assert out.shape == (W, 1024, 3) and torch.isfinite(out).all()
    for w in (0, 77, 199):
        alone = bps.posed(basis_points(), rot[w:w + 1], trans[w:w + 1], centre[w:w + 1])
        torch.testing.assert_close(out[w:w + 1], alone)
    assert not torch.allclose(out[0], out[77])
