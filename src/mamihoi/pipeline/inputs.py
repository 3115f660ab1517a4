"""Validated generation inputs: text, waypoints (a list, a JSON or a CSV file), the object's pose and the start.

World frame: metres, z up, 30 frames per second (the training data's rate). Waypoints are ``(frame, x, y)``:
where the object's centre should be (x, y) at that frame. Every check fails with one line naming what was
wrong and what to do; a path faster than a person can carry an object is a warning giving the speed it needs.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Pose", "read_waypoints", "check_waypoints", "parse_pose", "check_text", "MAX_CARRY_SPEED", "FPS"]

FPS = 30
#: fastest object speed the path may ask for, m/s (a brisk walk while holding an object)
MAX_CARRY_SPEED = 1.5


@dataclass(frozen=True)
class Pose:
    """A position on (or above) the floor and a heading.

    Attributes:
        x, y: metres. z: height of the object's base above the floor (0 on the floor); unused for the body.
        yaw: degrees about z, counter-clockwise from +x (object: its rotation; body: the direction it faces).
    """

    x: float
    y: float
    yaw: float | None = None
    z: float = 0.0

    def to_dict(self) -> dict[str, float | None]:
        return {"x": self.x, "y": self.y, "z": self.z, "yaw": self.yaw}


def check_text(text: Any) -> list[str]:
    """One prompt or a list of prompts -> a non-empty list of non-empty strings."""
    prompts = [text] if isinstance(text, str) else list(text) if isinstance(text, Sequence) else None
    if not prompts:
        raise ValueError("text is empty: describe the interaction, e.g. text='a person lifts the box and carries it'")
    for i, prompt in enumerate(prompts):
        if not isinstance(prompt, str):
            raise TypeError(f"text[{i}] must be a string, got {type(prompt).__name__}")
        if not prompt.strip():
            raise ValueError(f"text{'' if len(prompts) == 1 else f'[{i}]'} is empty: describe the interaction, e.g. "
                             "'a person lifts the box and carries it'")
    return [p.strip() for p in prompts]


def _number(value: Any, what: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{what}: expected a finite number, got {value!r}")
    return out


def parse_pose(value: Any, what: str = "object_pose") -> Pose | None:
    """``None``, ``(x, y)``, ``(x, y, yaw_degrees)``, ``"x,y[,yaw]"`` or ``{"position": [x, y(, z)], "yaw": deg}``."""
    if value is None or isinstance(value, Pose):
        return value
    if isinstance(value, str):
        value = [v for v in value.replace(",", " ").split() if v]
    if isinstance(value, Mapping):
        position = value.get("position", [value.get("x"), value.get("y")])
        if not isinstance(position, Sequence) or len(position) not in (2, 3):
            raise ValueError(f"{what}: 'position' must be [x, y] or [x, y, z] in metres, got {position!r}")
        yaw = value.get("yaw", value.get("heading"))
        return Pose(_number(position[0], f"{what} x"), _number(position[1], f"{what} y"),
                    None if yaw is None else _number(yaw, f"{what} yaw"),
                    _number(position[2], f"{what} z") if len(position) == 3 else 0.0)
    if isinstance(value, Sequence) and len(value) in (2, 3):
        numbers = [_number(v, what) for v in value]
        return Pose(numbers[0], numbers[1], numbers[2] if len(numbers) == 3 else None)
    raise ValueError(f"{what}: expected (x, y) or (x, y, yaw_degrees) in metres / degrees, got {value!r}")


def _rows_from_file(path: Path) -> list:
    if not path.is_file():
        raise FileNotFoundError(f"waypoints file {path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"waypoints file {path}: not valid JSON ({error.msg}, line {error.lineno})") from None
        rows = data.get("waypoints") if isinstance(data, Mapping) else data
        if not isinstance(rows, list):
            raise ValueError(f"waypoints file {path}: expected a list of waypoints or {{\"waypoints\": [...]}}")
        return rows
    if suffix == ".csv":
        with path.open(newline="") as handle:
            lines = [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
        if lines and [c.strip().lower() for c in lines[0]] == ["frame", "x", "y"]:
            lines = lines[1:]
        return lines
    raise ValueError(f"waypoints file {path}: expected .json or .csv, got {suffix or 'no extension'!r}")


def read_waypoints(source: Any) -> np.ndarray:
    """Waypoints as ``[K, 3]`` float64 rows ``(frame, x, y)`` (frames are integers).

    Args:
        source: None (no waypoints), a list of ``(frame, x, y)`` or ``{"frame", "x", "y"}`` items, or a
            ``.json`` (such a list, or ``{"waypoints": [...]}``) / ``.csv`` (columns ``frame,x,y``) file.
    """
    if source is None:
        return np.zeros((0, 3))
    if isinstance(source, (str, os.PathLike)):
        where, rows = f"waypoints file {source}", _rows_from_file(Path(source).expanduser())
    elif isinstance(source, np.ndarray) or isinstance(source, Sequence):
        where, rows = "waypoints", list(source)
    else:
        raise TypeError(f"waypoints: expected a list of (frame, x, y) or a .json / .csv path, got "
                        f"{type(source).__name__}")
    out = np.zeros((len(rows), 3))
    for i, row in enumerate(rows):
        if isinstance(row, Mapping):
            row = [row.get("frame"), row.get("x"), row.get("y")]
        if not isinstance(row, (Sequence, np.ndarray)) or isinstance(row, str) or len(row) != 3:
            raise ValueError(f"{where}: item {i} must be (frame, x, y), got {row!r}")
        frame = _number(row[0], f"{where}: item {i} frame")
        if frame != int(frame):
            raise ValueError(f"{where}: item {i} frame must be a whole number, got {row[0]!r}")
        out[i] = [frame, _number(row[1], f"{where}: item {i} x"), _number(row[2], f"{where}: item {i} y")]
    return out


def check_waypoints(waypoints: np.ndarray, num_frames: int, start_xy: Sequence[float], *,
                    max_speed: float = MAX_CARRY_SPEED) -> tuple[np.ndarray, np.ndarray]:
    """Check waypoints against a sequence of ``num_frames`` frames whose object starts at ``start_xy``.

    Returns ``(frames [K] int64, xy [K, 2] float64)``. Raises ValueError for a frame outside
    ``1..num_frames - 1`` or frames that do not increase; warns (``UserWarning``) for a segment the object
    would have to cover faster than ``max_speed`` m/s.
    """
    frames = waypoints[:, 0].astype(np.int64)
    xy = waypoints[:, 1:3].astype(np.float64)
    outside = [int(f) for f in frames if not 1 <= f <= num_frames - 1]
    if outside:
        raise ValueError(f"waypoint frame(s) {outside} outside the sequence: frames run 1..{num_frames - 1} for "
                         f"num_frames={num_frames} (frame 0 is the start pose)")
    steps = np.diff(frames)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0])
        raise ValueError(f"waypoint frames must increase: frame {int(frames[i + 1])} follows frame {int(frames[i])} "
                         f"(item {i + 1})")
    path_frames = np.concatenate([[0], frames])
    path = np.concatenate([np.asarray(start_xy, np.float64).reshape(1, 2), xy])
    seconds = np.diff(path_frames) / FPS
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / np.maximum(seconds, 1e-9)
    for k in np.flatnonzero(speed > max_speed):
        warnings.warn(f"waypoint at frame {int(frames[k])}: the object must move "
                      f"{speed[k] * seconds[k]:.2f} m in {seconds[k]:.2f} s ({speed[k]:.1f} m/s), faster than a "
                      f"person carries it (about {max_speed:g} m/s): give it more frames", UserWarning, stacklevel=2)
    return frames, xy
