"""Per-frame control channels of one sequence, built segment by segment.

:class:`Timeline` appends standing and walking segments (the body frame and both feet, via
:func:`~mamihoi.synthetic.gait.plan_walk`) and collects keyframes of the slower channels (posture, hand
weight, object offset in the body frame). :meth:`Timeline.channels` evaluates everything on all frames at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mamihoi.synthetic.body import POSTURE_SIZE
from mamihoi.synthetic.gait import GaitChannels, Path, Travel, left_of_heading, plan_walk
from mamihoi.synthetic.ik import keyframes

__all__ = ["Timeline", "Channels"]


@dataclass
class Channels(GaitChannels):
    """Everything the pose synthesis needs, per frame (``T`` frames): the gait fields of
    :class:`~mamihoi.synthetic.gait.GaitChannels` and

    Attributes:
        posture: ``[T, 5]``; hand_weight: ``[T]`` in [0, 1] (1 = palms on the grasps); object_offset:
            ``[T, 3]`` object origin in the body frame while attached; attached: ``[T]`` bool.
        segments: ``(name, start, stop)`` frame ranges in order.
    """

    posture: np.ndarray
    hand_weight: np.ndarray
    object_offset: np.ndarray
    attached: np.ndarray
    segments: list[tuple[str, int, int]]

    @property
    def num_frames(self) -> int:
        return len(self.body_yaw)


@dataclass
class _Keys:
    frames: list[float] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)

    def add(self, frame: float, value) -> None:
        if self.frames and frame < self.frames[-1]:
            raise ValueError(f"keyframe at {frame} before the previous one at {self.frames[-1]}")
        self.frames.append(float(frame))
        self.values.append(np.asarray(value, np.float64))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        return keyframes(np.array(self.frames), np.stack(self.values), t)


class Timeline:
    """Builds a sequence from segments, starting at rest with feet together.

    Args:
        xy: ``[2]`` initial body frame origin; yaw: initial body yaw.
        half_width: lateral ankle distance from the body origin, metres.
    """

    def __init__(self, xy: np.ndarray, yaw: float, *, half_width: float) -> None:
        self.half_width = half_width
        self.xy = np.asarray(xy, np.float64)
        self.yaw = float(yaw)
        self.frame = 0
        self._pieces: list[GaitChannels] = []
        self.segments: list[tuple[str, int, int]] = []
        self.posture = _Keys()
        self.hand = _Keys()
        self.offset = _Keys()
        self.attach_ranges: list[tuple[int, int]] = []
        self.posture.add(0, np.zeros(POSTURE_SIZE))
        self.hand.add(0, 0.0)

    def _feet(self) -> np.ndarray:
        left = left_of_heading(np.array(self.yaw))
        return np.stack([self.xy + self.half_width * left, self.xy - self.half_width * left])

    def stand(self, num_frames: int, name: str) -> tuple[int, int]:
        """Hold the body frame and feet for ``num_frames`` frames; returns the frame range."""
        n = int(num_frames)
        feet = self._feet()
        self._pieces.append(GaitChannels(
            body_xy=np.broadcast_to(self.xy, (n, 2)), body_yaw=np.full(n, self.yaw),
            foot_xy=np.broadcast_to(feet[:, None, :], (2, n, 2)), foot_yaw=np.full((2, n), self.yaw),
            foot_lift=np.zeros((2, n)), foot_pitch=np.zeros((2, n)), swinging=np.zeros((2, n), bool),
            bob=np.zeros(n), sway=np.zeros(n),
        ))
        return self._advance(n, name)

    def walk(self, path: Path, num_frames: int, num_steps: int, *, first_foot: int, travel: Travel,
             name: str) -> tuple[int, int]:
        """Walk along ``path`` (which must start at the current body origin, its tangent at ``travel``'s start
        angle in the current body frame); returns the frame range."""
        if np.linalg.norm(path.points[0] - self.xy) > 1e-6:
            raise ValueError(f"walk {name!r}: path starts at {path.points[0]}, body is at {self.xy}")
        start_yaw = path.angle[0] + np.pi / 2.0 - travel.start
        yaw_offset = 2.0 * np.pi * np.round((self.yaw - start_yaw) / (2.0 * np.pi))
        if abs(start_yaw + yaw_offset - self.yaw) > 1e-6:
            raise ValueError(f"walk {name!r}: path heading {start_yaw:.4f} does not continue yaw {self.yaw:.4f}")
        tracks = plan_walk(path, num_frames, num_steps, first_foot=first_foot, half_width=self.half_width,
                           travel=travel, yaw_offset=yaw_offset)
        self._pieces.append(tracks.gait())
        self.xy = tracks.body_xy[-1].copy()
        self.yaw = float(tracks.body_yaw[-1])  # the last frame stands at the path end, feet together
        return self._advance(num_frames, name)

    def _advance(self, n: int, name: str) -> tuple[int, int]:
        span = (self.frame, self.frame + n)
        self.segments.append((name, *span))
        self.frame += n
        return span

    def attach(self, start: int, stop: int) -> None:
        """The object moves with the body frame on frames ``[start, stop)``."""
        self.attach_ranges.append((start, stop))

    def channels(self) -> Channels:
        t = np.arange(self.frame, dtype=np.float64)
        attached = np.zeros(self.frame, dtype=bool)
        for start, stop in self.attach_ranges:
            attached[start:stop] = True
        offset = self.offset.evaluate(t) if self.offset.frames else np.zeros((self.frame, 3))
        gait = GaitChannels.concatenate(self._pieces)
        return Channels(
            **vars(gait), posture=self.posture.evaluate(t),
            hand_weight=self.hand.evaluate(t), object_offset=offset, attached=attached,
            segments=list(self.segments),
        )
