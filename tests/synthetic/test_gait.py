"""Footstep-planned walking: pinned stance feet, swing arcs, body between the feet."""

import numpy as np
import pytest

from mamihoi.synthetic.gait import Path, forward_of_heading, heading_of_direction, left_of_heading, plan_walk


def test_heading_conventions():
    yaw = np.linspace(-3, 3, 13)
    np.testing.assert_allclose(forward_of_heading(np.zeros(())), [0.0, -1.0], atol=1e-12)  # rest faces -y
    np.testing.assert_allclose(left_of_heading(np.zeros(())), [1.0, 0.0], atol=1e-12)  # left is +x
    back = heading_of_direction(forward_of_heading(yaw))
    np.testing.assert_allclose(np.cos(back - yaw), 1.0, atol=1e-12)


def test_path_arc_length_and_ends():
    path = Path([0, 0], [2, 0], [1, 0], [1, 0])
    assert path.length == pytest.approx(2.0, rel=1e-6)
    xy, angle = path.at(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(xy, [[0, 0], [1, 0], [2, 0]], atol=1e-6)
    np.testing.assert_allclose(angle, 0.0, atol=1e-9)


@pytest.mark.parametrize("backward", [False, True])
def test_walk_pins_stance_feet_and_ends_feet_together(backward):
    start, direction = np.array([0.5, -1.0]), np.array([0.6, 0.8])
    path = Path(start, start + 2.0 * direction + [0.5, -0.3], direction, [1.0, 0.0])
    tracks = plan_walk(path, 120, 6, first_foot=1, half_width=0.09, backward=backward)
    for foot in range(2):
        stance = ~tracks.swinging[foot]
        step = np.linalg.norm(np.diff(tracks.foot_xy[foot], axis=0), axis=-1)
        still = stance[1:] & stance[:-1]
        assert step[still].max() < 1e-9  # zero sliding by construction
        assert np.all(tracks.foot_lift[foot][stance] < 1e-9)
        assert tracks.foot_lift[foot].max() == pytest.approx(0.07, rel=0.05)
    # Feet side by side around the body frame at both ends; the body ends at the path end.
    for t in (0, -1):
        mid = tracks.foot_xy[:, t].mean(0)
        np.testing.assert_allclose(mid, tracks.body_xy[t], atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(tracks.foot_xy[0, t] - tracks.foot_xy[1, t]), 0.18, atol=1e-9)
    np.testing.assert_allclose(tracks.body_xy[-1], path.points[-1], atol=1e-9)
    # Facing: along the path, or against it when walking backwards.
    facing = forward_of_heading(tracks.body_yaw[60])
    xy, angle = path.at(np.array(path.length / 2))
    along = np.array([np.cos(angle), np.sin(angle)])
    assert (facing @ along < 0) == backward
    assert [len(p) for p in tracks.footprints] == [4, 4]  # start + 3 placements each


def test_walk_rejects_bad_step_counts():
    path = Path([0, 0], [1, 0], [1, 0], [1, 0])
    with pytest.raises(ValueError, match="num_steps"):
        plan_walk(path, 40, 1, first_foot=0, half_width=0.1)
    with pytest.raises(ValueError, match="too few"):
        plan_walk(path, 5, 4, first_foot=0, half_width=0.1)
