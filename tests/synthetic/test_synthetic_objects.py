"""The object catalogue: watertight, disjoint parts, on the floor, grasps on the surface, dense vertices."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mamihoi.data.objects import load_object_mesh, mesh_path
from mamihoi.synthetic.objects import CATALOG, get_object, object_names, write_obj

NAMES = object_names()


def test_catalogue_has_named_categories():
    assert len(NAMES) >= 6
    assert {"largebox", "smallbox", "largetable", "woodchair", "trashcan", "floorlamp"} <= set(NAMES)
    with pytest.raises(KeyError, match="unknown synthetic object"):
        get_object("vacuum")


@pytest.mark.parametrize("name", NAMES)
def test_mesh_bodies_are_watertight_and_on_the_floor(name):
    spec = CATALOG[name]
    v, f = spec.surface()
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == len(spec.parts) and all(b.is_watertight and b.volume > 0 for b in bodies)
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert spec.bounds()[0, 2] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_parts_are_disjoint_so_the_union_sdf_is_exact(name):
    spec = CATALOG[name]
    lo, hi = spec.bounds()
    points = np.random.default_rng(1).uniform(lo, hi, size=(20000, 3))
    inside_count = np.stack([p.sdf(points) < 0 for p in spec.parts]).sum(0)
    assert inside_count.max() <= 1


@pytest.mark.parametrize("name", NAMES)
def test_grasps_lie_on_the_surface(name):
    spec = CATALOG[name]
    eps = 1e-4
    for action in spec.actions:
        g = spec.grasp(action)
        np.testing.assert_allclose(spec.sdf(g.points), 0.0, atol=1e-9)
        # Outward normals: the SDF grows along them; finger directions are tangent.
        assert np.all(spec.sdf(g.points + eps * g.normals) > 0.5 * eps)
        np.testing.assert_allclose(np.sum(g.normals * g.fingers, axis=1), 0.0, atol=1e-9)
        assert g.points[0, 0] > g.points[1, 0]  # the left hand works on the +x side


@pytest.mark.parametrize("name", ["largetable", "trashcan"])
def test_every_surface_point_is_near_a_vertex(name):
    v, f = CATALOG[name].surface()
    samples, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 3000, seed=0)
    distance, _ = cKDTree(v).query(samples)
    assert distance.max() < 0.03


def test_obj_round_trip(tmp_path):
    spec = CATALOG["woodchair"]
    v, f = spec.surface()
    path = mesh_path(tmp_path, spec.name)
    path.parent.mkdir(parents=True)
    write_obj(path, v, f)
    mesh = load_object_mesh(tmp_path, spec.name)
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.vertices, v, atol=1e-6)
    np.testing.assert_array_equal(mesh.faces, f)
