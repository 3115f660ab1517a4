"""Sampling one sequence's plan: where the object and person start, the paths, the phase timing.

Phases: stand -> walk to the object (or start next to it) -> reach (hands blend onto the grasps while bending) ->
[carry: lift -> walk carrying -> put down] or [push / pull: walk holding it on the floor] -> release -> stand.

Where the object goes is drawn relative to the person at the grasp (:func:`sample_transport`): a person walks up
to an object from wherever they happen to be, and where it must go does not depend on that, so a carry's
bearing is uniform around the body and its distance uniform in ``TRANSPORT_LENGTH``. Ahead (within 45 degrees)
they walk forward. To the side or behind, a short move (up to ``STEPPING_LENGTH``) keeps the heading, stepping
sideways or walking backwards, and a longer one turns while walking until the body faces along the path
(turning around with the object). A push goes ahead (within 20 degrees), a pull behind, walking backwards.
An object that can be pushed and pulled is pushed when it must go ahead, pulled when it must go behind and carried
when it must go to a side (:func:`choose_action`), so every direction keeps its share whatever the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.gait import Path, Travel, forward_of_heading, steps_for_walk
from mamihoi.synthetic.ik import rot_z
from mamihoi.synthetic.objects import Grasp, ObjectSpec
from mamihoi.synthetic.posture import LIFT_VIA, LiftPlan, Placement, PlacementError, solve_lift, solve_pick
from mamihoi.synthetic.timeline import Channels, Timeline

__all__ = ["SequencePlan", "Transport", "plan_sequence", "sample_transport", "choose_action", "NEAR_START_SHARE", "APPROACH_DISTANCE",
           "WALK_STEP", "STEP_SECONDS", "TRANSPORT_LENGTH", "STEPPING_LENGTH", "MAX_TURN", "DURATIONS",
           "FORWARD_BEARING", "PUSH_PULL_SPREAD", "TURN_DISTANCE"]

# Timing and distances (seconds, metres, radians), drawn uniformly. Windows of 4 s cut every second should show
# manipulation, as in FullBodyManipulation: the person starts at the object (NEAR_START_SHARE) or a step or two
# away, grasps within about 2.5 s, and the transport takes most of the sequence.
NEAR_START_SHARE = 0.5
APPROACH_DISTANCE = (0.4, 0.9)  # from the pick stance, behind it
WALK_STEP = {"carry": (0.36, 0.44), "push": (0.32, 0.40), "pull": (0.28, 0.36)}  # times the subject's size
STEP_SECONDS = {"carry": (0.55, 0.68), "push": (0.55, 0.68), "pull": (0.6, 0.72)}
TRANSPORT_LENGTH = {"carry": (0.8, 3.2), "push": (1.4, 2.8), "pull": (1.1, 2.2)}
STEPPING_LENGTH = 2.8  # a carry to the side or behind up to this long keeps the heading (steps); longer: turns
MAX_TURN = {"carry": 2.0 * np.pi / 3.0, "push": np.pi / 2.0, "pull": np.pi / 2.0}
# Bearings of the transport in the person's frame at the grasp (radians; see the module docstring).
FORWARD_BEARING = np.pi / 4.0  # a carry within this of straight ahead walks forward
PUSH_PULL_SPREAD = np.radians(20.0)  # a push within this of ahead, a pull of straight behind
TURN_DISTANCE = 0.45  # metres of path per radian the body turns while walking into a forward walk
DURATIONS = {"idle_start": (0.1, 0.3), "reach": (0.8, 1.05), "hold": (0.1, 0.2), "lift": (1.1, 1.4),
             "put": (1.1, 1.4), "release": (0.7, 0.9), "idle_end": (0.15, 0.35)}


@dataclass(frozen=True)
class Transport:
    """Where the object goes relative to the person at the grasp, and how they walk it there.

    Attributes:
        bearing: radians counter-clockwise from the body's forward at the grasp (0 ahead, pi behind, pi / 2 to the
            left): the direction the transport path leaves in.
        length: metres of the path (the planner shortens it when the sequence would not fit).
        turns: the body turns while walking until it faces along the path (over ``TURN_DISTANCE`` metres per
            radian); otherwise it keeps the bearing all the way (walking forward, backwards or sideways).
    """

    bearing: float
    length: float
    turns: bool

    @property
    def gait(self) -> str:
        """``"forward"``, ``"sideways"`` or ``"backwards"``: how the body walks the path (after any turn)."""
        b = abs(self.bearing)
        if self.turns or b <= FORWARD_BEARING:
            return "forward"
        return "sideways" if b <= np.pi - FORWARD_BEARING else "backwards"

    def travel(self) -> Travel:
        """The walk's :class:`~mamihoi.synthetic.gait.Travel` (the path's direction in the body frame)."""
        if self.turns and self.bearing != 0.0:
            return Travel(self.bearing, 0.0, TURN_DISTANCE * abs(self.bearing))
        return Travel(self.bearing)


def _wrap(angle: float) -> float:
    """``angle`` in (-pi, pi]."""
    return float(np.pi - (np.pi - angle) % (2.0 * np.pi))


def choose_action(actions: tuple[str, ...], rng: np.random.Generator, quadrant: int | None = None) -> str:
    """One of an object's ``actions`` for a transport into bearing ``quadrant`` (0 ahead, 1 left, 2 behind,
    3 right): push ahead, pull behind and carry to the sides where the object supports them, carry otherwise
    (any of ``actions`` for an object that supports neither, or without a quadrant)."""
    wanted = {0: "push", 2: "pull"}.get(quadrant, "carry") if quadrant is not None else None
    for action in (wanted, "carry"):
        if wanted is not None and action in actions:
            return action
    return actions[int(rng.integers(len(actions)))]


def sample_transport(action: str, rng: np.random.Generator, *, quadrant: int | None = None) -> Transport:
    """Draw the :class:`Transport` of an ``action`` (proportions in the module docstring). ``quadrant`` (0 ahead,
    1 left, 2 behind, 3 right) draws a carry's bearing within 45 degrees of that direction instead of anywhere
    (:func:`~mamihoi.synthetic.dataset.generate_sequences` deals quadrants out in turn, so that a small data set
    holds them in equal shares); pushes and pulls ignore it."""
    if action not in TRANSPORT_LENGTH:
        raise ValueError(f"sample_transport: unknown action {action!r}; expected one of {sorted(TRANSPORT_LENGTH)}")
    length = float(rng.uniform(*TRANSPORT_LENGTH[action]))
    if action == "push":
        return Transport(float(rng.uniform(-PUSH_PULL_SPREAD, PUSH_PULL_SPREAD)), length, turns=True)
    if action == "pull":  # straight behind
        return Transport(_wrap(np.pi + rng.uniform(-PUSH_PULL_SPREAD, PUSH_PULL_SPREAD)), length, turns=False)
    if quadrant is None:
        bearing = float(rng.uniform(-np.pi, np.pi))
    elif quadrant in (0, 1, 2, 3):
        bearing = _wrap(0.5 * np.pi * quadrant + rng.uniform(-FORWARD_BEARING, FORWARD_BEARING))
    else:
        raise ValueError(f"sample_transport: quadrant must be 0, 1, 2, 3 or None, got {quadrant!r}")
    return Transport(bearing, length, turns=abs(bearing) <= FORWARD_BEARING or length > STEPPING_LENGTH)


@dataclass
class SequencePlan:
    """A sampled sequence before pose synthesis.

    Attributes:
        spec, action, scale, grasp: the object, the action, ``obj_scale`` and the hands' grasp.
        transport: where the object goes relative to the person at the grasp, and the gait.
        pick: placement holding the object on the floor; lift: the lift keyframes (``None`` unless
            ``action == "carry"``).
        object_xy, object_yaw: the object's initial floor position ``[2]`` and yaw.
        channels: the per-frame control channels.
        transport_start, transport_end: body ``(x, y, yaw)`` when the object starts / stops moving.
        fps: frames per second.
    """

    spec: ObjectSpec
    action: str
    transport: Transport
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


def _transport_path(start: np.ndarray, direction: np.ndarray, length: float, turn: float) -> Path:
    """A path of chord ``length`` leaving ``start`` along ``direction`` and ending turned by ``turn``."""
    chord = _rotate2(turn / 2.0, direction)
    return Path(start, start + length * chord, direction, _rotate2(turn, direction))


def plan_sequence(spec: ObjectSpec, action: str, body: BodyGeometry, rng: np.random.Generator, *,
                  fps: int = 30, max_seconds: float = 12.0, transport: Transport | None = None) -> SequencePlan:
    """Sample the object placement, paths and timing of one ``action`` on ``spec`` for ``body``
    (``transport``: the bearing and gait of the transport; default drawn by :func:`sample_transport`).

    Raises :class:`~mamihoi.synthetic.posture.PlacementError` when the body cannot hold the object, or the
    sequence cannot fit into ``max_seconds`` (the caller picks another combination).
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
    transport = transport if transport is not None else sample_transport(action, rng)
    travel = transport.travel()
    direction = _rotate2(transport.bearing, forward_of_heading(np.array(pick_yaw)))
    stepping = transport.gait != "forward"
    length = transport.length
    max_turn = MAX_TURN[action]
    turn = float(rng.choice([0.0, 1.0, 1.0]) * rng.uniform(-max_turn, max_turn))
    if stepping:  # a short move keeping the heading: straight
        turn = 0.0
    elif transport.turns:  # the body turns by the bearing and the path's turn: at most half a turn in all
        turn = float(np.clip(turn, -np.pi - transport.bearing, np.pi - transport.bearing))
    durations = {name: rng.uniform(*bounds) for name, bounds in DURATIONS.items()}
    fixed = sum(durations.values()) - (0.0 if action == "carry" else durations["lift"] + durations["put"])
    # at most one nominal step per footstep: a short approach in one long stride swings a knee into the object
    # the approach's last steps pivot onto the grasp stance, however sharply its curve turns
    approach_travel = Travel(max_turn=np.inf)
    approach_steps = 0 if near else steps_for_walk(approach, approach_step, half_width=body.half_width,
                                                   travel=approach_travel)
    lead = int(rng.integers(2))
    if abs(np.sin(transport.bearing)) > 0.5:  # stepping sideways: the foot on the side it goes to leads
        lead = 0 if np.sin(transport.bearing) > 0.0 else 1
    for _ in range(8):  # shorten the transport until the whole sequence fits in max_seconds
        path = _transport_path(pick_xy, direction, length, turn)
        transport_steps = steps_for_walk(path, walk_step, half_width=body.half_width, travel=travel, first_foot=lead)
        total = fixed + approach_steps * approach_slot + transport_steps * transport_slot
        if total <= max_seconds - 0.1:
            break
        length *= 0.85
    else:
        raise PlacementError(f"plan_sequence: cannot fit a {action} of {spec.name} into {max_seconds} s")

    def frames(seconds: float) -> int:
        return max(2, int(round(seconds * fps)))

    tl = Timeline(start_xy, start_yaw, half_width=body.half_width)
    zero, hands_off = np.zeros(5), 0.0
    tl.stand(frames(durations["idle_start"]), "idle_start")
    if not near:
        tl.walk(approach, frames(approach_steps * approach_slot), approach_steps, first_foot=int(rng.integers(2)),
                travel=approach_travel, name="approach")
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
    tl.walk(path, frames(transport_steps * transport_slot), transport_steps, first_foot=lead, travel=travel,
            name="transport")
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
    return SequencePlan(spec=spec, action=action, transport=transport, scale=scale, grasp=grasp, pick=pick, lift=lift,
                        object_xy=object_xy, object_yaw=object_yaw, channels=tl.channels(),
                        transport_start=transport_start, transport_end=transport_end, fps=fps)
