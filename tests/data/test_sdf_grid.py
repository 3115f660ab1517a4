import json

import numpy as np
import pytest
import torch
import trimesh

from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.data.sdf_grid import (SDF_TOLERANCE, ReferencePose, SDFGrid, SDFLayoutError, check_sdf_grid,
                                   compute_sdf_grid, grid_points, load_sdf_grid, mesh_signed_distance,
                                   save_release_sdf_grid, save_sdf_grid)


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box(extents=(0.6, 0.4, 0.3))


@pytest.fixture(scope="module")
def box_grid(box):
    return compute_sdf_grid(box, 20, padding=0.1)


def test_query_is_exact_on_linear_field_and_axis_order():
    lo, hi = torch.tensor([-1.0, 0.0, 2.0]), torch.tensor([1.0, 3.0, 5.0])
    pts = grid_points(lo, hi, 5).float()
    # values = x + 10 y + 100 z: trilinear interpolation reproduces it exactly; axis order must be (x, y, z).
    values = pts[..., 0] + 10 * pts[..., 1] + 100 * pts[..., 2]
    grid = SDFGrid(values, lo, hi)
    assert torch.allclose(grid.values[1, 0, 0] - grid.values[0, 0, 0], torch.tensor(0.5))
    q = torch.rand(2, 50, 3) * (hi - lo) + lo
    expected = q[..., 0] + 10 * q[..., 1] + 100 * q[..., 2]
    assert torch.allclose(grid.query(q), expected, atol=1e-3)
    # samples sit exactly on the bounds (align_corners=True)
    assert torch.allclose(grid.query(torch.stack([lo, hi])), torch.stack([(lo * torch.tensor([1, 10, 100.])).sum(),
                                                                         (hi * torch.tensor([1, 10, 100.])).sum()]))


def test_query_outside_adds_distance_to_box():
    lo, hi = torch.zeros(3), torch.ones(3)
    grid = SDFGrid(torch.full((4, 4, 4), -0.2), lo, hi)
    p = torch.tensor([[2.0, 0.5, 0.5], [-3.0, -4.0, 0.5], [0.5, 0.5, 0.5]])
    assert torch.allclose(grid.query(p), torch.tensor([-0.2 + 1.0, -0.2 + 5.0, -0.2]))


@pytest.mark.parametrize("make", [lambda: trimesh.creation.box(extents=(0.6, 0.4, 0.3)),
                                  lambda: trimesh.creation.cylinder(radius=0.2, height=0.5, sections=16)])
def test_computed_grid_matches_trimesh_within_half_voxel(make):
    mesh = make()
    grid = compute_sdf_grid(mesh, 20, padding=0.1)
    rng = np.random.default_rng(0)
    p = rng.uniform(grid.bounds_min.numpy(), grid.bounds_max.numpy(), size=(1500, 3))
    truth = -trimesh.proximity.signed_distance(mesh, p)  # trimesh is positive inside; ours negative
    got = grid.query(torch.from_numpy(p).float()).numpy()
    voxel = float(grid.voxel_size.max())
    assert np.abs(got - truth).max() < 0.5 * voxel
    assert grid.query(torch.zeros(1, 3)).item() < -0.1  # centre of the box / cylinder is inside
    side = float((grid.bounds_max - grid.bounds_min)[0])
    assert side == pytest.approx(float(mesh.extents.max()) * 1.2, rel=1e-5)


def _samples(grid: SDFGrid) -> np.ndarray:
    return grid_points(grid.bounds_min.double(), grid.bounds_max.double(), grid.grid_dim).reshape(-1, 3).numpy()


def _float32_slack(values: np.ndarray) -> float:
    """Rounding of float32 samples: a few ulps of the largest magnitude."""
    return 4 * float(np.finfo(np.float32).eps) * float(np.abs(values).max())


