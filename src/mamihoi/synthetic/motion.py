"""Pose synthesis: from a :class:`~mamihoi.synthetic.plan.SequencePlan` to joint rotations, all frames at once.

Order: torso (root path, gait bob/sway, posture) -> forward kinematics for hips and shoulders -> root lowered
where the legs would over-stretch -> leg IK to the pinned/swinging ankles (knees forward, feet flat) -> object
pose (static, or rigidly following the body frame while held) -> hand targets (natural swing, then a curve
that ends along the surface normal on the palm-on-surface grasp; reaching fingers kept out of the object) ->
arm IK (elbows out and down) -> hand rotations (turning onto the grasp orientation) -> local rotations ->
forward kinematics of :mod:`mamihoi.body` for the final joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d, grey_erosion

from mamihoi.body import rotations as R
from mamihoi.body import skeleton as S
from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.gait import forward_of_heading, left_of_heading
from mamihoi.synthetic.ik import apply, normalise, rot_x, rot_z, smoothstep, two_bone_ik
from mamihoi.synthetic.labels import object_distance
from mamihoi.synthetic.plan import SequencePlan

__all__ = ["SynthesizedMotion", "synthesize_motion"]

_LEG_STRETCH = 0.975
_PREGRASP_OUT, _PREGRASP_UP = 0.16, 0.04  # Bezier control point off the grasp, metres
_ARM_REACH = 0.96  # hanging arm length as a fraction of the full arm
_FREE_HAND_CLEARANCE = 0.2  # a free (not grasping) wrist keeps this far from the object, metres


@dataclass
class SynthesizedMotion:
    """Joint rotations and positions of a sequence, plus the object trajectory.

    Attributes:
        local_rot: ``[T, 22, 3, 3]`` parent-relative rotations (joint 0: global root orientation).
        root: ``[T, 3]`` root joint positions, metres.
        joints: ``[T, 24, 3]`` joints from :func:`mamihoi.body.forward_kinematics`; global_rot: ``[T, 24, 3, 3]``.
        obj_trans: ``[T, 3]`` object rest origin in the world; obj_rot: ``[T, 3, 3]`` rest -> world.
        ik_targets: joint index -> ``[T, 3]`` positions the IK solved for (ankles, wrists, knees, elbows; a
            target out of reach is pulled in along the limb, which only happens away from contact).
        in_contact: ``[T]`` bool, palms on the grasps (hand weight 1).
    """

    local_rot: np.ndarray
    root: np.ndarray
    joints: np.ndarray
    global_rot: np.ndarray
    obj_trans: np.ndarray
    obj_rot: np.ndarray
    ik_targets: dict[int, np.ndarray]
    in_contact: np.ndarray


def _lift3(xy: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
    z = np.broadcast_to(np.asarray(z, np.float64), xy.shape[:-1])
    return np.concatenate([xy, z[..., None]], axis=-1)


def _hand_rotation(forearm: np.ndarray, grasp: np.ndarray, hand_weight: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Hand rotations ``[T, 3, 3]`` while reaching (hand weight 0 -> 1) and releasing (1 -> 0).

    Below weight 0.6 the hand is the forearm's rotation times a wrist rotation growing towards the wrist
    rotation of the nearest contact frame (the first one before the contact interval's middle, the last one
    after it): interpolating the wrist's own rotation stays continuous even where hand and forearm are half
    a turn apart. From 0.3 to 0.6 it blends into the grasp rotation, which it keeps from 0.6 on (the final
    approach along the surface normal) and on contact frames.
    """
    frames = np.flatnonzero(contact)
    wrist = np.einsum("tji,tjk->tik", forearm[frames[[0, -1]]], grasp[frames[[0, -1]]])
    log = R.matrix_to_axis_angle(torch.from_numpy(wrist)).numpy()  # [2, 3]
    before = np.arange(len(forearm)) <= 0.5 * (frames[0] + frames[-1])
    scaled = np.where(before[:, None], log[0], log[1]) * smoothstep(hand_weight / 0.6)[:, None]
    turned = forearm @ R.axis_angle_to_matrix(torch.from_numpy(scaled)).numpy()
    blend = torch.from_numpy(smoothstep((hand_weight - 0.3) / 0.3))
    q = R.quaternion_slerp(R.matrix_to_quaternion(torch.from_numpy(turned)),
                           R.matrix_to_quaternion(torch.from_numpy(grasp)), blend)
    out = R.quaternion_to_matrix(q).numpy()
    out[contact] = grasp[contact]
    return out


