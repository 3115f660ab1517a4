"""The default start: behind the object on the line of its path's first leg, facing along it; recorded as used."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from mamihoi.pipeline.start import MIN_LEG, RULES, START_DISTANCE, default_start

FAST = {"steps": 2, "num_frames": 24}


def _box(yaw_deg: float = 0.0, centre=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 0.6 x 0.45 x 0.55 m box turned by ``yaw_deg``: posed vertices, centre, rotation."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    vertices = trimesh.creation.box(extents=(0.6, 0.45, 0.55)).vertices @ rot.T + [*centre, 0.275]
    return vertices, np.array([*centre, 0.275]), rot


@pytest.mark.parametrize(("direction", "extent"), [((1, 0), 0.3), ((0, 1), 0.225), ((-1, 0), 0.3),
                                                    ((1, 1), 0.525 / math.sqrt(2))])
def test_the_body_stands_behind_the_box_facing_the_first_leg(direction, extent):
    """Axis-aligned box at the origin: the body on the line of the leg, START_DISTANCE beyond the footprint's far
    side (the support of the rectangle along -d: |dx| 0.3 + |dy| 0.225), facing along the leg."""
    vertices, centre, rot = _box()
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    pose, rule = default_start(vertices, centre, rot, np.array([0.8 * d, 1.5 * d]))
    np.testing.assert_allclose([pose.x, pose.y], -(extent + START_DISTANCE) * d, atol=1e-9)
    assert pose.yaw == pytest.approx(math.degrees(math.atan2(d[1], d[0])))
    assert rule == "path" and RULES[rule].startswith("default: behind the object")


def test_any_yaw_and_direction_a_near_first_waypoint_and_no_path():
    """Turned box, eight directions: the body is START_DISTANCE from the footprint's farthest point behind the
    centre along the leg, never over the footprint; a first waypoint within MIN_LEG gives no direction (the next
    does); an object that stays gets the body on its rest +y side, facing it."""
    vertices, centre, rot = _box(yaw_deg=30.0, centre=(1.0, -2.0))
    for k in range(8):
        d = np.array([math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)])
        near = centre[:2] + 0.5 * MIN_LEG * np.array([0.0, 1.0])
        pose, rule = default_start(vertices, centre, rot, np.array([near, centre[:2] + d]))
        body = np.array([pose.x, pose.y])
        offset = body - centre[:2]
        np.testing.assert_allclose(offset / np.linalg.norm(offset), -d, atol=1e-9)  # behind, on the leg's line
        behind = np.max((vertices[:, :2] - centre[:2]) @ -d)
        assert np.linalg.norm(offset) == pytest.approx(behind + START_DISTANCE)
        assert pose.yaw == pytest.approx(math.degrees(math.atan2(d[1], d[0]))) and rule == "path"
    pose, rule = default_start(vertices, centre, rot, np.zeros((0, 2)))
    facing = np.array([math.cos(math.radians(pose.yaw)), math.sin(math.radians(pose.yaw))])
    np.testing.assert_allclose(facing, -rot[:2, 1], atol=1e-9)  # faces the object's rest -y
    assert rule == "still" and (np.array([pose.x, pose.y]) - centre[:2]) @ rot[:2, 1] > 0.225


def test_inputs_record_the_start_used(pipe):
    """inputs.json holds the start the body stood at and how it was chosen, for all three ways."""
    path = [(10, 0.0, 0.4), (23, 0.0, 0.8)]  # +y from the object at the origin
    chosen = pipe("push the box", "smallbox", waypoints=path, seed=0, **FAST).inputs[0]
    assert chosen["start_rule"] == RULES["path"]
    start = chosen["start"]
    assert start["x"] == pytest.approx(0.0, abs=1e-9) and start["y"] < -START_DISTANCE and start["yaw"] == 90.0
    given = pipe("push the box", "smallbox", waypoints=path, start=(1.0, 0.0), seed=0, **FAST).inputs[0]
    assert given["start_rule"] == RULES["given_position"]
    assert given["start"]["yaw"] == pytest.approx(180.0, abs=0.5)  # facing the object's centre from +x
    headed = pipe("push the box", "smallbox", waypoints=path, start="1,0,-45", seed=0, **FAST).inputs[0]
    assert headed["start_rule"] == RULES["given"] and headed["start"]["yaw"] == -45.0
    still = pipe("push the box", "smallbox", seed=0, **FAST).inputs[0]
    assert still["start_rule"] == RULES["still"]


def test_with_the_default_start_every_direction_is_the_straight_ahead_case(pipe):
    """Eight 0.6 m paths around the object, the object turned with its path: with the default start the scene of
    every direction is the straight-ahead one turned about z, so the model gets the same window and samples the
    same motion (the same seed): equal canonical samples and end errors, the world motion turned with the path.
    (That a trained model's errors are small is the benchmark's: benchmarks/bench_directions.py.)"""
    samples, errors, ends = [], [], []
    for k in range(8):
        a = k * 45.0
        d = np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
        path = [(8, *(0.2 * d)), (16, *(0.4 * d)), (23, *(0.6 * d))]
        result = pipe("carry the box", "smallbox", object_pose=(0.0, 0.0, a), waypoints=path, seed=3, **FAST)
        assert math.cos(math.radians(result.inputs[0]["start"]["yaw"] - a)) == pytest.approx(1.0)  # along the path
        end = result.arrays[0]["obj_com"][-1, :2]
        samples.append(result.sample[0].numpy())
        errors.append(float(np.linalg.norm(end - 0.6 * d)))
        c, s = math.cos(math.radians(-a)), math.sin(math.radians(-a))
        ends.append(np.array([[c, -s], [s, c]]) @ end)  # turned back onto the straight-ahead path
    for k in range(1, 8):
        np.testing.assert_allclose(samples[k], samples[0], atol=2e-4)
        np.testing.assert_allclose(ends[k], ends[0], atol=1e-3)
    assert max(errors) <= min(errors) + 1e-3
