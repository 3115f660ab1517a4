"""Primitive solids: closed, outward-wound gridded meshes whose exact SDF matches trimesh's."""

import numpy as np
import pytest
import trimesh

from mamihoi.synthetic.primitives import Box, Cylinder, rotation_xyz

PRIMITIVES = [
    Box((0.1, -0.2, 0.3), (0.6, 0.45, 0.55)),
    Box((0.0, 0.1, 0.5), (0.05, 0.03, 0.7), rotation_xyz(0.3, -0.2, 1.1)),
    Cylinder(0.05, 0.0, 0.0, 0.55, 0.17),
    Cylinder(0.0, 0.0, 0.03, 1.45, 0.015),
]


@pytest.mark.parametrize("prim", PRIMITIVES, ids=lambda p: type(p).__name__)
def test_surface_is_closed_and_outward(prim):
    v, f = prim.surface(0.05)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    edges = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=-1)
    assert edges.max() <= 0.05 * np.sqrt(2) + 1e-9  # grid cells split along a diagonal


def test_box_volume_is_exact():
    box = PRIMITIVES[0]
    mesh = trimesh.Trimesh(*box.surface(0.05), process=False)
    assert mesh.volume == pytest.approx(0.6 * 0.45 * 0.55, rel=1e-9)


@pytest.mark.parametrize("prim", PRIMITIVES, ids=lambda p: type(p).__name__)
def test_sdf_matches_trimesh(prim):
    mesh = trimesh.Trimesh(*prim.surface(0.05), process=False)
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    points = rng.uniform(lo - 0.05, hi + 0.05, size=(300, 3))
    reference = -trimesh.proximity.signed_distance(mesh, points)  # trimesh: positive inside
    # Exact for boxes; cylinders differ from their polygon mesh by less than 0.5 mm by construction.
    np.testing.assert_allclose(prim.sdf(points), reference, atol=5e-4)


def test_invalid_sizes_raise():
    with pytest.raises(ValueError, match="positive sizes"):
        Box((0, 0, 0), (0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="z1 > z0"):
        Cylinder(0, 0, 1.0, 0.5, 0.1)