def _hand_push(plan: SequencePlan, obj_trans: np.ndarray, obj_rot: np.ndarray, points: np.ndarray,
               clearance: float = 0.01) -> np.ndarray:
    """Shift ``[T, 3]`` that moves hand points ``[T, P, 3]`` out of the object (to ``clearance``) along the
    SDF gradient at the deepest point; zero where no point is closer than ``clearance``."""
    depth = clearance - object_distance(plan.spec, plan.scale, obj_trans, obj_rot, points)  # [T, P]
    deepest = np.argmax(depth, axis=1)
    worst = points[np.arange(len(points)), deepest]
    pushed = _push_out(plan, obj_trans, obj_rot, worst, clearance)
    return pushed - worst


def _push_out(plan: SequencePlan, obj_trans: np.ndarray, obj_rot: np.ndarray, points: np.ndarray,
              clearance: float) -> np.ndarray:
    """Move points ``[T, 3]`` that are closer than ``clearance`` to the object out along the SDF gradient."""
    def sdf(p: np.ndarray) -> np.ndarray:
        return object_distance(plan.spec, plan.scale, obj_trans, obj_rot, p[:, None])[:, 0]

    eps = 1e-3
    grad = np.stack([sdf(points + eps * e) - sdf(points - eps * e) for e in np.eye(3)], axis=-1) / (2 * eps)
    depth = np.maximum(0.0, clearance - sdf(points))
    return points + depth[:, None] * normalise(grad)


def _object_pose(plan: SequencePlan) -> tuple[np.ndarray, np.ndarray]:
    """Object origin ``[T, 3]`` and rotation ``[T, 3, 3]``: static, or following the body frame while held."""
    ch = plan.channels
    T = ch.num_frames
    body_rot = rot_z(ch.body_yaw)
    follow = _lift3(ch.body_xy) + apply(body_rot, ch.object_offset)
    trans = np.broadcast_to(_lift3(plan.object_xy), (T, 3)).copy()
    rot = np.broadcast_to(rot_z(np.array(plan.object_yaw)), (T, 3, 3)).copy()
    held = np.flatnonzero(ch.attached)
    trans[held], rot[held] = follow[held], body_rot[held]
    after = np.arange(T) > held[-1]
    trans[after], rot[after] = follow[held[-1]], body_rot[held[-1]]
    return trans, rot


