"""Animated previews: frame count, content, argument checks, atomic writing."""

from __future__ import annotations

import numpy as np
import pytest

from mamihoi.body.skeleton import rest_pose_joints
from mamihoi.viz.preview import PreviewPanel, preview_faces, render_preview


def _walk(frames: int, offset: float = 0.0) -> np.ndarray:
    joints = rest_pose_joints().numpy() + np.array([0.0, 0.0, 0.96])
    steps = np.linspace(0.0, 1.0, frames)[:, None, None] * np.array([1.0, 0.0, 0.0])
    return (joints[None] + steps + np.array([0.0, offset, 0.0])).astype(np.float32)


def _box(frames: int):
    import trimesh

    box = trimesh.creation.box(extents=(0.4, 0.3, 0.5))
    verts = np.stack([np.asarray(box.vertices) + [0.5 + 0.01 * t, -0.5, 0.25] for t in range(frames)])
    return verts, np.asarray(box.faces)


def test_gif_has_one_image_per_drawn_frame_and_shows_content(tmp_path) -> None:
    import imageio.v3 as iio

    verts, faces = _box(9)
    contacts = np.zeros((9, 4))
    contacts[4:, 0] = 1.0
    panels = [PreviewPanel("sample", _walk(9), verts, contacts), PreviewPanel("ground truth", _walk(9, 0.5), verts)]
    waypoints = np.array([[0.5, -0.5, 0.25], [0.6, -0.5, np.nan], [0.6, -0.5, 0.25]])
    path = render_preview(tmp_path / "p.gif", panels, faces=faces, waypoints=waypoints, stride=4, dpi=40)
    images = iio.imread(path, index=None)
    assert images.shape[0] == 3  # frames 0, 4, 8
    assert images.shape[2] == 2 * 3.6 * 40  # two 3.6-inch panels side by side at 40 dpi
    # the skeleton's blue / red bones and the orange object are drawn (not a blank canvas)
    pixels = images[0].reshape(-1, 3).astype(int)
    blue = ((pixels[:, 2] > 150) & (pixels[:, 0] < 100)).sum()
    orange = ((pixels[:, 0] > 180) & (pixels[:, 2] < 120) & (pixels[:, 1] > 80)).sum()
    assert blue > 20 and orange > 20
    assert not np.array_equal(images[0], images[2])  # the person walks
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.gif"]


def test_preview_argument_checks(tmp_path) -> None:
    verts, faces = _box(4)
    with pytest.raises(ValueError, match="joints"):
        PreviewPanel("x", np.zeros((4, 22, 3)))
    with pytest.raises(ValueError, match="object_vertices"):
        PreviewPanel("x", _walk(4), verts[:3])
    with pytest.raises(ValueError, match="differ in length"):
        render_preview(tmp_path / "p.gif", [PreviewPanel("a", _walk(4)), PreviewPanel("b", _walk(5))])
    with pytest.raises(ValueError, match="without faces"):
        render_preview(tmp_path / "p.gif", [PreviewPanel("a", _walk(4), verts)])
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_file(tmp_path, monkeypatch) -> None:
    from PIL import Image

    def broken(self, fp, *args, **kwargs):  # half a GIF reaches the file, then Ctrl-C
        fp.write(b"GIF89a-partial")
        fp.flush()
        raise KeyboardInterrupt

    monkeypatch.setattr(Image.Image, "save", broken)
    with pytest.raises(KeyboardInterrupt):
        render_preview(tmp_path / "p.gif", [PreviewPanel("a", _walk(2))], dpi=30)
    assert list(tmp_path.iterdir()) == []


def test_preview_faces_decimates_large_meshes() -> None:
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)  # 1280 faces
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    index, same = preview_faces(vertices, faces, max_faces=len(faces))
    assert np.array_equal(same, faces) and np.array_equal(index, np.arange(len(vertices)))
    index, small = preview_faces(vertices, faces, max_faces=300)
    assert 20 < len(small) <= 300 and small.min() >= 0 and small.max() == len(index) - 1
    assert len(np.unique(index)) == len(index) and index.max() < len(vertices)
    kept = vertices[index]  # original vertices: still on the unit sphere, still spanning it
    np.testing.assert_allclose(np.linalg.norm(kept, axis=1), 1.0, atol=1e-6)
    assert np.ptp(kept, axis=0).min() > 1.6
    assert (small[:, 0] != small[:, 1]).all() and (small[:, 1] != small[:, 2]).all()


