"""Footstep-planned walking: pinned stance feet, swing arcs, body between the feet."""

import numpy as np
import pytest

from mamihoi.synthetic.gait import (
    SIDESTEP_SHARE, STEP_TURN, Path, Travel, forward_of_heading, heading_of_direction, left_of_heading, plan_walk,
    steps_for_walk,
)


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
    tracks = plan_walk(path, 120, 6, first_foot=1, half_width=0.09, travel=Travel(np.pi if backward else 0.0))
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


def _lateral(tracks, frames=slice(None)) -> np.ndarray:
    """Left ankle minus right ankle along the body's left axis, metres ``[N]``."""
    left = left_of_heading(tracks.body_yaw[frames])
    return np.sum((tracks.foot_xy[0, frames] - tracks.foot_xy[1, frames]) * left, axis=-1)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_sideways_walk_steps_together_without_crossing_the_legs(side):
    """Travel(+-pi/2): the body faces across the path (the path at its left / right), the feet step together: the
    lateral advance per step is at most SIDESTEP_SHARE half widths, the stance never narrower than 1.1 half widths,
    stance feet pinned, and the walk ends with the feet side by side at the standing width."""
    w = 0.09
    path = Path([0.0, 0.0], [1.2, 0.0], [1.0, 0.0], [1.0, 0.0])
    travel = Travel(side * np.pi / 2.0)
    first = 0 if side > 0 else 1  # the foot on the side it goes to leads
    n = steps_for_walk(path, 0.4, half_width=w, travel=travel)
    assert n == int(np.ceil(1.2 / (SIDESTEP_SHARE * w))) + 1  # the sideways limit binds, not the 0.4 m step
    # the leading foot takes the second-to-last step (9 placements would leave it to the trailing one)
    assert n % 2 == 1 and steps_for_walk(path, 0.4, half_width=w, travel=travel, first_foot=first) == n + 1
    n += 1
    tracks = plan_walk(path, 20 * n, n, first_foot=first, half_width=w, travel=travel)
    facing = forward_of_heading(tracks.body_yaw)
    np.testing.assert_allclose(facing @ [1.0, 0.0], 0.0, atol=1e-9)
    np.testing.assert_allclose(left_of_heading(tracks.body_yaw) @ [1.0, 0.0], side, atol=1e-9)
    lateral = _lateral(tracks)
    assert lateral.min() >= 1.1 * w - 1e-9 and lateral.max() > 2.0 * w + 0.1  # out wide, closed, never crossed
    for foot in range(2):
        prints = tracks.footprints[foot]
        assert np.abs(np.diff(prints[:, 0])).max() <= 2.0 * SIDESTEP_SHARE * w + 1e-9  # a foot moves two advances
        stance = ~tracks.swinging[foot]
        still = stance[1:] & stance[:-1]
        assert np.linalg.norm(np.diff(tracks.foot_xy[foot], axis=0), axis=-1)[still].max() < 1e-9
    np.testing.assert_allclose(lateral[[0, -1]], 2.0 * w, atol=1e-9)
    np.testing.assert_allclose(tracks.body_xy[-1], [1.2, 0.0], atol=1e-9)


def test_turning_walk_turns_round_at_most_step_turn_per_step():
    """Travel(pi -> 0 over 1 m): the body starts walking backwards and ends facing along the path, its heading
    changing by at most STEP_TURN per placement; the turn takes more steps than the straight walk."""
    path = Path([0.0, 0.0], [2.5, 0.0], [1.0, 0.0], [1.0, 0.0])
    travel = Travel(np.pi, 0.0, 1.0)
    n = steps_for_walk(path, 0.4, half_width=0.09, travel=travel)
    assert n > steps_for_walk(path, 0.4, half_width=0.09)
    tracks = plan_walk(path, 20 * n, n, first_foot=0, half_width=0.09, travel=travel)
    facing = forward_of_heading(tracks.body_yaw)
    np.testing.assert_allclose(facing[0], [-1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(facing[-1], [1.0, 0.0], atol=1e-9)
    assert abs(tracks.body_yaw[-1] - tracks.body_yaw[0]) == pytest.approx(np.pi, abs=1e-9)
    # the heading turns one way: consecutive placements (either foot) in heading order, a step apart at most
    yaw = np.sort(np.concatenate([p[:, 2] for p in tracks.footprints]))
    assert np.diff(yaw).max() <= 1.05 * STEP_TURN  # the limit holds pointwise; a step spans a little of the ramp
    assert sum(len(p) - 1 for p in tracks.footprints) == n and _lateral(tracks).min() > 0.05


def test_travel_and_too_few_steps_are_clear_errors():
    with pytest.raises(ValueError, match="needs turn > 0"):
        Travel(np.pi, 0.0, 0.0)
    path = Path([0, 0], [1, 0], [1, 0], [1, 0])
    with pytest.raises(ValueError, match="too few for this walk's sideways"):
        plan_walk(path, 40, 3, first_foot=0, half_width=0.1, travel=Travel(np.pi / 2))
    # forward, nothing binds: equal steps as before, L / (n - 1)
    tracks = plan_walk(path, 40, 5, first_foot=0, half_width=0.1)
    np.testing.assert_allclose(np.sort(np.concatenate([p[1:, 0] for p in tracks.footprints])),
                               [0.25, 0.5, 0.75, 1.0, 1.0], atol=1e-9)
