"""Where to stand and how to bend: per-sequence placement solvers (vectorised over candidate grids).

A :class:`Placement` fixes the object relative to the body frame (object rest axes = body frame axes, the
object's rest origin at ``offset``) and the body's posture while holding it. :func:`solve_pick` finds the
least-bent posture and closest stance from which both hands reach their grasps with the object on the floor;
:func:`solve_lift` chooses a carrying height, distance and slight lean, and a via point of the lift (object
raised straight up above the knees, body partly unbent) so that the whole lift -- and the put-down, its
reverse -- keeps the hands on the grasps and the body out of the object. Candidates where a torso joint or knee
comes closer to the object than a flesh margin, or (for walking) where the object would meet the swinging legs,
are rejected.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mamihoi.body import skeleton as S
from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.ik import two_bone_ik
from mamihoi.synthetic.objects import Grasp, ObjectSpec

__all__ = ["Placement", "LiftPlan", "solve_pick", "solve_lift", "PlacementError", "TORSO_MARGINS", "LIFT_VIA"]

# Minimum object distance of body joints (metres): joints sit inside the flesh, so keep a margin.
TORSO_MARGINS = {S.PELVIS: 0.13, S.SPINE1: 0.13, S.SPINE2: 0.13, S.SPINE3: 0.13, S.NECK: 0.08, S.HEAD: 0.11,
                 S.LEFT_HIP: 0.09, S.RIGHT_HIP: 0.09, S.LEFT_SHOULDER: 0.06, S.RIGHT_SHOULDER: 0.06,
                 S.LEFT_COLLAR: 0.06, S.RIGHT_COLLAR: 0.06}
_KNEE_MARGIN = 0.07
_REACH_MAX, _REACH_MIN = 0.96, 0.30
_SHOULDERS = (S.LEFT_SHOULDER, S.RIGHT_SHOULDER)


LIFT_VIA = 0.45  # fraction of the lift phase at which the via placement is reached
_PATH_SAMPLES = np.linspace(0.1, 0.9, 5)
_KNEE_CLEARANCE = 0.08
_TRANSIENT_MARGIN_SCALE = 0.75  # flesh margins while passing (lift / put-down) relative to held poses


class PlacementError(RuntimeError):
    """No candidate placement satisfies the reach and clearance constraints."""


@dataclass(frozen=True)
class Placement:
    """Object rest origin in the body frame ``offset [3]`` (object axes = body axes) and a ``posture [5]``."""

    offset: np.ndarray
    posture: np.ndarray


@dataclass(frozen=True)
class LiftPlan:
    """Keyframes of a lift (and, reversed, of the put-down): ``pick`` -> ``via`` -> ``carry``."""

    pick: Placement
    via: Placement
    carry: Placement


def _object_sdf(spec: ObjectSpec, scale: float, offset: np.ndarray, points: np.ndarray) -> np.ndarray:
    """SDF of the scaled object at ``offset`` for body-frame points: ``offset [C, 3]``, ``points [C, N, 3]``."""
    return scale * spec.sdf((points - offset[:, None, :]) / scale)


def _wrists(body: BodyGeometry, grasp: Grasp, scale: float, offset: np.ndarray) -> np.ndarray:
    """Wrist targets ``[C, 2, 3]`` for object offsets ``[C, 3]``."""
    points = offset[:, None, :] + scale * grasp.points[None]
    shape = points.shape
    wrist, _ = body.hand_targets(points, np.broadcast_to(grasp.normals, shape),
                                 np.broadcast_to(grasp.fingers, shape), hand_point=grasp.hand_point)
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


def _clear(spec: ObjectSpec, scale: float, offset: np.ndarray, joints: np.ndarray, knees: np.ndarray,
           margin_scale: float = 1.0) -> np.ndarray:
    ids = list(TORSO_MARGINS)
    margins = np.array([TORSO_MARGINS[i] for i in ids]) * margin_scale
    torso_ok = np.all(_object_sdf(spec, scale, offset, joints[:, ids]) > margins, axis=-1)
    knees_ok = np.all(_object_sdf(spec, scale, offset, knees) > _KNEE_MARGIN * margin_scale, axis=-1)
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
    # Relative to the body frame a foot lands about half a step ahead; toes reach ~0.17 m further.
    feet = (forward < 0.5 * step + 0.3 * s) & (forward > -0.5 * step - 0.25) & (lateral < 0.28 * s) & (z < 0.16 * s)
    knees = (forward < 0.5 * step + 0.18 * s) & (forward > -0.3) & (lateral < 0.28 * s) & (z < 0.62 * s)
    return ~np.any(feet | knees, axis=-1)


def _feasible(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, offset: np.ndarray,
              postures: np.ndarray, margin_scale: float = 1.0) -> np.ndarray:
    """Reach and clearance for arbitrary (offset ``[C, 3]``, posture ``[C, 5]``) pairs -> ``[C]`` bool."""
    unique, inverse = np.unique(np.round(postures, 9), axis=0, return_inverse=True)
    joints_u, _, knees_u = _pose_candidates(body, unique)
    joints, knees = joints_u[inverse.ravel()], knees_u[inverse.ravel()]
    ok = _reachable(body, joints, _wrists(body, grasp, scale, offset))
    if ok.any():
        ok[ok] = _clear(spec, scale, offset[ok], joints[ok], knees[ok], margin_scale)
    return ok


def _choose(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, postures: np.ndarray,
            posture_index: np.ndarray, offset: np.ndarray, cost: np.ndarray, walk_step: float | None,
            what: str, extra=None, knees_behind: float | None = None, family: np.ndarray | None = None) -> int:
    """Index of the cheapest candidate that passes reach, clearance, (when walking) leg-zone tests and
    ``extra(candidate_indices) -> bool mask``.

    ``postures [P, 5]`` (distinct postures), ``posture_index [C]``, ``offset [C, 3]``, ``cost [C]``. The
    expensive tests run chunk by chunk in cost order, stopping at the first chunk with a valid candidate.
    """
    joints_p, _, knees_p = _pose_candidates(body, postures)
    ok = _reachable(body, joints_p[posture_index], _wrists(body, grasp, scale, offset))
    candidates = np.flatnonzero(ok)
    candidates = candidates[np.argsort(cost[candidates], kind="stable")]
    for start in range(0, len(candidates), 64):
        chunk = candidates[start:start + 64]
        good = _clear(spec, scale, offset[chunk], joints_p[posture_index[chunk]], knees_p[posture_index[chunk]])
        if knees_behind is not None:
            # The knees of this posture and of every less bent one of its family (each family is sorted from
            # straight to bent) stay behind the object's near side (+y is backwards), so that standing up
            # with the object never pushes a knee into it.
            knee_y = knees_p[..., 1].min(axis=-1)
            knee_back = np.concatenate([np.minimum.accumulate(knee_y[f == family])
                                        for f in np.unique(family)]) if family is not None else knee_y
            face = offset[chunk, 1] + scale * spec.bounds()[1, 1]
            good &= knee_back[posture_index[chunk]] > face + knees_behind
        if walk_step is not None:
            good &= _leg_zone_clear(spec, scale, offset[chunk], walk_step, body, _coarse_points(spec))
        if extra is not None and good.any():
            good[good] = extra(chunk[good])
        if good.any():
            return int(chunk[int(np.argmax(good))])  # chunk is in cost order
    raise PlacementError(f"no reachable {what} placement for {spec.name} (scale {scale:.3f})")


def pick_postures(body: BodyGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate postures for holding an object on the floor, two families each sorted from straight to bent:
    squatting (``u * posture_max``, knees bent) and stooping (trunk pitch only, legs straight).

    Returns ``(postures [P, 5], family [P] (0 squat, 1 stoop), effort [P])``, effort in [0, 2.5] preferring a
    stoop over a squat of the same trunk pitch.
    """
    us = np.linspace(0.0, 1.0, 26)
    leans = np.linspace(0.0, 0.8, 17)
    stoop = body.posture_max() * np.array([0.0, 0.0, 1.0, 1.0, 1.0])
    postures = np.concatenate([us[:, None] * body.posture_max()[None], leans[:, None] * stoop[None]])
    family = np.concatenate([np.zeros(len(us), int), np.ones(len(leans), int)])
    effort = np.concatenate([2.5 * us, leans])
    return postures, family, effort