def _box_sdf(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(points) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def test_grid_equals_the_analytic_sdf_of_a_box_within_the_tolerance():
    half = np.array([0.3, 0.2, 0.15])
    grid = compute_sdf_grid(trimesh.creation.box(extents=2 * half), 33)
    truth = _box_sdf(_samples(grid), half)
    got = grid.values.double().numpy().ravel()
    voxel = float(grid.voxel_size.max())
    assert np.abs(got - truth).max() <= SDF_TOLERANCE * voxel + _float32_slack(truth)
    assert (got < 0).sum() == (truth < -1e-9).sum()  # every inside sample negative, no other


def test_grid_equals_the_analytic_sdf_of_a_sphere_within_tolerance_and_facets():
    radius = 0.4
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    normals = np.asarray(mesh.face_normals)
    facet_gap = radius - float(np.min(np.einsum("ij,ij->i", normals, mesh.triangles[:, 0])))  # sphere - inscribed
    grid = compute_sdf_grid(mesh, 40)
    truth = np.linalg.norm(_samples(grid), axis=1) - radius
    got = grid.values.double().numpy().ravel()
    voxel = float(grid.voxel_size.max())
    assert facet_gap < 0.1 * voxel
    assert np.abs(got - truth).max() <= SDF_TOLERANCE * voxel + facet_gap + _float32_slack(truth)


def _meshes() -> dict[str, trimesh.Trimesh]:
    box = trimesh.creation.box(extents=(0.5, 0.3, 0.4))
    other = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    other.apply_translation([0.4, 0.0, 0.35])  # touches the first only along an edge: non-manifold once merged
    fins = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3], [0, -0.3, 0]], float)
    overlap = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    overlap.apply_translation([0.15, 0.1, 0.0])
    return {
        "torus": trimesh.creation.torus(0.3, 0.08, major_sections=48, minor_sections=16),
        "capsule": trimesh.creation.capsule(height=0.6, radius=0.1, count=[24, 24]),
        "open box": trimesh.Trimesh(box.vertices, box.faces[:-2], process=False),
        "edge-sharing boxes": trimesh.util.concatenate([box, other]),
        "fins": trimesh.Trimesh(fins, [[0, 1, 2], [0, 1, 3], [0, 1, 4]], process=False),
        "self-intersecting soup": trimesh.util.concatenate([box, overlap]),
        "one triangle": trimesh.Trimesh(fins[:3], [[0, 1, 2]], process=False),
    }


@pytest.mark.parametrize("name", list(_meshes()))
def test_grid_equals_the_exact_signed_distance_at_every_sample(name):
    """The coarse-to-fine shortcuts stay within the tolerance of a libigl query at every sample, on closed, open,
    non-manifold and self-intersecting meshes; tolerance 0 queries every sample."""
    mesh = _meshes()[name]
    for tolerance in (SDF_TOLERANCE, 0.0):
        grid = compute_sdf_grid(mesh, 24, tolerance=tolerance)
        truth = mesh_signed_distance(mesh, _samples(grid))
        got = grid.values.double().numpy().ravel()
        voxel = float(grid.voxel_size.max())
        assert np.abs(got - truth).max() <= tolerance * voxel + _float32_slack(truth), tolerance


def test_winding_number_gives_open_and_non_manifold_meshes_an_inside():
    meshes = _meshes()
    open_box = compute_sdf_grid(meshes["open box"], 24)
    assert open_box.query(torch.zeros(1, 3)).item() < -0.1  # 2 of 12 faces missing: still inside at the centre
    pair = compute_sdf_grid(meshes["edge-sharing boxes"], 32)
    inside = pair.query(torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.0, 0.35]]))
    assert (inside < -0.1).all()
    flat = compute_sdf_grid(meshes["one triangle"], 16)
    assert (flat.values >= 0).all()  # a lone triangle has no inside


def test_exact_signed_distance_equals_trimesh_on_a_watertight_mesh():
    mesh = trimesh.creation.cylinder(radius=0.2, height=0.5, sections=16)
    p = np.random.default_rng(3).uniform(-0.4, 0.4, size=(500, 3))
    np.testing.assert_allclose(mesh_signed_distance(mesh, p), -trimesh.proximity.signed_distance(mesh, p),
                               atol=1e-9)


def test_grid_matches_the_former_trimesh_grid_within_a_voxel():
    """The grid this module computed before libigl (trimesh's proximity query at every sample, kept here as the
    slow reference) and today's agree within the tolerance on a small watertight mesh."""
    mesh = trimesh.creation.cylinder(radius=0.2, height=0.5, sections=16)
    grid = compute_sdf_grid(mesh, 16)
    former = -trimesh.proximity.signed_distance(mesh, _samples(grid))
    got = grid.values.double().numpy().ravel()
    assert np.abs(got - former).max() <= SDF_TOLERANCE * float(grid.voxel_size.max()) + _float32_slack(former)


@pytest.mark.parametrize("mesh, message", [
    (trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int), process=False), r"the mesh is empty \(0 vertices"),
    (trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), [[0, 1, 2]], process=False),
     "1 vertices are NaN or infinite"),
    (trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), [[0, 1, 2], [2, 1, 0]], process=False),
     "all 2 faces have zero area"),
    (trimesh.PointCloud(np.random.default_rng(0).normal(size=(20, 3))), r"the mesh is empty \(20 vertices, 0 faces"),
])
def test_meshes_without_a_surface_are_one_line_errors(mesh, message):
    with pytest.raises(ValueError, match=message) as error:
        compute_sdf_grid(mesh, 8)
    assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match="tolerance must be >= 0"):
        compute_sdf_grid(trimesh.creation.box(), 8, tolerance=-0.1)


