"""Synthetic subjects ``sub1`` .. ``sub17``: body proportions, betas, gender and ``trans2joint`` per subject.

Proportions scale :data:`mamihoi.body.DEFAULT_REST_OFFSETS` by an overall size and per bone group factors.
``betas`` are seeded random shape codes kept for format compatibility (nothing here reads them: joints come from
the offsets). ``trans2joint`` follows the release's convention ``root joint = trans - trans2joint``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mamihoi.body import DEFAULT_REST_OFFSETS
from mamihoi.body import skeleton as S
from mamihoi.format.protocol import TEST_SUBJECTS, TRAIN_SUBJECTS

__all__ = ["Subject", "make_subject", "TRAIN_SUBJECTS", "TEST_SUBJECTS", "BONE_GROUPS"]

BONE_GROUPS: dict[str, tuple[int, ...]] = {
    "hips": (S.LEFT_HIP, S.RIGHT_HIP), "legs": (S.LEFT_KNEE, S.RIGHT_KNEE, S.LEFT_ANKLE, S.RIGHT_ANKLE),
    "feet": (S.LEFT_FOOT, S.RIGHT_FOOT), "spine": (S.SPINE1, S.SPINE2, S.SPINE3), "neck": (S.NECK, S.HEAD),
    "shoulders": (S.LEFT_COLLAR, S.RIGHT_COLLAR, S.LEFT_SHOULDER, S.RIGHT_SHOULDER),
    "arms": (S.LEFT_ELBOW, S.RIGHT_ELBOW, S.LEFT_WRIST, S.RIGHT_WRIST), "hands": (S.LEFT_MIDDLE, S.RIGHT_MIDDLE),
}
_SMPL_PELVIS_FROM_ORIGIN = np.array([-0.0022, -0.0286, -0.2408])  # SMPL's template pelvis joint, turned to z up


@dataclass(frozen=True)
class Subject:
    """One synthetic person.

    Attributes:
        subject_id: the ``N`` of ``subN``. gender: ``"male"`` or ``"female"``.
        rest_offsets: ``[24, 3]`` float32 joint offsets from the parents, metres (z up, facing -y, left +x).
        betas: ``[1, 16]`` float32. trans2joint: ``[3]`` float32.
    """

    subject_id: int
    gender: str
    rest_offsets: np.ndarray
    betas: np.ndarray
    trans2joint: np.ndarray

    @property
    def split(self) -> str:
        return "test" if self.subject_id in TEST_SUBJECTS else "train"


def make_subject(subject_id: int, seed: int) -> Subject:
    """Deterministic subject ``subject_id`` (1..17) of dataset seed ``seed``."""
    if subject_id not in TRAIN_SUBJECTS + TEST_SUBJECTS:
        raise ValueError(f"make_subject: subject_id must be in 1..17, got {subject_id}")
    rng = np.random.default_rng([int(seed), 7919, int(subject_id)])
    gender = "female" if rng.random() < 0.5 else "male"
    size = rng.uniform(0.91, 1.0) if gender == "female" else rng.uniform(0.98, 1.08)
    scales = np.full(24, size)
    for joints in BONE_GROUPS.values():
        scales[list(joints)] *= rng.uniform(0.95, 1.05)
    offsets = DEFAULT_REST_OFFSETS.numpy().astype(np.float64) * scales[:, None]
    betas = rng.normal(0.0, 1.0, size=(1, 16)) * np.linspace(1.0, 0.3, 16)
    trans2joint = -(_SMPL_PELVIS_FROM_ORIGIN * size + rng.normal(0.0, 0.003, size=3))
    return Subject(subject_id=int(subject_id), gender=gender, rest_offsets=offsets.astype(np.float32),
                   betas=betas.astype(np.float32), trans2joint=trans2joint.astype(np.float32))