def solve_pick(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, *,
               walk_step: float | None = None, knees_behind: float | None = None) -> Placement:
    """Stance and posture for holding the object on the floor (to lift it, or to push/pull it): the least
    effort posture of :func:`pick_postures`, then the closest stance.

    Args:
        walk_step: step length when the person will walk while holding it on the floor (push/pull): the
            object then keeps clear of the walking legs; ``None`` for a stationary pick-up.
        knees_behind: when given, the knees must stay this far behind the object's near side (before a lift,
            so that the object can rise straight up past them).
    """
    postures, family, effort = pick_postures(body)
    base_gap = 0.17 * body.height_scale
    gaps = base_gap + np.linspace(0.0, 0.45, 10)
    pi, gi = (a.ravel() for a in np.meshgrid(np.arange(len(postures)), np.arange(len(gaps)), indexing="ij"))
    gg = gaps[gi]
    offset = np.stack([np.zeros_like(gg), _near_face_offset(spec, scale, gg), np.zeros_like(gg)], axis=-1)
    cost = effort[pi] + 0.6 * (gg - base_gap)
    best = _choose(body, spec, scale, grasp, postures, pi, offset, cost, walk_step, "pick", knees_behind=knees_behind,
                   family=family)
    return Placement(offset[best], postures[pi[best]])


