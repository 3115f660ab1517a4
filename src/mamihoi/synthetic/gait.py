"""Paths on the floor and footstep-planned walking along them.

A :class:`Path` is a planar cubic Bezier curve, resampled by arc length. :func:`plan_walk` places footsteps
alternately left/right along it (a half step, full steps, a closing step that brings the feet together), pins
each foot at its footprint for the whole stance and swings it along a low arc, and moves the body frame
(the point between the feet) smoothly along the path. The body need not face along the path: a
:class:`Travel` gives the path's direction in the body frame (forward, backwards, sideways, or turning from
one to another while walking), and steps shorten where the body steps sideways or turns
(:func:`step_limit`). Loops run over footsteps, never over frames.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from mamihoi.synthetic.ik import smootherstep, smoothstep

__all__ = [
    "Path", "Travel", "GaitChannels", "WalkTracks", "plan_walk", "steps_for_walk", "step_limit", "heading_of_direction",
    "forward_of_heading", "left_of_heading", "SIDESTEP_SHARE", "STEP_TURN",
]

#: a step advances the body across itself (sideways) by at most this share of the standing half width ``w``.
#: Sideways the feet step together: each stance widens outward by half the lateral advance, so the leading foot
#: steps out to ``2 w + 2 a`` and the trailing one closes back to ``2 w`` (half a step short at the closing step:
#: ``2 w - a / 2 >= 1.1 w``); the legs never cross
SIDESTEP_SHARE = 1.8
#: body heading change per step at most (radians; each foot turns twice this in its swing, a pivot step)
STEP_TURN = 0.6


def forward_of_heading(yaw: np.ndarray) -> np.ndarray:
    """Floor direction the body faces at body yaw ``yaw`` (rest facing is -y). ``[...] -> [..., 2]``."""
    return np.stack([np.sin(yaw), -np.cos(yaw)], axis=-1)


def left_of_heading(yaw: np.ndarray) -> np.ndarray:
    """The body's left (rest left is +x) at body yaw ``yaw``. ``[...] -> [..., 2]``."""
    return np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def heading_of_direction(direction: np.ndarray) -> np.ndarray:
    """Body yaw that faces the floor direction ``[..., 2]`` (inverse of :func:`forward_of_heading`)."""
    return np.arctan2(direction[..., 1], direction[..., 0]) + np.pi / 2.0


@dataclass(frozen=True)
class Travel:
    """The walking direction in the body frame along a walk: the path tangent's angle, radians counter-clockwise
    from the body's forward (0 forward, pi backwards, pi / 2 towards the body's left). It is ``start`` at the path
    start and eases to ``end`` (default ``start``) over the first ``turn`` metres of the path (smootherstep),
    so the body turns while it walks; the body yaw is the tangent's yaw minus this angle. ``max_turn`` bounds the
    body's heading change per step (radians; ``inf``: steps as long as the step length allows, whatever the
    curvature)."""

    start: float = 0.0
    end: float | None = None
    turn: float = 0.0
    max_turn: float = STEP_TURN

    def __post_init__(self) -> None:
        if self.end is not None and self.end != self.start and not self.turn > 0.0:
            raise ValueError(f"Travel: turning from {self.start:.3f} to {self.end:.3f} rad needs turn > 0 metres, "
                             f"got {self.turn}")

    def at(self, s: np.ndarray) -> np.ndarray:
        """The angle at arc lengths ``s [...]`` (metres)."""
        s = np.asarray(s, np.float64)
        if self.end is None or self.end == self.start:
            return np.full(s.shape, float(self.start))
        return self.start + (self.end - self.start) * smootherstep(s / self.turn)


