"""User meshes: validation messages, unit guessing, canonicalisation, up axis, and the content-hash cache."""

import os
import warnings

import numpy as np
import pytest
import torch
import trimesh

import mamihoi.data.objects as data_objects
from mamihoi.pipeline.objects import TRAINING_SIZE_RANGE_M, UNITS, guess_unit, load_object, object_assets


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
    with pytest.warns(UserWarning, match=r"2,000 units across, read as mm \(2.00 m, the nearest any unit gets to the "
                                         r"training objects' 0.32-1.83 m\); pass --object_scale"):
        obj = load_object(path)
    assert obj.scale == 0.001 and obj.unit == "mm" and obj.describe()["unit"] == "mm"
    np.testing.assert_allclose(obj.extents, [0.4, 0.3, 2.0], atol=1e-9)
    explicit = load_object(path, scale=0.0005)
    np.testing.assert_allclose(explicit.extents, [0.2, 0.15, 1.0], atol=1e-9)
    assert explicit.warnings == [] and explicit.content_hash != obj.content_hash
    assert explicit.unit is None and explicit.describe()["scale"] == 0.0005  # given, not guessed
    with pytest.warns(UserWarning, match="2 m across after object_scale=0.001; the training objects are 0.32-1.83 m"):
        load_object(path, scale=0.001)  # given, yet outside the range: said, not refused
    for size in (1e6, 0.01):
        with pytest.raises(ValueError, match=r"no unit \(m, cm, mm, inch\) brings it within 10x of the training "
                                             "objects' 0.32-1.83 m; pass --object_scale"):
            load_object(_box_file(tmp_path, size=(size, size / 2, size / 2), offset=(0, 0, 0), name="odd.obj"))


def test_training_size_range_is_the_catalogue_objects_sizes():
    from mamihoi.synthetic import CATALOG

    sizes = [float(np.ptp(spec.bounds(), axis=0).max()) for spec in CATALOG.values()]
    low = min(sizes) * min(spec.scale_range[0] for spec in CATALOG.values())
    high = max(sizes) * max(spec.scale_range[1] for spec in CATALOG.values())
    assert TRAINING_SIZE_RANGE_M == (round(low, 2), round(high, 2))


_PRIMITIVES = {  # a mesh whose largest bounding-box extent is `size`
    "box": lambda size: trimesh.creation.box(extents=(size, 0.6 * size, 0.3 * size)),
    "cylinder": lambda size: trimesh.creation.cylinder(radius=0.2 * size, height=size, sections=24),
    "sphere": lambda size: trimesh.creation.icosphere(subdivisions=2, radius=size / 2),
    "capsule": lambda size: trimesh.creation.capsule(height=0.6 * size, radius=0.2 * size, count=[12, 12]),
}


@pytest.mark.parametrize("size, unit, shape", [(2, "m", "box"), (5, "inch", "cylinder"), (8, "inch", "capsule"),
                                               (12, "inch", "cylinder"), (40, "cm", "box"), (300, "mm", "sphere"),
                                               (2000, "mm", "box")])
def test_the_unit_brings_the_size_closest_to_the_training_range(tmp_path, size, unit, shape):
    mesh = _PRIMITIVES[shape](float(size))
    mesh.export(tmp_path / "part.stl")
    with pytest.warns(UserWarning, match=f"read as {unit} .*pass --object_scale") as caught:
        obj = load_object(tmp_path / "part.stl")
    assert obj.unit == unit and obj.scale == UNITS[unit] and guess_unit(float(size)) == unit
    assert float(obj.extents.max()) == pytest.approx(size * UNITS[unit], rel=1e-6)
    record = obj.describe()
    assert record["unit"] == unit and any("read as" in w for w in record["warnings"])
    assert len([w for w in caught if "read as" in str(w.message)]) == 1
    low, high = TRAINING_SIZE_RANGE_M
    others = [abs(np.log(np.clip(size * f, low, high) / (size * f))) for f in UNITS.values()]
    assert abs(np.log(np.clip(size * UNITS[unit], low, high) / (size * UNITS[unit]))) == pytest.approx(min(others))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 0.30 m and 2 m given are outside the range: said, not the point here
        given = load_object(mesh, scale=UNITS[unit])
    assert given.unit is None and not any("read as" in w for w in given.warnings)


def test_unit_table_boundaries_and_metres_in_range_are_silent():
    assert [guess_unit(e) for e in (4.7, 4.9, 31.0, 33.0, 71.0, 240.0, 245.0, 18000.0)] == [
        "m", "inch", "inch", "cm", "cm", "cm", "mm", "mm"]
    obj = load_object(trimesh.creation.box(extents=(0.5, 0.4, 0.3)), name="box")
    assert obj.unit == "m" and obj.warnings == []


def test_gltf_is_y_up(tmp_path):
    mesh = trimesh.creation.box(extents=(0.2, 0.9, 0.3))  # tallest along y, as a glTF chair would be
    mesh.export(tmp_path / "tall.glb")
    np.testing.assert_allclose(load_object(tmp_path / "tall.glb").extents, [0.2, 0.3, 0.9], atol=1e-6)


def test_bad_meshes_are_one_line_errors(tmp_path):
    (tmp_path / "notes.obj").write_text("hello\nthis is not a mesh\n")
    (tmp_path / "garbage.ply").write_bytes(b"garbage\x00\x01")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (tmp_path / "cloud.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                        "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 2 1\n")
    cases = [(tmp_path / "notes.obj", ValueError, r"the mesh is empty \(0 vertices, 0 faces\)"),
             (tmp_path / "garbage.ply", ValueError, "not a mesh trimesh can read"),
             (tmp_path / "nan.obj", ValueError, "1 of 3 vertices are NaN or infinite"),
             (tmp_path / "cloud.ply", ValueError, r"a point cloud \(3 points, no faces\), not a triangle mesh"),
             (tmp_path / "flat.obj", ValueError, "all 2 faces have zero area"),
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
