"""User meshes: validation messages, unit guessing, canonicalisation, up axis, and the content-hash cache."""

import os

import numpy as np
import pytest
import torch
import trimesh

import mamihoi.data.objects as data_objects
from mamihoi.pipeline.objects import load_object, object_assets


def _box_file(tmp_path, size=(0.4, 0.3, 0.5), offset=(2.0, -1.0, 0.7), name="box.obj"):
    mesh = trimesh.creation.box(extents=size)
    mesh.apply_translation(offset)
    path = tmp_path / name
    mesh.export(path)
    return path


def test_canonical_frame_floor_and_footprint_centre(tmp_path):
    obj = load_object(_box_file(tmp_path))
    low, high = obj.vertices.min(0), obj.vertices.max(0)
    np.testing.assert_allclose(low, [-0.2, -0.15, 0.0], atol=1e-9)
    np.testing.assert_allclose(high, [0.2, 0.15, 0.5], atol=1e-9)
    assert obj.name == "box" and obj.scale == 1.0 and obj.warnings == []


def test_millimetre_mesh_is_scaled_with_a_warning_and_object_scale_overrides(tmp_path):
    path = _box_file(tmp_path, size=(400.0, 300.0, 2000.0), offset=(0, 0, 0), name="chair.ply")
    with pytest.warns(UserWarning, match=r"2,000 units across, read as millimetres \(scaled by 0.001 to 2.00 m\)"):
        obj = load_object(path)
    assert obj.scale == 0.001
    np.testing.assert_allclose(obj.extents, [0.4, 0.3, 2.0], atol=1e-9)
    explicit = load_object(path, scale=0.0005)
    np.testing.assert_allclose(explicit.extents, [0.2, 0.15, 1.0], atol=1e-9)
    assert explicit.warnings == [] and explicit.content_hash != obj.content_hash
    with pytest.raises(ValueError, match="too large for any unit; pass object_scale"):
        load_object(_box_file(tmp_path, size=(1e6, 1, 1), offset=(0, 0, 0), name="huge.obj"))


def test_gltf_is_y_up(tmp_path):
    mesh = trimesh.creation.box(extents=(0.2, 0.9, 0.3))  # tallest along y, as a glTF chair would be
    mesh.export(tmp_path / "tall.glb")
    np.testing.assert_allclose(load_object(tmp_path / "tall.glb").extents, [0.2, 0.3, 0.9], atol=1e-6)


def test_bad_meshes_are_one_line_errors(tmp_path):
    (tmp_path / "notes.obj").write_text("hello\nthis is not a mesh\n")
    (tmp_path / "garbage.ply").write_bytes(b"garbage\x00\x01")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    cases = [(tmp_path / "notes.obj", ValueError, r"the mesh is empty \(0 vertices, 0 faces\)"),
             (tmp_path / "garbage.ply", ValueError, "not a mesh trimesh can read"),
             (tmp_path / "nan.obj", ValueError, "1 of 3 vertices are NaN or infinite"),
             ("nosuchthing", FileNotFoundError, "no such file and not a library object"),
             (tmp_path / "missing.obj", FileNotFoundError, "no such file")]
    for source, kind, message in cases:
        with pytest.raises(kind, match=message) as error:
            load_object(source)
        assert "\n" not in str(error.value)


def test_open_and_non_manifold_meshes_warn():
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    with pytest.warns(UserWarning, match="not watertight"):
        load_object(open_box, name="open")
    fin = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3], [0, -0.3, 0]], float)
    with pytest.warns(UserWarning, match="1 non-manifold edges"), pytest.warns(UserWarning, match="not watertight"):
        load_object(trimesh.Trimesh(fin, [[0, 1, 2], [0, 1, 3], [0, 1, 4]], process=False), name="fins")


def test_library_names_resolve_to_the_catalogue_mesh():
    from mamihoi.synthetic import CATALOG

    obj = load_object("smallbox")
    assert obj.source == "library:smallbox"
    bounds = CATALOG["smallbox"].bounds()
    np.testing.assert_allclose(obj.extents, bounds[1] - bounds[0], atol=1e-6)


def test_assets_are_cached_by_content(tmp_path, monkeypatch):
    calls = []
    compute = data_objects.compute_sdf_grid
    monkeypatch.setattr(data_objects, "compute_sdf_grid", lambda *a, **k: calls.append(1) or compute(*a, **k))
    obj = load_object(_box_file(tmp_path))
    first = object_assets(obj, tmp_path / "cache", bps_target="surface", surface_samples=200, sdf_grid_dim=8)
    files = sorted(p for p in (tmp_path / "cache").rglob("*") if p.is_file())
    mtimes = [os.stat(p).st_mtime_ns for p in files]
    again = object_assets(load_object(_box_file(tmp_path)), tmp_path / "cache", bps_target="surface",
                          surface_samples=200, sdf_grid_dim=8)
    assert len(calls) == 1 and [os.stat(p).st_mtime_ns for p in files] == mtimes
    assert len(files) == 3 and all(obj.content_hash[:24] in str(p) for p in files)  # points npy + grid npy/json
    np.testing.assert_array_equal(first.bps_points, again.bps_points)
    assert first.bps_points.shape == (200 + len(obj.vertices), 3)
    # the grid is the canonical mesh's SDF: 5 cm above the floor face, inside, where the SDF is linear in z
    value = first.sdf.query(torch.tensor([[0.0, 0.0, 0.05]]))
    assert abs(float(value) + 0.05) < 5e-3
    moved = load_object(_box_file(tmp_path, size=(0.5, 0.3, 0.5)))
    object_assets(moved, tmp_path / "cache", bps_target="surface", surface_samples=200, sdf_grid_dim=8)
    assert len(calls) == 2


def test_bps_points_cache_is_keyed_on_the_code_that_samples_them(tmp_path, monkeypatch):
    """As the datamodule caches (mamihoi.data.cache.code_fingerprint): a changed builder changes the key and
    the points are sampled again into a new entry; the same code hits the cache."""
    import mamihoi.pipeline.objects as pipeline_objects
    from mamihoi.data.cache import module_sources

    assert "bps.py" in [p.name for p in module_sources(pipeline_objects._BPS_POINT_BUILDERS)]
    calls = []
    sample = pipeline_objects.bps_target_points
    monkeypatch.setattr(pipeline_objects, "bps_target_points", lambda *a, **k: calls.append(1) or sample(*a, **k))
    obj = load_object(_box_file(tmp_path))

    def assets():
        return object_assets(obj, tmp_path / "cache", bps_target="surface", surface_samples=50, sdf_grid_dim=6)

    def entries():
        return sorted(p.name for p in (tmp_path / "cache").rglob("bps_points_*.npy"))

    key = pipeline_objects.bps_points_key("surface", 50)
    assets(), assets()
    assert len(calls) == 1 and entries() == [f"bps_points_{key}.npy"]
    assert pipeline_objects.bps_points_key("surface", 51) != key
    monkeypatch.setattr(pipeline_objects, "code_fingerprint", lambda modules: "changed-bps-code")
    changed = pipeline_objects.bps_points_key("surface", 50)
    assert changed != key
    assets()
    assert len(calls) == 2 and entries() == sorted([f"bps_points_{key}.npy", f"bps_points_{changed}.npy"])
