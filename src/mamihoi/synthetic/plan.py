"""Sampling one sequence's plan: where the object and person start, the paths, the phase timing.

Phases: stand -> walk to the object (or start next to it) -> reach (hands blend onto the grasps while bending) ->
[carry: lift -> walk carrying -> put down] or [push / pull: walk holding it on the floor] -> release -> stand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.gait import Path, forward_of_heading
from mamihoi.synthetic.ik import rot_z
from mamihoi.synthetic.objects import Grasp, ObjectSpec
from mamihoi.synthetic.posture import LIFT_VIA, LiftPlan, Placement, solve_lift, solve_pick
from mamihoi.synthetic.timeline import Channels, Timeline

__all__ = ["SequencePlan", "plan_sequence", "NEAR_START_SHARE", "APPROACH_DISTANCE", "WALK_STEP", "STEP_SECONDS",
           "TRANSPORT_LENGTH", "MAX_TURN", "DURATIONS"]

# Timing and distances (seconds, metres, radians), drawn uniformly. Windows of 4 s cut every second should show
# manipulation, as in FullBodyManipulation: the person starts at the object (NEAR_START_SHARE) or a step or two
# away, grasps within about 2.5 s, and the transport takes most of the sequence.
NEAR_START_SHARE = 0.5
APPROACH_DISTANCE = (0.4, 0.9)  # from the pick stance, behind it
WALK_STEP = {"carry": (0.36, 0.44), "push": (0.32, 0.40), "pull": (0.28, 0.36)}  # times the subject's size
STEP_SECONDS = {"carry": (0.55, 0.68), "push": (0.55, 0.68), "pull": (0.6, 0.72)}
TRANSPORT_LENGTH = {"carry": (1.6, 3.2), "push": (1.4, 2.8), "pull": (1.1, 2.2)}
MAX_TURN = {"carry": 2.0 * np.pi / 3.0, "push": np.pi / 2.0, "pull": np.pi / 2.0}
DURATIONS = {"idle_start": (0.1, 0.3), "reach": (0.8, 1.05), "hold": (0.1, 0.2), "lift": (1.1, 1.4),
             "put": (1.1, 1.4), "release": (0.7, 0.9), "idle_end": (0.15, 0.35)}


@dataclass
class SequencePlan:
    """A sampled sequence before pose synthesis.

    Attributes:
        spec, action, scale, grasp: the object, the action, ``obj_scale`` and the hands' grasp.
        pick: placement holding the object on the floor; lift: the lift keyframes (``None`` unless
            ``action == "carry"``).
        object_xy, object_yaw: the object's initial floor position ``[2]`` and yaw.
        channels: the per-frame control channels.
        transport_start, transport_end: body ``(x, y, yaw)`` when the object starts / stops moving.
        fps: frames per second.
    """

    spec: ObjectSpec
    action: str
    scale: float
    grasp: Grasp
    pick: Placement
    lift: LiftPlan | None
    object_xy: np.ndarray
    object_yaw: float
    channels: Channels
    transport_start: np.ndarray
    transport_end: np.ndarray
    fps: int


def _rotate2(yaw: float, v) -> np.ndarray:
    return rot_z(np.array(yaw))[:2, :2] @ np.asarray(v, np.float64)


def _steps(length: float, step: float) -> int:
    return max(2, int(round(length / step)) + 1)


def _transport_path(start: np.ndarray, direction: np.ndarray, length: float, turn: float) -> Path:
    """A path of chord ``length`` leaving ``start`` along ``direction`` and ending turned by ``turn``."""
    chord = _rotate2(turn / 2.0, direction)
    return Path(start, start + length * chord, direction, _rotate2(turn, direction))


def plan_sequence(spec: ObjectSpec, action: str, body: BodyGeometry, rng: np.random.Generator, *,
                  fps: int = 30, max_seconds: float = 12.0) -> SequencePlan:
    """Sample the object placement, paths and timing of one ``action`` on ``spec`` for ``body``.

    Raises :class:`~mamihoi.synthetic.posture.PlacementError` when the body cannot hold the object
    (the caller picks another combination).
    """
    if action not in spec.actions:
        raise ValueError(f"object {spec.name!r} supports {spec.actions}, not {action!r}")
    s = body.height_scale
    scale = float(rng.uniform(*spec.scale_range))
    grasp = spec.grasp(action)
    walk_step = rng.uniform(*WALK_STEP[action]) * s
    transport_slot = rng.uniform(*STEP_SECONDS[action])
    if action == "carry":
        pick = solve_pick(body, spec, scale, grasp, knees_behind=0.08)
    else:
        pick = solve_pick(body, spec, scale, grasp, walk_step=walk_step)
    lift = solve_lift(body, spec, scale, grasp, pick, walk_step=walk_step) if action == "carry" else None

    object_yaw = float(rng.uniform(-np.pi, np.pi))
    object_xy = rng.uniform(-0.5, 0.5, size=2)
    # Object rest axes = body frame axes at the pick, so the body yaw equals the object yaw there.
    pick_yaw = object_yaw
    pick_xy = object_xy - _rotate2(pick_yaw, pick.offset[:2])
    near = rng.random() < NEAR_START_SHARE
    if near:  # already standing at the object: no approach walk
        start_xy, start_yaw = pick_xy, pick_yaw
    else:
        start_xy = pick_xy + _rotate2(pick_yaw, [rng.uniform(-0.4, 0.4), rng.uniform(*APPROACH_DISTANCE)])
        to_pick = pick_xy - start_xy
        start_dir = _rotate2(rng.uniform(-0.35, 0.35), to_pick / np.linalg.norm(to_pick))
        approach = Path(start_xy, pick_xy, start_dir, forward_of_heading(np.array(pick_yaw)))
        start_yaw = float(approach.angle[0] + np.pi / 2.0)

    approach_step, approach_slot = rng.uniform(0.45, 0.56) * s, rng.uniform(0.48, 0.58)
    direction = forward_of_heading(np.array(pick_yaw)) * (-1.0 if action == "pull" else 1.0)
    length = rng.uniform(*TRANSPORT_LENGTH[action])
    max_turn = MAX_TURN[action]
    turn = float(rng.choice([0.0, 1.0, 1.0]) * rng.uniform(-max_turn, max_turn))
    durations = {name: rng.uniform(*bounds) for name, bounds in DURATIONS.items()}
    fixed = sum(durations.values()) - (0.0 if action == "carry" else durations["lift"] + durations["put"])
    # at most one nominal step per footstep: a short approach in one long stride swings a knee into the object
    approach_steps = 0 if near else max(2, int(np.ceil(approach.length / approach_step)) + 1)
    for _ in range(8):  # shorten the transport until the whole sequence fits in max_seconds
        transport = _transport_path(pick_xy, direction, length, turn)
        transport_steps = _steps(transport.length, walk_step)
        total = fixed + approach_steps * approach_slot + transport_steps * transport_slot
        if total <= max_seconds - 0.1:
            break
        length *= 0.85
    else:
        raise ValueError(f"plan_sequence: cannot fit a {action} of {spec.name} into {max_seconds} s")

    def frames(seconds: float) -> int:
        return max(2, int(round(seconds * fps)))

    tl = Timeline(start_xy, start_yaw, half_width=body.half_width)
    zero, hands_off = np.zeros(5), 0.0
    tl.stand(frames(durations["idle_start"]), "idle_start")
    if not near:
        tl.walk(approach, frames(approach_steps * approach_slot), approach_steps, first_foot=int(rng.integers(2)),
                backward=False, name="approach")
    reach0, reach1 = tl.stand(frames(durations["reach"]), "reach")
    tl.posture.add(reach0, zero)
    tl.posture.add(reach1, pick.posture)
    tl.hand.add(reach0 + 0.1 * (reach1 - reach0), hands_off)
    tl.hand.add(reach1 - 1, 1.0)
    attach_start = reach1 - 1
    tl.offset.add(attach_start, pick.offset)
    tl.stand(frames(durations["hold"]), "hold")
    if lift is not None:
        lift0, lift1 = tl.stand(frames(durations["lift"]), "lift")
        via_frame = lift0 + LIFT_VIA * (lift1 - lift0)
        for frame, placement in ((lift0, pick), (via_frame, lift.via), (lift1, lift.carry)):
            tl.posture.add(frame, placement.posture)
            tl.offset.add(frame, placement.offset)
    transport_start = np.array([*tl.xy, tl.yaw])
    tl.walk(transport, frames(transport_steps * transport_slot), transport_steps, first_foot=int(rng.integers(2)),
            backward=action == "pull", name="transport")
    transport_end = np.array([*tl.xy, tl.yaw])
    if lift is not None:
        put0, put1 = tl.stand(frames(durations["put"]), "put")
        via_frame = put1 - LIFT_VIA * (put1 - put0)  # the lift played backwards
        for frame, placement in ((put0, lift.carry), (via_frame, lift.via), (put1, pick)):
            tl.posture.add(frame, placement.posture)
            tl.offset.add(frame, placement.offset)
    release0, release1 = tl.stand(frames(durations["release"]), "release")
    tl.attach(attach_start, release0 + 1)
    tl.hand.add(release0, 1.0)
    tl.hand.add(release0 + 0.7 * (release1 - release0), hands_off)
    tl.posture.add(release0, pick.posture)
    tl.posture.add(release1, zero)
    tl.stand(frames(durations["idle_end"]), "idle_end")
    return SequencePlan(spec=spec, action=action, scale=scale, grasp=grasp, pick=pick, lift=lift,
                        object_xy=object_xy, object_yaw=object_yaw, channels=tl.channels(),
                        transport_start=transport_start, transport_end=transport_end, fps=fps)