def test_contact_frames_are_marked_in_the_gif(tmp_path) -> None:
    import imageio.v3 as iio

    verts, faces = _box(9)
    contacts = np.zeros((9, 4))
    contacts[4:, 0] = 1.0  # left hand in contact from frame 4
    path = render_preview(tmp_path / "p.gif", [PreviewPanel("sample", _walk(9), verts, contacts)], faces=faces,
                          stride=4, dpi=40)
    pixels = iio.imread(path, index=None).reshape(3, -1, 3).astype(int)
    green = ((pixels[..., 1] > 150) & (pixels[..., 0] < 90) & (pixels[..., 2] < 110)).sum(axis=1)
    # the legend's contact swatch is green in every image; the hand marker adds to it on contact frames
    assert green[1] > green[0] + 5 and green[2] > green[0] + 5


def test_demo_sized_preview_is_small(tmp_path) -> None:
    """120 frames, two panels, an object mesh, the prediction writer's defaults (stride 2): 60 images."""
    import imageio.v3 as iio

    verts, faces = _box(120)
    contacts = np.zeros((120, 4))
    contacts[40:90, :2] = 1.0
    panels = [PreviewPanel("sample", _walk(120), verts, contacts),
              PreviewPanel("ground truth", _walk(120, 0.3), verts, contacts)]
    waypoints = np.array([[0.5, -0.5, 0.25], [0.8, -0.5, np.nan], [1.6, -0.5, 0.25]])
    path = render_preview(tmp_path / "p.gif", panels, faces=faces, waypoints=waypoints, title="sub1_box_000: "
                          "carry the box to the right", stride=2)
    assert iio.imread(path, index=None).shape[0] == 60
    assert path.stat().st_size < 250_000


def _body_pixels(image: np.ndarray) -> int:
    """Pixels of the Lambert-shaded body mesh colour (a multiple of BODY_MESH_COLOUR, 0.62 : 0.70 : 0.86)."""
    px = image.reshape(-1, 3).astype(float)
    blue = np.maximum(px[:, 2], 1.0)
    return int(((px[:, 2] > 80) & (np.abs(px[:, 0] / blue - 0.62 / 0.86) < 0.05)
                & (np.abs(px[:, 1] / blue - 0.70 / 0.86) < 0.05)).sum())


def test_smplx_mesh_drawn_when_a_model_folder_is_configured(tmp_path, fake_smplx) -> None:
    """With the fake SMPL-X model of tests/conftest.py (each vertex rigidly bound to one joint) and identity
    rotations, the mesh of frame t is the template moved by ``root_t - J_0``; the GIF shows it, without the folder
    it does not."""
    import imageio.v3 as iio

    from mamihoi.viz.preview import panels_from_arrays

    folder, v_template, owner = fake_smplx
    joints = _walk(5)
    arrays = {"global_jpos": joints, "joint_rot": np.broadcast_to(np.eye(3), (5, 22, 3, 3)).copy(),
              "contacts": np.zeros((5, 4)), "gt_global_jpos": joints, "gt_contacts": np.zeros((5, 4)),
              "gt_joint_rot": np.broadcast_to(np.eye(3), (5, 22, 3, 3)).copy()}
    panels, _ = panels_from_arrays(arrays, body_model_folder=folder, max_body_faces=400)
    skeleton, _ = panels_from_arrays(arrays)
    assert skeleton[0].body_vertices is None
    root_rest = v_template[owner == 0].mean(axis=0)  # J_0: the regressor averages the root's vertices
    mesh = panels[0].body_vertices
    assert 0 < len(panels[0].body_faces) <= 400 and mesh.shape[0] == 5
    # every kept vertex is a template vertex shifted by the root's motion
    shift = joints[:, 0] - root_rest
    offsets = mesh - shift[:, None]
    matches = np.abs(offsets[0][:, None] - v_template[None].astype(np.float32)).max(axis=-1).min(axis=1)
    assert matches.max() < 1e-4 and np.allclose(offsets, offsets[0], atol=1e-4)

    with_mesh = iio.imread(render_preview(tmp_path / "m.gif", panels, stride=4, dpi=40), index=None)
    without = iio.imread(render_preview(tmp_path / "s.gif", skeleton, stride=4, dpi=40), index=None)
    # (a few anti-aliased edges of the blue bones share the hue)
    assert _body_pixels(with_mesh[0]) > 10 * _body_pixels(without[0]) + 200
    blue_bones = ((with_mesh[0][..., 2] > 150) & (with_mesh[0][..., 0] < 100)).sum()
    assert blue_bones < ((without[0][..., 2] > 150) & (without[0][..., 0] < 100)).sum()  # legend swatch only
    with pytest.raises(ValueError, match="body_vertices and body_faces together"):
        PreviewPanel("x", joints, body_vertices=mesh)
