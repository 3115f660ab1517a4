"""Where to stand and how to bend: per-sequence placement solvers (vectorised over candidate grids).

A :class:`Placement` fixes the object relative to the body frame (object rest axes = body frame axes, the
object's rest origin at ``offset``) and the body's posture while holding it. :func:`solve_pick` finds the
least-bent posture and closest stance from which both hands reach their grasps with the object on the floor;
:func:`solve_carry` chooses a carrying height, distance and slight lean. Both reject candidates where a torso
joint or knee comes closer to the object than a flesh margin, or (for walking) where the object would meet
the swinging legs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mamihoi.body import skeleton as S
from mamihoi.data.synthetic.body import BodyGeometry
from mamihoi.data.synthetic.ik import smoothstep, two_bone_ik
from mamihoi.data.synthetic.objects import Grasp, ObjectSpec

__all__ = ["Placement", "solve_pick", "solve_carry", "PlacementError", "TORSO_MARGINS", "transition_offset",
           "LIFT_Z_SPAN", "LIFT_XY_SPAN"]

# Minimum object distance of body joints (metres): joints sit inside the flesh, so keep a margin.
TORSO_MARGINS = {S.PELVIS: 0.13, S.SPINE1: 0.13, S.SPINE2: 0.13, S.SPINE3: 0.13, S.NECK: 0.08, S.HEAD: 0.11,
                 S.LEFT_HIP: 0.09, S.RIGHT_HIP: 0.09, 16: 0.06, 17: 0.06, 13: 0.06, 14: 0.06}
_KNEE_MARGIN = 0.07
_REACH_MAX, _REACH_MIN = 0.93, 0.30
_SHOULDERS = (16, 17)


# Lifting raises the object first and brings it in later (putting down: out first, then down), as fractions
# of the phase; the posture changes over the whole phase.
LIFT_Z_SPAN = (0.0, 1.0)
LIFT_XY_SPAN = (0.0, 1.0)
_TRANSITION_SAMPLES = np.linspace(0.1, 0.9, 7)


def _ease(alpha: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return smoothstep((alpha - span[0]) / (span[1] - span[0]))


def transition_offset(floor_offset: np.ndarray, carry_offset: np.ndarray, alpha: np.ndarray, *,
                      lifting: bool) -> np.ndarray:
    """Object offset at phase fraction ``alpha`` of a lift (floor -> carry) or a put-down (carry -> floor).

    ``floor_offset``, ``carry_offset`` ``[..., 3]``, ``alpha [...]`` -> ``[..., 3]``.
    """
    alpha = np.asarray(alpha, np.float64)[..., None]
    if not lifting:
        alpha = 1.0 - alpha  # a put-down is a lift played backwards
    w_xy, w_z = _ease(alpha, LIFT_XY_SPAN), _ease(alpha, LIFT_Z_SPAN)
    delta = carry_offset - floor_offset
    return floor_offset + delta * np.concatenate([w_xy, w_xy, w_z], axis=-1)


class PlacementError(RuntimeError):
    """No candidate placement satisfies the reach and clearance constraints."""


@dataclass(frozen=True)
class Placement:
    """Object rest origin in the body frame ``offset [3]`` (object axes = body axes) and a ``posture [5]``."""

    offset: np.ndarray
    posture: np.ndarray


def _object_sdf(spec: ObjectSpec, scale: float, offset: np.ndarray, points: np.ndarray) -> np.ndarray:
    """SDF of the scaled object at ``offset`` for body-frame points: ``offset [C, 3]``, ``points [C, N, 3]``."""
    return scale * spec.sdf((points - offset[:, None, :]) / scale)


def _wrists(body: BodyGeometry, grasp: Grasp, scale: float, offset: np.ndarray) -> np.ndarray:
    """Wrist targets ``[C, 2, 3]`` for object offsets ``[C, 3]``."""
    points = offset[:, None, :] + scale * grasp.points[None]
    shape = points.shape
    wrist, _ = body.hand_targets(points, np.broadcast_to(grasp.normals, shape),
                                 np.broadcast_to(grasp.fingers, shape))
    return wrist


def _pose_candidates(body: BodyGeometry, postures: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joints ``[C, 24, 3]`` of standing postures ``[C, 5]`` (feet together, root lowered to keep the legs
    within reach), plus the ankle positions ``[C, 2, 3]`` and knees ``[C, 2, 3]``."""
    count = len(postures)
    local = body.torso_local(np.zeros(count), postures)
    root = body.root_in_body_frame(postures)
    _, joints = body.fk(local, root)
    ankles = np.zeros((count, 2, 3))
    ankles[:, 0, 0], ankles[:, 1, 0] = body.half_width, -body.half_width
    ankles[..., 2] = body.ankle_height
    hips = joints[:, [S.LEFT_HIP, S.RIGHT_HIP]]
    limit = body.max_root_height(hips, root[:, 2], ankles)
    joints = joints + np.minimum(0.0, limit - root[:, 2])[:, None, None] * np.array([0.0, 0.0, 1.0])
    hips = joints[:, [S.LEFT_HIP, S.RIGHT_HIP]]
    pole = np.broadcast_to([0.0, -1.0, 0.0], hips.shape)
    knees = np.stack([two_bone_ik(hips[:, h], ankles[:, h], pole[:, h], body.leg_upper[h], body.leg_lower[h],
                                  np.array([0.0, -1.0, 0.0]))[2] for h in range(2)], axis=1)
    return joints, ankles, knees


