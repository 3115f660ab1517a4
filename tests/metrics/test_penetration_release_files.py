"""P_hand from SDF files in the release's own convention, against the released evaluation re-derived here.

lijiaman/chois_release ``trainer_chois.py``: ``compute_hand_penetration_metric`` maps hand vertices into the rest
frame of ``rest_object_geo`` with ``R_rel (v - c)`` (``R_rel = R R_ref^T``, the rotation relative to the object's
reference pose; the correct map is ``R_rel^T (v - c)``), queries the file with ``compute_signed_distances``
(normalise by ``2 / max(extents)``, axes reversed for ``grid_sample``, border padding, ``align_corners``, scaled back
by ``max(extents) / 2``) and averages ``|min(d, 0)|`` over hand vertices and frames.
"""

from __future__ import annotations

import json

import joblib
import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.format.batch import HOIMotion
from mamihoi.data.objects import ObjectLibrary
from mamihoi.synthetic import generate_dataset
from mamihoi.metrics.penetration import HandPenetration


@pytest.fixture(scope="module")
def release_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("penetration_release") / "data"
    generate_dataset(root, num_sequences=3, seed=2, sdf_grid_dim=24)
    return root


def _first_record(root, name):
    """The record that fixes ``rest_object_geo``: the object's first sequence, train file first."""
    records = list(joblib.load(root / "train_diffusion_manip_seq_joints24.p").values())
    records += list(joblib.load(root / "test_diffusion_manip_seq_joints24.p").values())
    return next(r for r in records if r["seq_name"].split("_")[1] == name)


def _released_penetration(root, name, points, rot, com, bug):
    """The released metric on one sequence: points [T, N, 3], rot [T, 3, 3], com [T, 3] -> (metres, the grid's
    half extent in metres)."""
    first = _first_record(root, name)
    rel = rot @ np.asarray(first["obj_rot"][0]).T  # the channels' rotation, relative to the rest_object_geo pose
    local = points - com[:, None]
    rotate = rel if bug else np.swapaxes(rel, 1, 2)
    q = np.einsum("tij,tnj->tni", rotate, local)
    folder = root / "rest_object_sdf_256_npy_files"
    values = torch.from_numpy(np.load(folder / f"{name}.ply.npy")).float()
    meta = json.loads((folder / f"{name}.ply.json").read_text())
    half = float(np.max(meta["extents"])) / 2
    norm = torch.from_numpy((q - np.asarray(meta["centroid"])) / half).float()[..., [2, 1, 0]]
    d = torch.nn.functional.grid_sample(values[None, None], norm.reshape(1, 1, 1, -1, 3), padding_mode="border",
                                        align_corners=True).reshape(-1).double() * half
    return float(torch.clamp(d, max=0).abs().mean()), half


@pytest.mark.parametrize("bug", [False, True])
def test_phand_from_release_files_equals_the_released_metric(release_root, bug):
    lib = ObjectLibrary.from_root(release_root, sorted(p.name.split(".")[0] for p in
                                                       (release_root / "rest_object_sdf_256_npy_files").glob("*.npy")))
    assert all(g.rotation is not None for g in lib.sdf_grids)  # read in the release frame
    obj = 0
    T, P = 6, 40
    g = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(torch.randn(1, T, 3, generator=g, dtype=torch.float64) * 0.6)
    com = torch.randn(1, T, 3, generator=g, dtype=torch.float64) * 0.3
    # hand points around the posed object: some inside, some outside (the object is ~0.2-1 m large)
    rest = lib.vertices[obj].double()
    pick = torch.randint(0, len(rest), (T, 2 * P), generator=g)
    scale = _first_record(release_root, lib.names[obj])["obj_scale"][0]  # the reference pose's scale, as in the data
    local = (rest[pick] - lib.rest_means[obj].double()) * (0.6 + 0.6 * torch.rand(T, 2 * P, 1, generator=g))
    points = com[0, :, None] + scale * local @ rot[0].transpose(1, 2)
    motion = HOIMotion(
        joints=torch.zeros(1, T, 24, 3, dtype=torch.float64), joint_rot=torch.eye(3, dtype=torch.float64).expand(
            1, T, 22, 3, 3).clone(), object_com=com, object_rot=rot, contacts=torch.zeros(1, T, 4),
        mask=torch.ones(1, T, dtype=torch.bool), object_index=torch.tensor([obj]),
        object_scale=torch.tensor([float(scale)], dtype=torch.float64),
        hand_points=points.reshape(1, T, 2, P, 3), hand_points_source="smplx")
    metric = HandPenetration(lib, reduction="reference", released_rotation_bug=bug)
    metric.update(motion)
    got = float(metric.compute()["Phand_cm"])
    released, half = _released_penetration(release_root, lib.names[obj], points.numpy(), rot[0].numpy(),
                                           com[0].numpy(), bug)
    expected = 100 * released
    assert expected > 0.1  # the test puts hand points well inside
    # The release samples in float32: its grid coordinates round relative to the grid's half extent, and an SDF
    # changes by at most that distance (|grad| <= 1), in cm. Reductions: two 3-term rotations, the trilinear
    # weights of 8 corners, the mean over the points.
    n = 3 + 3 + 8 + points.numel() // 3
    assert_rounding_close(torch.tensor(got, dtype=torch.float64), torch.tensor(expected, dtype=torch.float64), n=n,
                          dtype=torch.float32, scale=100 * half)