def _via_postures(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, pick: Placement,
                  heights: np.ndarray, leans: np.ndarray) -> np.ndarray:
    """Posture holding the object raised to each of ``heights [H]`` above its pick spot: the least bent
    fraction of the pick's own posture, else the least lean of ``leans [L, 5]`` (``[H, 5]``, NaN rows where
    none works)."""
    options = np.concatenate([np.linspace(0.0, 1.0, 16)[:, None] * pick.posture[None], leans])
    hi, oi = (a.ravel() for a in np.meshgrid(np.arange(len(heights)), np.arange(len(options)), indexing="ij"))
    offset = np.broadcast_to(pick.offset, (len(hi), 3)).copy()
    offset[:, 2] = heights[hi]
    ok = _feasible(body, spec, scale, grasp, offset, options[oi]).reshape(len(heights), len(options))
    out = options[np.argmax(ok, axis=1)].copy()
    out[~ok.any(axis=1)] = np.nan
    return out


def _path_ok(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, start: tuple, end: tuple) -> np.ndarray:
    """Smoothstep-interpolated transitions ``start -> end`` (each ``(offset [C, 3], posture [C, 5])``) keep
    reach and clearance at the sample fractions. ``-> [C]`` bool."""
    w = _PATH_SAMPLES[None, :, None]
    offsets = start[0][:, None] + (end[0] - start[0])[:, None] * w
    postures = start[1][:, None] + (end[1] - start[1])[:, None] * w
    ok = _feasible(body, spec, scale, grasp, offsets.reshape(-1, 3), postures.reshape(-1, postures.shape[-1]),
                   margin_scale=_TRANSIENT_MARGIN_SCALE)
    return ok.reshape(len(start[0]), -1).all(axis=1)


def solve_lift(body: BodyGeometry, spec: ObjectSpec, scale: float, grasp: Grasp, pick: Placement, *,
               walk_step: float, preferred_wrist_height: float = 1.0) -> LiftPlan:
    """Carrying placement and lift via point.

    The carrying placement lifts the object in front of the body, reachable, clear of the torso and of the
    walking legs; it prefers wrists near ``preferred_wrist_height`` (scaled by body size), a close object and
    little lean. The via point raises the object straight up from ``pick`` until it clears the knees (or to
    the carrying height if lower), with the least-bent posture that still holds it; both halves of the lift
    must keep reach and clearance.
    """
    s = body.height_scale
    leans = np.linspace(0.0, 0.6, 5)
    if spec.carry_lift is not None:
        lifts = spec.carry_lift * np.array([0.7, 1.0, 1.4])
    else:
        lifts = np.linspace(0.05, 1.0, 39) * s
    gaps = np.linspace(0.08, 0.6, 27) * s
    li, hi, gi = (a.ravel() for a in np.meshgrid(np.arange(len(leans)), np.arange(len(lifts)), np.arange(len(gaps)),
                                                 indexing="ij"))
    postures = leans[:, None] * (body.posture_max() * np.array([0.0, 0.0, 1.0, 1.0, 1.0]))[None]
    hh, gg = lifts[hi], gaps[gi]
    offset = np.stack([np.zeros_like(gg), _near_face_offset(spec, scale, gg), hh], axis=-1)
    wrist_height = hh + scale * grasp.points[:, 2].mean()
    cost = np.abs(wrist_height - preferred_wrist_height * s) + 0.5 * gg + 0.8 * leans[li]

    knees = _pose_candidates(body, pick.posture[None])[2]
    clear_height = float(knees[..., 2].max()) + _KNEE_CLEARANCE
    via_heights = np.minimum(lifts, clear_height)
    via_postures = _via_postures(body, spec, scale, grasp, pick, via_heights, postures)  # [len(lifts), 5]

    def via(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        off = np.broadcast_to(pick.offset, (len(index), 3)).copy()
        off[:, 2] = via_heights[hi[index]]
        return off, via_postures[hi[index]]

    def lift_ok(index: np.ndarray) -> np.ndarray:
        ok = ~np.isnan(via_postures[hi[index], 0])
        if not ok.any():
            return ok
        index = index[ok]
        v_off, v_post = via(index)
        n = len(index)
        first = _path_ok(body, spec, scale, grasp, (np.broadcast_to(pick.offset, (n, 3)),
                                                    np.broadcast_to(pick.posture, (n, 5))), (v_off, v_post))
        second = _path_ok(body, spec, scale, grasp, (v_off, v_post), (offset[index], postures[li[index]]))
        ok[ok] = first & second
        return ok

    best = _choose(body, spec, scale, grasp, postures, li, offset, cost, walk_step, "carry", extra=lift_ok)
    v_off, v_post = via(np.array([best]))
    return LiftPlan(pick=pick, via=Placement(v_off[0], v_post[0]), carry=Placement(offset[best], postures[li[best]]))