class Path:
    """A planar cubic Bezier ``P0 -> P3`` with end tangents, resampled by arc length.

    Args:
        start, end: ``[2]`` end points, metres.
        start_dir, end_dir: ``[2]`` tangent directions at the ends (normalised here).
        tension: control-point distance as a fraction of the chord.
        samples: resolution of the arc-length table.
    """

    def __init__(self, start, end, start_dir, end_dir, *, tension: float = 0.35, samples: int = 512) -> None:
        p0, p3 = np.asarray(start, np.float64), np.asarray(end, np.float64)
        d0 = np.asarray(start_dir, np.float64) / np.linalg.norm(start_dir)
        d3 = np.asarray(end_dir, np.float64) / np.linalg.norm(end_dir)
        k = tension * float(np.linalg.norm(p3 - p0))
        p1, p2 = p0 + k * d0, p3 - k * d3
        u = np.linspace(0.0, 1.0, samples)[:, None]
        points = (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * p1 + 3 * (1 - u) * u ** 2 * p2 + u ** 3 * p3
        tangents = 3 * (1 - u) ** 2 * (p1 - p0) + 6 * (1 - u) * u * (p2 - p1) + 3 * u ** 2 * (p3 - p2)
        tangents[0], tangents[-1] = d0, d3  # exact end directions (also for zero-length chords)
        self.points = points
        self.arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        self.angle = np.unwrap(np.arctan2(tangents[:, 1], tangents[:, 0]))

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point ``[..., 2]`` and tangent angle ``[...]`` at arc length ``s`` (clipped to the path)."""
        s = np.clip(np.asarray(s, np.float64), 0.0, self.length)
        xy = np.stack([np.interp(s, self.arc, self.points[:, d]) for d in range(2)], axis=-1)
        return xy, np.interp(s, self.arc, self.angle)


@dataclass
class GaitChannels:
    """Per-frame body frame and feet of ``N`` frames (a walk, a stand, or a whole sequence).

    Attributes:
        body_xy: ``[N, 2]`` body frame origin (between the feet); ``body_yaw``: ``[N]`` body yaw.
        foot_xy: ``[2, N, 2]`` ankle floor positions (left, right); ``foot_yaw``: ``[2, N]``;
            ``foot_lift``: ``[2, N]`` swing height above the standing height, metres; ``foot_pitch``: ``[2, N]``
            heel-off angle, radians (the foot turns about its toe joint before lifting off, back to flat in
            the swing).
        swinging: ``[2, N]`` bool, foot in its swing phase.
        bob: ``[N]`` pelvis drop from the gait, metres (>= 0); ``sway``: ``[N]`` pelvis shift to the left.
    """

    body_xy: np.ndarray
    body_yaw: np.ndarray
    foot_xy: np.ndarray
    foot_yaw: np.ndarray
    foot_lift: np.ndarray
    foot_pitch: np.ndarray
    swinging: np.ndarray
    bob: np.ndarray
    sway: np.ndarray

    FOOT_FIELDS = ("foot_xy", "foot_yaw", "foot_lift", "foot_pitch", "swinging")  # frames on axis 1

    def gait(self) -> GaitChannels:
        """Just the gait fields (drops a subclass's extras)."""
        return GaitChannels(**{f.name: getattr(self, f.name) for f in fields(GaitChannels)})

    @staticmethod
    def concatenate(pieces: list[GaitChannels]) -> GaitChannels:
        """The pieces one after the other in time."""
        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in pieces], axis=int(name in GaitChannels.FOOT_FIELDS))

        return GaitChannels(**{f.name: joined(f.name) for f in fields(GaitChannels)})


@dataclass
class WalkTracks(GaitChannels):
    """The gait of a walk over frames ``[start, stop)`` (``N = stop - start``), and its footprints: per foot,
    the ``[K, 3]`` (x, y, yaw) stance placements in order (the first is the start)."""

    footprints: list[np.ndarray]


def step_limit(path: Path, travel: Travel, half_width: float) -> np.ndarray:
    """The longest body advance per step ``[S]`` (metres, ``inf`` where unbounded) at the path's arc-length
    samples ``path.arc``: a step advances at most ``SIDESTEP_SHARE * half_width`` across the body, and the body
    turns at most ``travel.max_turn`` per step (path curvature and travel turning together)."""
    beta = travel.at(path.arc)
    yaw = path.angle - beta
    turn_rate = np.abs(np.gradient(yaw, path.arc)) if path.length > 0 else np.zeros_like(yaw)
    with np.errstate(divide="ignore"):
        sideways = SIDESTEP_SHARE * half_width / np.abs(np.sin(beta))
        turning = travel.max_turn / turn_rate
    return np.minimum(sideways, turning)