def synthesize_motion(plan: SequencePlan, body: BodyGeometry) -> SynthesizedMotion:
    """Joint rotations reproducing the plan's ankle and wrist targets exactly (where reachable)."""
    ch = plan.channels
    T = ch.num_frames
    up = np.array([0.0, 0.0, 1.0])
    yaw = ch.body_yaw
    forward = _lift3(forward_of_heading(yaw))
    left = _lift3(left_of_heading(yaw))

    # ---- torso and root
    root_local = body.root_in_body_frame(ch.posture)
    root_local[:, 0] += ch.sway
    root_local[:, 2] -= ch.bob
    root = _lift3(ch.body_xy) + apply(rot_z(yaw), root_local)
    torso_local = body.torso_local(yaw, ch.posture)
    torso_global, torso_joints = body.fk(torso_local, root)
    # Ankles: the flat foot's ankle, turned about the toe joint by the heel-off pitch (toes stay put).
    flat = _lift3(np.moveaxis(ch.foot_xy, 0, 1), body.ankle_height + ch.foot_lift.T)  # [T, 2, 3]
    foot_yaw_rot = rot_z(ch.foot_yaw.T)  # [T, 2, 3, 3]
    foot_rot = foot_yaw_rot @ rot_x(ch.foot_pitch.T)
    toes = flat + apply(foot_yaw_rot, body.toe_offset)
    ankles = toes - apply(foot_rot, body.toe_offset)
    hips = torso_joints[:, [S.LEFT_HIP, S.RIGHT_HIP]]
    limit = body.max_root_height(hips, root[:, 2], ankles, stretch=_LEG_STRETCH)
    # A smooth lower envelope of the allowed height: erode (min over +-6 frames), then blur; the final min is a
    # safety net that is rarely active.
    lowered = grey_erosion(np.minimum(root[:, 2], limit - 0.004), size=13, mode="nearest")
    smooth = np.minimum(gaussian_filter1d(lowered, sigma=3.0, mode="nearest"), limit)
    shift = (smooth - root[:, 2])[:, None] * up
    root = root + shift
    torso_joints = torso_joints + shift[:, None, :]

    global_rot = np.array(torso_global[:, :S.NUM_ROT_JOINTS])
    targets: dict[int, np.ndarray] = {}

    # ---- legs: knees point along the foot; feet take their footprint yaw and heel-off pitch
    rest_knee_pole = np.array([0.0, -1.0, 0.0])
    for side, (hip, knee, ankle, toe) in enumerate(((1, 4, 7, 10), (2, 5, 8, 11))):
        pole = _lift3(forward_of_heading(ch.foot_yaw[side]))
        upper, lower, mid, end = two_bone_ik(torso_joints[:, hip], ankles[:, side], pole, body.leg_upper[side],
                                             body.leg_lower[side], rest_knee_pole)
        global_rot[:, hip], global_rot[:, knee] = upper, lower
        global_rot[:, ankle], global_rot[:, toe] = foot_rot[:, side], foot_yaw_rot[:, side]  # toes stay flat
        targets[ankle], targets[knee] = end, mid

    # ---- object and grasp targets
    obj_trans, obj_rot = _object_pose(plan)
    g = plan.grasp
    points = obj_trans[:, None] + plan.scale * np.einsum("tij,hj->thi", obj_rot, g.points)
    normals = np.einsum("tij,hj->thi", obj_rot, g.normals)
    fingers = np.einsum("tij,hj->thi", obj_rot, g.fingers)
    grasp_wrist, grasp_rot = body.hand_targets(points, normals, fingers, hand_point=g.hand_point)
    pregrasp = grasp_wrist + _PREGRASP_OUT * normals + _PREGRASP_UP * up

    # ---- arms: swing opposite to the legs when free; reach along a quadratic Bezier curve (free -> control
    # point off the surface -> grasp) so the last part of the approach runs along the surface normal.
    w = smoothstep(ch.hand_weight)[:, None]
    contact = ch.hand_weight >= 1.0
    for side, (shoulder, elbow, wrist) in enumerate(((16, 18, 20), (17, 19, 21))):
        out = left if side == 0 else -left
        # The arm swings forward with the opposite leg: a smoothed, softly bounded copy of that foot's lead.
        lead = gaussian_filter1d(np.sum((ankles[:, 1 - side] - root) * forward, axis=-1), sigma=4.0, mode="nearest")
        swing = 0.4 * np.tanh(lead / 0.4)
        hang = normalise(-up + 0.13 * out + swing[:, None] * forward)
        free = torso_joints[:, shoulder] + _ARM_REACH * body.arm_length[side] * hang
        free = _push_out(plan, obj_trans, obj_rot, free, _FREE_HAND_CLEARANCE)
        target = (1 - w) ** 2 * free + 2 * w * (1 - w) * pregrasp[:, side] + w ** 2 * grasp_wrist[:, side]
        pole = normalise(0.7 * out - 0.35 * forward - 0.6 * up)
        for attempt in range(2):
            upper, lower, mid, end = two_bone_ik(torso_joints[:, shoulder], target, pole, body.arm_upper[side],
                                                 body.arm_lower[side], np.array([0.0, 1.0, 0.0]))
            hand = _hand_rotation(lower, grasp_rot[:, side], ch.hand_weight, contact)
            if attempt == 0:  # lift a reaching hand whose fingers would dip into the object, and solve again
                points = end[:, None] + np.einsum("tij,pj->tpi", hand, body.hand_proxy_offsets[side])
                target = target + np.where(contact[:, None], 0.0, _hand_push(plan, obj_trans, obj_rot, points))
        global_rot[:, shoulder], global_rot[:, elbow], global_rot[:, wrist] = upper, lower, hand
        targets[wrist], targets[elbow] = end, mid

    local_rot = S.global_to_local(torch.from_numpy(global_rot)).numpy()
    final_global, joints = body.fk(local_rot, root)
    return SynthesizedMotion(local_rot=local_rot, root=root, joints=joints, global_rot=final_global,
                             obj_trans=obj_trans, obj_rot=obj_rot, ik_targets=targets,
                             in_contact=ch.hand_weight >= 1.0)
