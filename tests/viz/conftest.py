"""Shared inputs of the viewer tests: a tiny result (a body walking 1.2 m along x beside a box)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mamihoi.body.rotations import rotation_z
from mamihoi.body.skeleton import rest_pose_joints
from mamihoi.viz.viewer_data import ViewerMotion, ViewerResult

FRAMES = 24


def walking_result(frames: int = FRAMES, *, ground_truth: bool = True, mesh: bool = True) -> ViewerResult:
    """A body walking +x, a 0.4 x 0.3 x 0.5 m box beside it turning about z, left-hand contact from frame 10."""
    import trimesh

    joints = rest_pose_joints().numpy() + np.array([0.0, 0.0, 0.96])
    walk = joints[None] + np.linspace(0.0, 1.2, frames)[:, None, None] * np.array([1.0, 0.0, 0.0])
    com = np.stack([np.linspace(0.3, 1.5, frames), np.full(frames, -0.6), np.full(frames, 0.25)], axis=1)
    rot = rotation_z(torch.linspace(0.0, 0.8, frames, dtype=torch.float64)).numpy()
    contacts = np.zeros((frames, 4))
    contacts[10:, 0] = 0.9
    contacts[:, 3] = 0.3  # below the 0.5 threshold: never drawn as contact
    sample = ViewerMotion(walk, com, rot, contacts)
    truth = ViewerMotion(walk[::-1].copy(), com[::-1].copy(), rot, contacts) if ground_truth else None
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.5))
    waypoints = np.array([[0.3, -0.6, 0.25], [0.9, -0.6, np.nan], [1.5, -0.6, 0.25]])
    return ViewerResult(sample, truth, np.asarray(box.vertices) + 5.0 if mesh else None,
                        np.asarray(box.faces) if mesh else None, obj_scale=1.0, waypoints=waypoints,
                        waypoint_frames=[0, frames // 2, frames - 1], name="sub1_box_0", text="push the box")


@pytest.fixture
def result() -> ViewerResult:
    return walking_result()


@pytest.fixture(scope="session")
def make_result():
    """:func:`walking_result` itself, for tests that vary it."""
    return walking_result