def _reachable(body: BodyGeometry, joints: np.ndarray, wrists: np.ndarray) -> np.ndarray:
    dist = np.linalg.norm(wrists - joints[:, list(_SHOULDERS)], axis=-1)
    return np.all((dist <= _REACH_MAX * body.arm_length) & (dist >= _REACH_MIN * body.arm_length), axis=-1)


def _clear(spec: ObjectSpec, scale: float, offset: np.ndarray, joints: np.ndarray, knees: np.ndarray) -> np.ndarray:
    ids = list(TORSO_MARGINS)
    margins = np.array([TORSO_MARGINS[i] for i in ids])
    torso_ok = np.all(_object_sdf(spec, scale, offset, joints[:, ids]) > margins, axis=-1)
    knees_ok = np.all(_object_sdf(spec, scale, offset, knees) > _KNEE_MARGIN, axis=-1)
    return torso_ok & knees_ok


def _near_face_offset(spec: ObjectSpec, scale: float, gap: np.ndarray) -> np.ndarray:
    """Object origin y so that its +y extremity lies ``gap`` in front of the body origin (forward is -y)."""
    return -gap - scale * spec.bounds()[1, 1]


@lru_cache(maxsize=64)
def _coarse_points(spec: ObjectSpec) -> np.ndarray:
    """Surface points about 10 cm apart, for the leg-zone test."""
    return spec.surface(max_edge=0.1)[0]


def _leg_zone_clear(spec: ObjectSpec, scale: float, offset: np.ndarray, step: float, body: BodyGeometry,
                    samples: np.ndarray) -> np.ndarray:
    """No object point in the space swept by walking legs: feet (low, up to a step ahead) and knees."""
    pts = offset[:, None, :] + scale * samples[None]
    forward, lateral, z = -pts[..., 1], np.abs(pts[..., 0]), pts[..., 2]
    s = body.height_scale
    # Relative to the body frame a foot lands at most half a step ahead; toes reach ~0.12 m further.
    feet = (forward < 0.5 * step + 0.22 * s) & (forward > -0.5 * step - 0.2) & (lateral < 0.26 * s) & (z < 0.16 * s)
    knees = (forward < 0.5 * step + 0.12 * s) & (forward > -0.3) & (lateral < 0.26 * s) & (z < 0.62 * s)
    return ~np.any(feet | knees, axis=-1)