def test_save_load_round_trip(tmp_path, box, box_grid):
    save_sdf_grid(box_grid, tmp_path, "box", extra={"note": "x"})
    meta = json.loads((tmp_path / "box.ply.json").read_text())
    assert meta["grid_dim"] == 20 and len(meta["centroid"]) == 3 and meta["note"] == "x"
    assert np.load(tmp_path / "box.ply.npy").dtype == np.float32
    loaded = load_sdf_grid(tmp_path, "box", mesh=box)
    assert torch.equal(loaded.values, box_grid.values)
    assert torch.allclose(loaded.bounds_min, box_grid.bounds_min, atol=1e-6)
    assert torch.allclose(loaded.bounds_max, box_grid.bounds_max, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.ply.json", "box.ply.npy"]  # no temporary left


def test_real_format_reading_rule(tmp_path, box):
    # A release-style json: mesh extents (not a cube); the grid is the cube of side max(extents).
    values = np.zeros((3, 3, 3), np.float32)
    np.save(tmp_path / "obj.ply.npy", values)
    (tmp_path / "obj.ply.json").write_text(json.dumps({"centroid": [1, 2, 3], "extents": [0.5, 2.0, 1.0],
                                                       "grid_dim": 3}))
    grid = load_sdf_grid(tmp_path, "obj", mesh=box, check=False, reference_pose=ReferencePose(np.eye(3), 1.0))
    assert torch.allclose(grid.bounds_min, torch.tensor([0.0, 1.0, 2.0]))
    assert torch.allclose(grid.bounds_max, torch.tensor([2.0, 3.0, 4.0]))
    assert grid.value_scale == pytest.approx(1.0)  # max(extents) / 2: release samples are unit-cube distances
    with pytest.raises(ValueError, match="release SDF file"):
        load_sdf_grid(tmp_path, "obj")


def test_check_catches_transposed_and_flipped_grids(tmp_path, box, box_grid):
    check_sdf_grid(box_grid, box)  # the right grid passes
    transposed = SDFGrid(box_grid.values.permute(2, 1, 0).contiguous(), box_grid.bounds_min, box_grid.bounds_max)
    save_sdf_grid(transposed, tmp_path, "box")
    with pytest.raises(SDFLayoutError, match="axis order"):
        load_sdf_grid(tmp_path, "box", mesh=box)
    load_sdf_grid(tmp_path, "box", mesh=box, check=False)  # opt-out
    flipped = SDFGrid(-box_grid.values, box_grid.bounds_min, box_grid.bounds_max)
    with pytest.raises(SDFLayoutError, match="signs agree"):
        check_sdf_grid(flipped, box)


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.ply.npy"):
        load_sdf_grid(tmp_path, "nothing")
    np.save(tmp_path / "bad.ply.npy", np.zeros(10, np.float32))
    (tmp_path / "bad.ply.json").write_text(json.dumps({"centroid": [0, 0, 0], "extents": [1, 1, 1], "grid_dim": 4}))
    with pytest.raises(ValueError, match="grid_dim=4"):
        load_sdf_grid(tmp_path, "bad")
    with pytest.raises(ValueError, match=r"SDFGrid.values"):
        SDFGrid(torch.zeros(3, 4, 3), torch.zeros(3), torch.ones(3))
    with pytest.raises(ValueError, match="points"):
        SDFGrid(torch.zeros(3, 3, 3), torch.zeros(3), torch.ones(3)).query(torch.zeros(5, 2))


# --- release files, built the way the release builds them ----------------------------------------------------------
def _mesh_to_voxels_like_the_release(mesh: trimesh.Trimesh, grid_dim: int) -> np.ndarray:
    """mesh_to_sdf ``mesh_to_voxels(mesh, voxel_resolution)`` with pad=False, re-derived: the mesh is moved to its
    bounding-box centre and scaled by ``2 / max(extents)`` (``scale_to_unit_cube``), then sampled at
    ``meshgrid(linspace(-1, 1, G) x 3)`` swapped to (x, y, z) order (``get_raster_points``); negative inside."""
    unit = mesh.copy()
    unit.apply_translation(-mesh.bounding_box.centroid)
    unit.apply_scale(2.0 / np.max(mesh.bounding_box.extents))
    axes = np.meshgrid(*(np.linspace(-1, 1, grid_dim),) * 3)
    points = np.swapaxes(np.stack(axes), 1, 2).reshape(3, -1).T
    return (-trimesh.proximity.signed_distance(unit, points)).reshape((grid_dim,) * 3).astype(np.float32)


def _release_signed_distance(values, centroid, extents, points_rest_geo):
    """lijiaman/chois_release ``trainer_chois.py`` ``compute_signed_distances``: normalise by 2 / max(extents),
    reverse the axes for grid_sample (border padding, align_corners), scale back by max(extents) / 2."""
    half = float(np.max(extents)) / 2
    q = torch.as_tensor((points_rest_geo - np.asarray(centroid)) / half, dtype=torch.float32)[..., [2, 1, 0]]
    sampled = torch.nn.functional.grid_sample(torch.as_tensor(values)[None, None], q.reshape(1, 1, 1, -1, 3),
                                              padding_mode="border", align_corners=True)
    return sampled.reshape(-1).numpy() * half


@pytest.fixture(scope="module")
def release_files(tmp_path_factory):
    """A captured mesh (vertex mean off the origin), its reference pose, and release SDF files built from the
    ``rest_object_geo`` mesh ``s R (v - m)`` as ``compute_rest_pose_object_sdf.py`` does."""
    folder = tmp_path_factory.mktemp("release_sdf")
    mesh = trimesh.creation.box(extents=(0.4, 0.25, 0.15))
    mesh.apply_translation([0.3, -0.1, 0.05])
    pose = ReferencePose(axis_angle_to_matrix(torch.tensor([0.3, -0.5, 0.9], dtype=torch.float64)).numpy(), 0.9,
                         "sub1_box_000")
    geo = trimesh.Trimesh(pose.scale * (mesh.vertices - mesh.vertices.mean(0)) @ pose.rotation.T, mesh.faces)
    values = _mesh_to_voxels_like_the_release(geo, 32)
    save_release_sdf_grid(torch.from_numpy(values), geo.bounding_box.centroid, geo.bounding_box.extents, folder,
                          "box")
    return folder, mesh, pose, geo, values


def test_release_files_are_read_in_their_frame_and_unit(release_files):
    folder, mesh, pose, geo, values = release_files
    assert "frame" not in json.loads((folder / "box.ply.json").read_text())
    grid = load_sdf_grid(folder, "box", mesh=mesh, reference_pose=pose)  # passes the layout check
    rng = np.random.default_rng(1)
    p = rng.uniform(mesh.bounds[0] - 0.05, mesh.bounds[1] + 0.05, size=(400, 3))  # mesh frame
    in_geo = pose.scale * (p - mesh.vertices.mean(0)) @ pose.rotation.T
    inside = np.all(np.abs(in_geo - geo.bounding_box.centroid) <= np.max(geo.extents) / 2, axis=1)
    expected = _release_signed_distance(values, geo.bounding_box.centroid, geo.extents, in_geo) / pose.scale
    got = grid.query(torch.from_numpy(p).float()).numpy()
    np.testing.assert_allclose(got[inside], expected[inside], atol=2e-5)
    truth = -trimesh.proximity.signed_distance(mesh, p[inside])
    assert np.abs(got[inside] - truth).max() < float(grid.voxel_size.max())


def test_layout_check_catches_a_wrong_frame_and_a_wrong_unit(release_files, tmp_path):
    folder, mesh, pose, geo, values = release_files
    with pytest.raises(SDFLayoutError, match="zero level set"):  # another rotation: the wrong frame
        load_sdf_grid(folder, "box", mesh=mesh, reference_pose=ReferencePose(np.eye(3), pose.scale))
    # Unit-cube samples read as metres (the earlier misreading): frame right, distances 2 / max(extents) too big.
    misread = SDFGrid(torch.from_numpy(values), torch.from_numpy(geo.bounding_box.centroid - geo.extents.max() / 2),
                      torch.from_numpy(geo.bounding_box.centroid + geo.extents.max() / 2),
                      rotation=torch.from_numpy(pose.rotation), origin=torch.from_numpy(mesh.vertices.mean(0)),
                      scale=pose.scale)
    with pytest.raises(SDFLayoutError, match="distance unit"):
        check_sdf_grid(misread, mesh)


def test_files_of_the_older_synthetic_generator_get_a_clear_error(tmp_path, box, box_grid):
    """Before the release convention, the generator wrote mesh-frame grids with only a "source" key."""
    save_sdf_grid(box_grid, tmp_path, "box")
    meta = json.loads((tmp_path / "box.ply.json").read_text())
    del meta["frame"]
    meta["source"] = "mamihoi synthetic (analytic SDF of the primitives)"
    (tmp_path / "box.ply.json").write_text(json.dumps(meta))
    with pytest.raises(SDFLayoutError, match="older mamihoi synthetic generator"):
        load_sdf_grid(tmp_path, "box", mesh=box, reference_pose=ReferencePose(np.eye(3), 1.0))
