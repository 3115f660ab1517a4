"""Subject geometry for the generator: bone lengths, rest axes, standing heights, torso poses and hand frames.

Body frame (used by the planner): origin on the floor between the ankles, axes of the rest skeleton (x = the
person's left, y = backwards, z = up); a body yaw turns it about z. Postures are 5-vectors
``[pelvis drop (m), pelvis shift backwards (m), pelvis pitch, spine pitch, head pitch (rad)]`` where positive
pitches bend forwards. Forward kinematics is always :func:`mamihoi.body.forward_kinematics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mamihoi.body import skeleton as S
from mamihoi.body.proxies import HAND_PROXY_COEFFS, rest_body_axes
from mamihoi.synthetic.ik import align, normalise, orthogonalise, rot_x, rot_z

__all__ = ["BodyGeometry", "TOE_HEIGHT", "PALM_CLEARANCE", "POSTURE_SIZE"]

TOE_HEIGHT = 0.02  # toe-joint height of a flat foot on the floor, metres (DEFAULT_REST_OFFSETS' standing value)
PALM_CLEARANCE = 0.0015  # palm skin to object surface during contact, metres
POSTURE_SIZE = 5
_PALM_DEPTH = float(HAND_PROXY_COEFFS[2, 2])  # palm skin below the wrist -> middle-finger line, in hand lengths


@dataclass
class BodyGeometry:
    """Derived quantities of one subject's ``rest_offsets [24, 3]`` (metres)."""

    rest_offsets: np.ndarray

    def __post_init__(self) -> None:
        off = np.asarray(self.rest_offsets, dtype=np.float64)
        if off.shape != (S.NUM_JOINTS, 3):
            raise ValueError(f"BodyGeometry: rest_offsets must have shape (24, 3), got {off.shape}")
        self.rest_offsets = off
        lateral, up, forward = (a.numpy().astype(np.float64) for a in
                                rest_body_axes(rest_offsets=torch.from_numpy(off)))
        if lateral[0] < 0.99 or forward[1] > -0.99:
            raise ValueError("BodyGeometry: the generator expects a rest skeleton facing -y with its left at +x "
                             f"(got lateral {lateral.round(3)}, forward {forward.round(3)})")
        self.up_rest = up
        self.leg_upper = off[[S.LEFT_KNEE, S.RIGHT_KNEE]]
        self.leg_lower = off[[S.LEFT_ANKLE, S.RIGHT_ANKLE]]
        self.arm_upper = off[[S.LEFT_ELBOW, S.RIGHT_ELBOW]]
        self.arm_lower = off[[S.LEFT_WRIST, S.RIGHT_WRIST]]
        self.leg_length = np.linalg.norm(self.leg_upper, axis=1) + np.linalg.norm(self.leg_lower, axis=1)
        self.arm_length = np.linalg.norm(self.arm_upper, axis=1) + np.linalg.norm(self.arm_lower, axis=1)
        hand = off[[S.LEFT_MIDDLE, S.RIGHT_MIDDLE]]
        self.hand_length = np.linalg.norm(hand, axis=1)
        self.finger_axis = normalise(hand)
        self.palm_normal = orthogonalise(np.broadcast_to(-up, (2, 3)), self.finger_axis)  # out of the palm
        thumb = orthogonalise(orthogonalise(np.broadcast_to(forward, (2, 3)), self.finger_axis), self.palm_normal)
        axes = np.stack([self.finger_axis, thumb, self.palm_normal], axis=1)  # [2, 3 axes, 3]
        coeffs = HAND_PROXY_COEFFS.numpy().astype(np.float64)
        # The proxy points of mamihoi.body.proxies in each hand's rest frame (wrist at the origin): [2, P, 3].
        self.hand_proxy_offsets = self.hand_length[:, None, None] * np.einsum("pk,hkd->hpd", coeffs, axes)
        toe = off[[S.LEFT_FOOT, S.RIGHT_FOOT]]
        self.toe_offset = toe
        self.ankle_height = TOE_HEIGHT - float(toe[:, 2].mean())
        hips = off[[S.LEFT_HIP, S.RIGHT_HIP]]
        rest_ankles = hips + self.leg_upper + self.leg_lower  # relative to the root
        self.half_width = float(np.abs(rest_ankles[:, 0]).mean())
        self.ankle_back = float(rest_ankles[:, 1].mean())  # rest ankles' y relative to the pelvis
        horizontal = np.linalg.norm(rest_ankles[:, :2] - [[self.half_width, self.ankle_back],
                                                          [-self.half_width, self.ankle_back]], axis=1)
        vertical = np.sqrt((0.975 * self.leg_length) ** 2 - horizontal ** 2)
        self.stand_height = float(self.ankle_height + vertical.min() - hips[:, 2].mean())
        self.height_scale = float(self.leg_length.mean() / 0.799)
        self._offsets_t = torch.from_numpy(off)

    # ------------------------------------------------------------------------------------------ postures
    def posture_max(self) -> np.ndarray:
        """The deepest bend of the pick-up family (``posture = u * posture_max``, ``u`` in [0, 1])."""
        return np.array([0.46 * self.height_scale, 0.18 * self.height_scale, np.radians(50.0),
                         np.radians(45.0), -np.radians(40.0)])

    def torso_local(self, yaw: np.ndarray, posture: np.ndarray) -> np.ndarray:
        """Local rotations ``[..., 22, 3, 3]``: root yaw + pitch and the spine/neck bend; limbs at identity."""
        yaw = np.asarray(yaw, np.float64)
        posture = np.asarray(posture, np.float64)
        local = np.broadcast_to(np.eye(3), yaw.shape + (S.NUM_ROT_JOINTS, 3, 3)).copy()
        local[..., S.PELVIS, :, :] = rot_z(yaw) @ rot_x(posture[..., 2])
        for joint in (S.SPINE1, S.SPINE2, S.SPINE3):
            local[..., joint, :, :] = rot_x(posture[..., 3] / 3.0)
        for joint in (S.NECK, S.HEAD):
            local[..., joint, :, :] = rot_x(posture[..., 4] / 2.0)
        return local

    def root_in_body_frame(self, posture: np.ndarray) -> np.ndarray:
        """Pelvis position in the (yaw-free) body frame for ``posture [..., 5]`` before leg limits. ``[..., 3]``."""
        posture = np.asarray(posture, np.float64)
        return np.stack([np.zeros(posture.shape[:-1]), self.ankle_back * -1.0 + posture[..., 1],
                         self.stand_height - posture[..., 0]], axis=-1)

    def fk(self, local_rot: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`mamihoi.body.forward_kinematics` on numpy arrays.

        ``local_rot [..., 22, 3, 3]``, ``root [..., 3]`` -> ``(global_rot [..., 24, 3, 3], joints [..., 24, 3])``.
        """
        g, j = S.forward_kinematics(torch.from_numpy(np.ascontiguousarray(local_rot)), self._offsets_t,
                                    torch.from_numpy(np.ascontiguousarray(root)))
        return g.numpy(), j.numpy()

    def max_root_height(self, hips: np.ndarray, root_z: np.ndarray, ankles: np.ndarray,
                        stretch: float = 0.975) -> np.ndarray:
        """Highest root height keeping both hip -> ankle distances within ``stretch`` of the leg length.

        ``hips [..., 2, 3]`` at root height ``root_z [...]``, ``ankles [..., 2, 3]`` -> ``[...]``.
        """
        horizontal = np.linalg.norm(hips[..., :2] - ankles[..., :2], axis=-1)
        reach = (stretch * self.leg_length) ** 2 - horizontal ** 2
        vertical = np.sqrt(np.maximum(reach, 1e-6))
        hip_drop = root_z[..., None] - hips[..., 2]  # root height above each hip
        return np.min(ankles[..., 2] + vertical + hip_drop, axis=-1)

    # ------------------------------------------------------------------------------------------ hands
    def hand_targets(self, points: np.ndarray, normals: np.ndarray, fingers: np.ndarray, *,
                     hand_point: float = 0.5, clearance: float = PALM_CLEARANCE) -> tuple[np.ndarray, np.ndarray]:
        """Wrist positions and hand rotations that put the palm flat on a surface.

        The palm skin point ``hand_point`` hand lengths along the fingers (0.5: the palm-centre proxy of
        :mod:`mamihoi.body.proxies`, 1.0: the knuckle line) lands ``clearance`` outside ``points`` along the
        outward ``normals``; the fingers point along ``fingers`` (made tangent). ``[..., 2, 3]`` each
        (left, right) -> ``(wrist [..., 2, 3], hand_rot [..., 2, 3, 3])``.
        """
        tangent = orthogonalise(fingers, normals)
        hand_rot = align(self.finger_axis, self.palm_normal, tangent, -normals)
        length = self.hand_length[:, None]
        wrist = points + normals * (_PALM_DEPTH * length + clearance) - hand_point * length * tangent
        return wrist, hand_rot
