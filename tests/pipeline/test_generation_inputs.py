"""Waypoints, poses and text: parsing from every source, and each bad input's one-line message."""

import json

import numpy as np
import pytest

from mamihoi.pipeline.cli import example_path
from mamihoi.pipeline.inputs import check_text, check_waypoints, parse_pose, read_waypoints

ROWS = [(30, 0.3, 0.0), (60, 0.7, 0.2), (90, 1.0, 0.5), (119, 1.2, 0.8)]


def test_list_json_csv_and_shipped_examples_agree(tmp_path):
    listed = read_waypoints(ROWS)
    (tmp_path / "w.json").write_text(json.dumps([list(r) for r in ROWS]))
    (tmp_path / "d.json").write_text(json.dumps({"waypoints": [{"frame": f, "x": x, "y": y} for f, x, y in ROWS]}))
    (tmp_path / "w.csv").write_text("frame,x,y\n" + "".join(f"{f},{x},{y}\n" for f, x, y in ROWS))
    np.testing.assert_array_equal(listed, np.array(ROWS, dtype=np.float64))
    for source in (tmp_path / "w.json", tmp_path / "d.json", tmp_path / "w.csv", example_path("json"),
                   example_path("csv")):
        np.testing.assert_array_equal(read_waypoints(source), listed)


@pytest.mark.parametrize("rows, message", [
    ([(0, 1.0, 0.0)], r"waypoint frame\(s\) \[0\] outside the sequence: frames run 1..119"),
    ([(120, 1.0, 0.0)], r"waypoint frame\(s\) \[120\] outside the sequence"),
    ([(60, 0.5, 0.0), (30, 0.6, 0.0)], "waypoint frames must increase: frame 30 follows frame 60"),
    ([(60, 0.5, 0.0), (60, 0.6, 0.0)], "waypoint frames must increase: frame 60 follows frame 60"),
])
def test_bad_frames_are_one_line_errors(rows, message):
    with pytest.raises(ValueError, match=message) as error:
        check_waypoints(read_waypoints(rows), 120, (0.0, 0.0))
    assert "\n" not in str(error.value)


def test_too_fast_path_warns_with_the_speed_it_needs():
    # 3 m in 30 frames = 1 s: 3.0 m/s; the second leg (0.3 m in 1 s) is walkable and must not warn
    with pytest.warns(UserWarning, match=r"frame 30: the object must move 3.00 m in 1.00 s \(3.0 m/s\)") as record:
        check_waypoints(read_waypoints([(30, 3.0, 0.0), (60, 3.3, 0.0)]), 120, (0.0, 0.0))
    assert len(record) == 1


def test_file_errors(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "w.txt").write_text("1,2,3")
    (tmp_path / "short.csv").write_text("frame,x,y\n10,1.0\n")
    (tmp_path / "frac.csv").write_text("10.5,1.0,2.0\n")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_waypoints(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="expected .json or .csv, got '.txt'"):
        read_waypoints(tmp_path / "w.txt")
    with pytest.raises(ValueError, match=r"item 0 must be \(frame, x, y\)"):
        read_waypoints(tmp_path / "short.csv")
    with pytest.raises(ValueError, match="frame must be a whole number"):
        read_waypoints(tmp_path / "frac.csv")
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_waypoints(tmp_path / "missing.json")


def test_text_and_pose():
    assert check_text(" lift it ") == ["lift it"] and check_text(["a", "b"]) == ["a", "b"]
    for empty in ("", "   ", [], ["ok", " "]):
        with pytest.raises(ValueError, match="text(\\[1\\])? is empty: describe the interaction"):
            check_text(empty)
    pose = parse_pose("1.5, -2, 90")
    assert (pose.x, pose.y, pose.yaw, pose.z) == (1.5, -2.0, 90.0, 0.0)
    pose = parse_pose({"position": [1, 2, 0.7], "yaw": 45})
    assert (pose.x, pose.y, pose.z, pose.yaw) == (1.0, 2.0, 0.7, 45.0)
    assert parse_pose((1, 2)).yaw is None and parse_pose(None) is None
    with pytest.raises(ValueError, match="object_pose: expected a number, got 'a'"):
        parse_pose("a,b")