def _effort(path: Path, limit: np.ndarray, step: float) -> np.ndarray:
    """Cumulative steps ``[S]`` to reach each arc-length sample taking steps of ``min(step, limit)``."""
    density = 1.0 / np.minimum(step, limit)
    return np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(path.arc))])


def steps_for_walk(path: Path, step: float, *, half_width: float, travel: Travel = Travel(),
                   first_foot: int | None = None) -> int:
    """Foot placements for :func:`plan_walk` to walk ``path`` with a nominal body advance of ``step`` metres per
    step, shorter where :func:`step_limit` requires (at least 2). With ``first_foot``, a walk that ends sideways
    gets one more placement when needed so that its second-to-last step is the leading foot's (the foot on the
    side it goes to), and the last one closes the stance."""
    n = max(2, int(np.ceil(_effort(path, step_limit(path, travel, half_width), step)[-1] - 1e-9)) + 1)
    end = float(np.sin(travel.at(np.array(path.length))))
    if first_foot is not None and abs(end) > 0.5:
        lead = 0 if end > 0 else 1
        if (first_foot if (n - 1) % 2 == 1 else 1 - first_foot) != lead:
            n += 1
    return n


def _step_targets(path: Path, num_steps: int, limit: np.ndarray) -> np.ndarray:
    """Arc lengths ``[num_steps]`` of the placements: ``num_steps - 1`` steps as long as possible under ``limit``,
    equal where no limit binds; the last two both at the path end (the closing step)."""
    length = path.length
    if length <= 0.0:
        return np.zeros(num_steps)
    needed = _effort(path, limit, np.inf)[-1]
    if needed > num_steps - 1 + 1e-6:
        raise ValueError(f"plan_walk: {num_steps} steps are too few for this walk's sideways or turning part "
                         f"(it needs at least {int(np.ceil(needed)) + 1})")
    lo, hi = np.log(1e-4), np.log(1e4)  # log of the nominal step: its walk takes num_steps - 1 steps
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _effort(path, limit, np.exp(mid))[-1] > num_steps - 1 else (lo, mid)
    effort = _effort(path, limit, np.exp(hi))
    j = np.minimum(np.arange(1, num_steps + 1), num_steps - 1) * effort[-1] / (num_steps - 1)
    return np.minimum(np.interp(j, effort, path.arc), length)


