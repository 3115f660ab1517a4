import numpy as np
import pytest
import torch
import trimesh

import mamihoi.data.objects as objects
from mamihoi.data.cache import module_sources
from mamihoi.data.objects import ObjectLibrary, SDFLayoutError, load_object_mesh, mesh_path, save_sdf_grid


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dataset")
    (root / "captured_objects").mkdir()
    box = trimesh.creation.box(extents=(0.5, 0.3, 0.2))
    box.apply_translation([0.1, 0.0, 0.1])
    cyl = trimesh.creation.cylinder(radius=0.1, height=0.4, sections=12)
    for name, mesh in (("smallbox", box), ("smallcyl", cyl)):
        mesh.export(mesh_path(root, name))
    return root


def test_load_mesh_keeps_file_vertices(root):
    mesh = load_object_mesh(root, "smallbox")
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 12
    with pytest.raises(FileNotFoundError, match="nope_cleaned_simplified.obj"):
        load_object_mesh(root, "nope")


def test_meshes_load_as_the_release_loads_them(tmp_path):
    """chois_release ``apply_transformation_to_obj_geometry`` uses ``trimesh.load_mesh(path)`` with its defaults:
    duplicated vertices (a UV seam) are merged, which moves the vertex mean; ``process=False`` keeps them."""
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.2))
    seam = np.vstack([box.vertices, box.vertices[:3]])  # three corners written twice
    faces = box.faces.copy()
    faces[:3] = np.where(faces[:3] < 3, faces[:3] + len(box.vertices), faces[:3])  # used by the first faces
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in seam] + [f"f {a} {b} {c}" for a, b, c in faces + 1]
    (tmp_path / "captured_objects").mkdir()
    mesh_path(tmp_path, "seam").write_text("\n".join(lines) + "\n")
    merged = load_object_mesh(tmp_path, "seam")
    unique = np.unique(np.round(seam, 6), axis=0)
    assert len(merged.vertices) == len(unique) == 8
    np.testing.assert_allclose(merged.vertices.mean(0), unique.mean(0), atol=1e-9)
    raw = load_object_mesh(tmp_path, "seam", process=False)
    assert len(raw.vertices) == 11
    np.testing.assert_allclose(raw.vertices.mean(0), seam.mean(0), atol=1e-9)


def test_library_from_root_with_cache(root, tmp_path, monkeypatch):
    calls = []
    real = objects.compute_sdf_grid
    monkeypatch.setattr(objects, "compute_sdf_grid", lambda *a, **k: calls.append(1) or real(*a, **k))
    lib = ObjectLibrary.from_root(root, ["smallbox", "smallcyl"], sdf_grid_dim=12, cache_dir=tmp_path)
    assert calls == [1, 1] and len(list(tmp_path.glob("*.ply.npy"))) == 2
    again = ObjectLibrary.from_root(root, ["smallbox", "smallcyl"], sdf_grid_dim=12, cache_dir=tmp_path)
    assert calls == [1, 1]  # cache hit
    assert torch.equal(again.sdf_grids[1].values, lib.sdf_grids[1].values)
    ObjectLibrary.from_root(root, ["smallbox"], sdf_grid_dim=10, cache_dir=tmp_path)
    assert calls == [1, 1, 1]  # other settings, other key
    assert [p.name for p in module_sources(objects._SDF_BUILDERS)] == ["_io.py", "sdf_grid.py"]  # what the key covers
    monkeypatch.setattr(objects, "code_fingerprint", lambda modules: "changed-sdf-code")
    ObjectLibrary.from_root(root, ["smallbox"], sdf_grid_dim=10, cache_dir=tmp_path)
    assert calls == [1, 1, 1, 1]  # the SDF code changed: rebuilt
    monkeypatch.setattr(objects, "sdf_backend", lambda: "libigl 99.0: another backend")
    ObjectLibrary.from_root(root, ["smallbox"], sdf_grid_dim=10, cache_dir=tmp_path)
    assert calls == [1, 1, 1, 1, 1]  # another SDF backend (or its version): rebuilt
    assert len(list(tmp_path.glob("smallbox_*.ply.npy"))) == 4

    assert lib.names == ["smallbox", "smallcyl"] and lib.index_of("smallcyl") == 1
    assert torch.allclose(lib.rest_means[0], torch.tensor([0.1, 0.0, 0.1]), atol=1e-6)
    assert lib.surface_points.shape == (2, 100, 3)
    # surface sample lies on the surface (box: on one of its faces)
    d = trimesh.proximity.closest_point(lib.meshes[0], lib.surface_points[0].numpy())[1]
    assert d.max() < 1e-6

    verts, mask = lib.padded_vertices(torch.tensor([1, 0, 1]))
    n_cyl = len(lib.vertices[1])
    assert verts.shape == (3, max(8, n_cyl), 3) and mask.sum(1).tolist() == [n_cyl, 8, n_cyl]
    assert torch.equal(verts[1, :8], lib.vertices[0]) and not mask[1, 8:].any()
    assert (verts[1, 8:] == 0).all()

    pts = lib.object_points(torch.tensor([0, 1]), torch.tensor([2.0, 1.0]))
    assert torch.allclose(pts[0], 2.0 * (lib.surface_points[0] - lib.rest_means[0]))

    points = torch.randn(3, 40, 3) * 0.2
    index = torch.tensor([1, 0, 1])
    got = lib.sdf(points, index)
    for b in range(3):
        assert torch.equal(got[b], lib.sdf_grids[index[b]].query(points[b]))
    assert got[1, 0].item() == pytest.approx(lib.sdf_grids[0].query(points[1, :1]).item())
    assert lib.sdf(torch.tensor([[[0.1, 0.0, 0.1]]]), torch.tensor([0])).item() < -0.05  # inside the box

    with pytest.raises(IndexError, match=r"\[0, 1\]"):
        lib.padded_vertices(torch.tensor([2]))
    with pytest.raises(ValueError, match="points_rest"):
        lib.sdf(torch.zeros(2, 5, 3), torch.tensor([0]))
    with pytest.raises(KeyError, match="chair"):
        lib.index_of("chair")


def test_shipped_sdf_is_used_and_checked(root, tmp_path):
    mesh = load_object_mesh(root, "smallbox")
    grid = objects.compute_sdf_grid(mesh, 14, padding=0.0)
    shipped = root / "rest_object_sdf_256_npy_files"
    save_sdf_grid(grid, shipped, "smallbox")
    lib = ObjectLibrary.from_root(root, ["smallbox"], cache_dir=tmp_path)
    assert lib.sdf_grids[0].grid_dim == 14 and not list(tmp_path.glob("*.npy"))
    bad = objects.SDFGrid(grid.values.permute(1, 0, 2).contiguous(), grid.bounds_min, grid.bounds_max)
    save_sdf_grid(bad, shipped, "smallbox")
    try:
        with pytest.raises(SDFLayoutError):
            ObjectLibrary.from_root(root, ["smallbox"], cache_dir=tmp_path)
    finally:
        for f in shipped.iterdir():
            f.unlink()
        shipped.rmdir()
