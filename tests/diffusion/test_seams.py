"""The crossfade over a window's overlap: endpoints, linear positions, slerp rotations (analytic values)."""

from __future__ import annotations

import math

import pytest
import torch

from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix, rotation_z
from mamihoi.diffusion.seams import WORLD_KEYS, crossfade_world


def _world(B: int, n: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    return {"joints": rnd(B, n, 24, 3), "rot6d": matrix_to_rot6d(axis_angle_to_matrix(rnd(B, n, 22, 3))),
            "com": rnd(B, n, 3), "obj_rot": axis_angle_to_matrix(rnd(B, n, 3)), "contacts": rnd(B, n, 4)}


def test_endpoints_are_the_two_inputs_and_positions_are_linear():
    """lijiaman/chois_release manip/model/transformer_object_motion_cond_diffusion.py, interpolate_transition:
    fade_out = linspace(1, 0, n) on the previous frames, fade_in = linspace(0, 1, n) on the window's own."""
    B, n = 3, 5
    prev, cur = _world(B, n, 1), _world(B, n, 2)
    out = crossfade_world(prev, cur)
    assert set(out) == set(WORLD_KEYS)
    for key in WORLD_KEYS:
        torch.testing.assert_close(out[key][:, 0], prev[key][:, 0], atol=1e-9, rtol=0)
        torch.testing.assert_close(out[key][:, -1], cur[key][:, -1], atol=1e-9, rtol=0)
    for key in ("joints", "com", "contacts"):
        for i in range(n):  # frame by frame, by hand
            w = i / (n - 1)
            torch.testing.assert_close(out[key][:, i], (1 - w) * prev[key][:, i] + w * cur[key][:, i],
                                       atol=1e-12, rtol=0)


def test_rotations_follow_the_slerp_arc():
    """Two rotations about one axis: slerp at weight w is the rotation by (1 - w) a + w b about it."""
    n, a, b = 5, 0.3, 1.9
    prev, cur = _world(2, n, 3), _world(2, n, 4)
    axis = torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64)
    axis = axis / axis.norm()
    prev["obj_rot"] = axis_angle_to_matrix((a * axis).expand(2, n, 3))
    cur["obj_rot"] = axis_angle_to_matrix((b * axis).expand(2, n, 3))
    prev["rot6d"] = matrix_to_rot6d(rotation_z(torch.full((2, n, 22), a, dtype=torch.float64)))
    cur["rot6d"] = matrix_to_rot6d(rotation_z(torch.full((2, n, 22), b, dtype=torch.float64)))
    out = crossfade_world(prev, cur)
    for i in range(n):
        angle = a + (b - a) * i / (n - 1)
        torch.testing.assert_close(out["obj_rot"][:, i], axis_angle_to_matrix(angle * axis).expand(2, 3, 3),
                                   atol=1e-9, rtol=0)
        torch.testing.assert_close(rot6d_to_matrix(out["rot6d"][:, i]),
                                   rotation_z(torch.tensor(angle, dtype=torch.float64)).expand(2, 22, 3, 3),
                                   atol=1e-9, rtol=0)
    mid = (a + b) / 2  # the midpoint frame of an odd overlap is the slerp midpoint
    torch.testing.assert_close(out["obj_rot"][:, n // 2], axis_angle_to_matrix(mid * axis).expand(2, 3, 3),
                               atol=1e-9, rtol=0)
    assert math.isclose(float(torch.linalg.det(out["obj_rot"][0, 1])), 1.0, abs_tol=1e-9)


def test_one_frame_keeps_the_previous_and_bad_inputs_are_named():
    prev, cur = _world(2, 1, 5), _world(2, 1, 6)
    out = crossfade_world(prev, cur)
    for key in WORLD_KEYS:
        torch.testing.assert_close(out[key], prev[key], atol=1e-9, rtol=0)
    with pytest.raises(ValueError, match="joints") as info:
        crossfade_world(prev, {**cur, "joints": cur["joints"][:, :, :5]})
    assert "\n" not in str(info.value)
    with pytest.raises(KeyError, match="contacts"):
        crossfade_world(prev, {k: v for k, v in cur.items() if k != "contacts"})
