"""Frame strips: a PNG with content, from joints and an object mesh or point cloud."""

import numpy as np
import pytest
import torch
from matplotlib.image import imread

from mamihoi.body import DEFAULT_REST_OFFSETS
from mamihoi.body.skeleton import rest_pose_joints
from mamihoi.synthetic.objects import CATALOG
from mamihoi.viz import posed_object_vertices, render_frame_strip


@pytest.fixture(scope="module")
def motion():
    T = 6
    joints = rest_pose_joints(DEFAULT_REST_OFFSETS).numpy()[None].repeat(T, 0)
    joints[..., 2] += 0.96
    joints[..., 0] += np.linspace(0, 0.5, T)[:, None]
    v, f = CATALOG["smallbox"].surface(max_edge=0.1)
    rot = np.broadcast_to(np.eye(3), (T, 3, 3))
    trans = np.tile([0.0, -0.6, 0.0], (T, 1))
    return joints, posed_object_vertices(v, rot, trans[:, :, None], 1.0), f


@pytest.mark.parametrize("with_faces", [True, False])
def test_strip_png_has_content(tmp_path, motion, with_faces):
    joints, verts, faces = motion
    path = tmp_path / "sub" / "strip.png"
    fig = render_frame_strip(torch.from_numpy(joints), verts, object_faces=faces if with_faces else None,
                             frames=[0, 5], path=path, title="test", panel_size=1.6, dpi=50)
    assert path.is_file() and len(fig.axes) == 2
    image = imread(path)
    assert image.shape[0] > 50 and image[..., :3].std() > 0.02  # not blank
    # The object colour appears (orange: red channel well above blue).
    rgb = image[..., :3]
    assert ((rgb[..., 0] - rgb[..., 2]) > 0.3).mean() > 0.001


def test_posed_vertices_follow_the_dataset_convention():
    v = np.array([[1.0, 0.0, 0.0]])
    rot = np.array([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    out = posed_object_vertices(v, rot, np.array([[0.0, 0.0, 1.0]]), np.array([2.0]))
    np.testing.assert_allclose(out, [[[0.0, 2.0, 1.0]]])


def test_bad_inputs_raise(motion):
    joints, verts, faces = motion
    with pytest.raises(ValueError, match=r"\[T, 24, 3\]"):
        render_frame_strip(joints[:, :10])
    with pytest.raises(ValueError, match="object_vertices"):
        render_frame_strip(joints, verts[:2])
    with pytest.raises(ValueError, match="outside"):
        render_frame_strip(joints, frames=[99])
    with pytest.raises(ValueError, match="object_faces given without"):
        render_frame_strip(joints, object_faces=faces)