def plan_walk(
    path: Path,
    num_frames: int,
    num_steps: int,
    *,
    first_foot: int,
    half_width: float,
    travel: Travel = Travel(),
    yaw_offset: float = 0.0,
    swing_height: float = 0.07,
    heel_off: float = 0.35,
    bob: float = 0.012,
    sway: float = 0.015,
) -> WalkTracks:
    """Walk the whole path in ``num_frames`` frames with ``num_steps`` steps (>= 2), feet together at both ends.

    Step ``j`` (1-based) moves foot ``first_foot`` for odd ``j`` and the other one for even ``j`` to the arc
    length ``s_j``: equally spaced (``s_j = min(L, L j / (num_steps - 1))``) where :func:`step_limit` does not
    bind, shorter where it does. A step swings from 10 % to 95 % of its time slot, so both feet are down for the
    rest (double support). The body yaw is the path tangent's yaw minus ``travel``'s angle (facing along the
    path for the default, against it for ``Travel(np.pi)``), plus ``yaw_offset`` (used to keep yaw continuous
    across segments).

    Args:
        path: the floor path of the body frame.
        num_frames: frames of the walk (>= 2 * num_steps).
        num_steps: number of foot placements (:func:`steps_for_walk` gives enough for a step length).
        first_foot: 0 = left foot steps first, 1 = right.
        half_width: lateral distance of each ankle from the path, metres.
        travel: the path's direction in the body frame along the walk (see :class:`Travel`).
        yaw_offset: added to every yaw (multiples of 2 pi).
        swing_height: peak ankle lift during a swing, metres.
        heel_off: peak heel-off angle at lift-off, radians.
        bob, sway: pelvis vertical dip at double support and lateral shift towards the stance foot, metres.
    """
    if num_steps < 2:
        raise ValueError(f"plan_walk: num_steps must be >= 2, got {num_steps}")
    if num_frames < 2 * num_steps:
        raise ValueError(f"plan_walk: {num_frames} frames are too few for {num_steps} steps")
    t = np.arange(num_frames, dtype=np.float64)
    slot = num_frames / num_steps

    def yaw_at(s: np.ndarray) -> np.ndarray:
        _, angle = path.at(s)
        return angle + np.pi / 2.0 - travel.at(s) + yaw_offset

    def place(s: float, foot: int, widen: float = 0.0) -> np.ndarray:
        xy, _ = path.at(s)
        yaw = float(yaw_at(np.array(s)))
        side = 1.0 if foot == 0 else -1.0
        return np.array([*(xy + side * (half_width + widen) * left_of_heading(np.array(yaw))), yaw])

    targets = _step_targets(path, num_steps, step_limit(path, travel, half_width))
    # step-together sideways: each placement widens by half its lateral advance; the last two close the stance
    widen = 0.5 * np.diff(targets, prepend=0.0) * np.abs(np.sin(travel.at(targets)))
    widen[-2:] = 0.0
    prints = [[place(0.0, 0)], [place(0.0, 1)]]
    foot_pose = np.stack([np.broadcast_to(prints[f][0], (num_frames, 3)).copy() for f in range(2)])
    lift = np.zeros((2, num_frames))
    pitch = np.zeros((2, num_frames))
    swinging = np.zeros((2, num_frames), dtype=bool)
    feet_s = [0.0, 0.0]
    body_s = np.zeros(num_frames)
    for j, (s_j, widen_j) in enumerate(zip(targets.tolist(), widen.tolist()), start=1):
        foot = first_foot if j % 2 == 1 else 1 - first_foot
        begin = (j - 1) * slot
        u = (t - begin) / slot
        horizontal = smootherstep((u - 0.15) / 0.7)[:, None]  # done before the foot is back down
        arc = np.clip((u - 0.1) / 0.85, 0.0, 1.0)
        new = place(s_j, foot, widen_j)
        old = prints[foot][-1]
        active = u >= 0.0
        foot_pose[foot, active] = old + (new - old) * horizontal[active]
        in_swing = (arc > 0.0) & (arc < 1.0)
        lift[foot] += swing_height * np.sin(np.pi * arc) ** 2
        # Heel-off: rises during the preceding double support (from the walk's start for the first step),
        # peaks as the foot leaves the floor and is gone by mid-swing.
        rise_start = max(-0.3, -begin / slot)
        rise = smoothstep((u - rise_start) / (0.15 - rise_start))
        fall = 1.0 - smoothstep((u - 0.15) / 0.45)
        pitch[foot] += heel_off * np.minimum(rise, fall) * (0.5 if j in (1, num_steps) else 1.0)
        swinging[foot] |= in_swing
        prints[foot].append(new)
        # The body frame advances by the change of the feet's mean arc length, eased over two slots.
        previous_mid = 0.5 * (feet_s[0] + feet_s[1])
        feet_s[foot] = s_j
        increment = 0.5 * (feet_s[0] + feet_s[1]) - previous_mid
        centre = begin + 0.5 * slot
        lo, hi = max(0.0, centre - slot), min(num_frames - 1.0, centre + slot)
        body_s += increment * smoothstep((t - lo) / (hi - lo))
    body_xy, _ = path.at(body_s)
    body_yaw = yaw_at(body_s)
    phase = t / slot
    envelope = smoothstep(t / (0.5 * slot)) * smoothstep((num_frames - 1 - t) / (0.5 * slot))
    side_first = 1.0 if first_foot == 0 else -1.0
    return WalkTracks(
        body_xy=body_xy,
        body_yaw=body_yaw,
        foot_xy=foot_pose[..., :2],
        foot_yaw=foot_pose[..., 2],
        foot_lift=lift,
        foot_pitch=pitch,
        swinging=swinging,
        bob=bob * envelope * (0.5 + 0.5 * np.cos(2.0 * np.pi * phase)),
        sway=-side_first * sway * envelope * np.sin(np.pi * phase),
        footprints=[np.stack(p) for p in prints],
    )