def _choose(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, postures: np.ndarray,
            posture_index: np.ndarray, offset: np.ndarray, cost: np.ndarray, walk_step: float | None,
            what: str, lifted_from: Placement | None = None) -> Placement:
    """The cheapest candidate that passes reach, clearance and (when walking) leg-zone tests.

    ``postures [P, 5]`` (distinct postures), ``posture_index [C]``, ``offset [C, 3]``, ``cost [C]``. The
    expensive tests run only on candidates cheaper than the best found so far, in cost order. With
    ``lifted_from`` (the floor placement), the lift and put-down transitions between it and the candidate
    must pass the reach and clearance tests too.
    """
    joints_p, _, knees_p = _pose_candidates(body, postures)
    if lifted_from is not None:
        weights = smoothstep(_TRANSITION_SAMPLES)
        mid = lifted_from.posture + (postures[:, None] - lifted_from.posture) * weights[:, None]  # [P, A, 5]
        joints_t, _, knees_t = (a.reshape(len(postures), len(weights), *a.shape[1:])
                                for a in _pose_candidates(body, mid.reshape(-1, mid.shape[-1])))
    wrists = _wrists(body, grasp, scale, offset)
    ok = _reachable(body, joints_p[posture_index], wrists)
    candidates = np.flatnonzero(ok)
    candidates = candidates[np.argsort(cost[candidates], kind="stable")]
    for chunk in np.array_split(candidates, max(1, len(candidates) // 256)):
        if len(chunk) == 0:
            continue
        good = _clear(spec, scale, offset[chunk], joints_p[posture_index[chunk]], knees_p[posture_index[chunk]])
        if walk_step is not None:
            good &= _leg_zone_clear(spec, scale, offset[chunk], walk_step, body, _coarse_points(spec))
        if lifted_from is not None:  # the put-down is the lift reversed: checking the lift covers both
            path = transition_offset(lifted_from.offset, offset[chunk][:, None], _TRANSITION_SAMPLES, lifting=True)
            j_t, k_t = joints_t[posture_index[chunk]], knees_t[posture_index[chunk]]
            flat, j_flat, k_flat = path.reshape(-1, 3), j_t.reshape(-1, *j_t.shape[2:]), k_t.reshape(-1, 2, 3)
            passed = _reachable(body, j_flat, _wrists(body, grasp, scale, flat)) & _clear(spec, scale, flat, j_flat,
                                                                                           k_flat)
            good &= passed.reshape(len(chunk), -1).all(axis=1)
        if good.any():
            best = chunk[int(np.argmax(good))]  # chunk is in cost order
            return Placement(offset[best], postures[posture_index[best]])
    raise PlacementError(f"no reachable {what} placement for {spec.name} (scale {scale:.3f})")


def solve_pick(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, *,
               walk_step: float | None = None) -> Placement:
    """Stance and posture for holding the object on the floor (to lift it, or to push/pull it): the least
    bent posture of the pick-up family, then the closest stance.

    Args:
        walk_step: step length when the person will walk while holding it on the floor (push/pull): the
            object then keeps clear of the walking legs; ``None`` for a stationary pick-up.
    """
    us = np.linspace(0.0, 1.0, 26)
    base_gap = 0.17 * body.height_scale
    gaps = base_gap + np.linspace(0.0, 0.45, 10)
    ui, gi = (a.ravel() for a in np.meshgrid(np.arange(len(us)), np.arange(len(gaps)), indexing="ij"))
    postures = us[:, None] * body.posture_max()[None]
    gg = gaps[gi]
    offset = np.stack([np.zeros_like(gg), _near_face_offset(spec, scale, gg), np.zeros_like(gg)], axis=-1)
    cost = us[ui] + 0.6 * (gg - base_gap)
    return _choose(body, spec, scale, grasp, postures, ui, offset, cost, walk_step, "pick")


def solve_carry(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, pick: Placement, *,
                walk_step: float, preferred_wrist_height: float = 1.0) -> Placement:
    """Carrying placement: object lifted off the floor in front of the body, reachable, clear of the torso
    and of the walking legs, also all along the lift from and the put-down to ``pick``; prefers wrists near
    ``preferred_wrist_height`` (scaled by body size), a close object and little lean."""
    s = body.height_scale
    leans = np.linspace(0.0, 0.45, 4)
    lifts = np.array([spec.carry_lift]) if spec.carry_lift is not None else np.linspace(0.05, 1.0, 39) * s
    gaps = np.linspace(0.08, 0.6, 27) * s
    li, hh, gg = (a.ravel() for a in np.meshgrid(np.arange(len(leans)), lifts, gaps, indexing="ij"))
    postures = leans[:, None] * (body.posture_max() * np.array([0.0, 0.0, 1.0, 1.0, 1.0]))[None]
    offset = np.stack([np.zeros_like(gg), _near_face_offset(spec, scale, gg), hh], axis=-1)
    wrist_height = hh + scale * grasp.points[:, 2].mean()
    cost = np.abs(wrist_height - preferred_wrist_height * s) + 0.5 * gg + 0.8 * leans[li]
    return _choose(body, spec, scale, grasp, postures, li, offset, cost, walk_step, "carry", lifted_from=pick)
