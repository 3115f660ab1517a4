"""One synthetic sequence end to end: plan -> poses -> record in the release's format, labels and sentence."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from mamihoi.body import rotations as R
from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.labels import contact_labels
from mamihoi.synthetic.motion import SynthesizedMotion, synthesize_motion
from mamihoi.synthetic.objects import ObjectSpec, get_object
from mamihoi.synthetic.plan import SequencePlan, choose_action, plan_sequence, sample_transport
from mamihoi.synthetic.posture import PlacementError
from mamihoi.synthetic.subjects import Subject
from mamihoi.synthetic.text import describe

__all__ = ["GeneratedSequence", "generate_sequence", "to_record"]

_MAX_ATTEMPTS = 24


@dataclass
class GeneratedSequence:
    """A sequence ready to write: ``record`` (pickle entry), ``text``, ``contacts [T, 4]``, plus the plan and
    the synthesized motion for inspection."""

    seq_name: str
    split: str
    object_name: str
    action: str
    record: dict
    text: str
    contacts: np.ndarray
    plan: SequencePlan
    motion: SynthesizedMotion


def to_record(seq_name: str, subject: Subject, plan: SequencePlan, motion: SynthesizedMotion) -> dict:
    """The release's record keys, shapes and dtypes (float32 arrays)."""
    T = len(motion.root)
    aa = R.matrix_to_axis_angle(torch.from_numpy(motion.local_rot)).numpy()
    f32 = np.float32
    return {
        "seq_name": seq_name,
        "betas": subject.betas.astype(f32).reshape(1, 16),
        "gender": subject.gender,
        "trans": (motion.root + subject.trans2joint.astype(np.float64)).astype(f32),
        "root_orient": aa[:, 0].astype(f32),
        "pose_body": aa[:, 1:].reshape(T, 63).astype(f32),
        "rest_offsets": subject.rest_offsets.astype(f32),
        "trans2joint": subject.trans2joint.astype(f32),
        "obj_trans": motion.obj_trans[:, :, None].astype(f32),
        "obj_rot": motion.obj_rot.astype(f32),
        "obj_scale": np.full(T, plan.scale, dtype=f32),
    }


def generate_sequence(seq_name_index: int, subject: Subject, body: BodyGeometry, rng: np.random.Generator,
                      objects: tuple[str, ...], *, first_object: str | None = None, fps: int = 30,
                      specs: Mapping[str, ObjectSpec] | None = None, quadrant: int | None = None) -> GeneratedSequence:
    """Synthesize one sequence for ``subject`` with ``first_object`` (default: drawn from ``objects``) and an
    action it supports; when the body cannot perform the draw (no reachable placement for the sampled scale and
    step length, or no time), it draws again: three times with ``first_object``, then among all ``objects``.
    ``specs`` resolves names outside the catalogue (the held-out shapes of ``unseen_objects``); ``quadrant`` is
    where the object must go (0 ahead, 1 left, 2 behind, 3 right; None: anywhere): it picks the action
    (:func:`~mamihoi.synthetic.plan.choose_action`) and a carry's bearing
    (:func:`~mamihoi.synthetic.plan.sample_transport`)."""
    for attempt in range(_MAX_ATTEMPTS):
        name = first_object if (first_object is not None and attempt < 3) else objects[int(rng.integers(len(objects)))]
        spec = specs[name] if specs is not None and name in specs else get_object(name)
        action = choose_action(spec.actions, rng, quadrant)
        try:
            plan = plan_sequence(spec, action, body, rng, fps=fps,
                                 transport=sample_transport(action, rng, quadrant=quadrant))
        except PlacementError:
            continue
        break
    else:
        raise RuntimeError(f"generate_sequence: no feasible object/action for subject {subject.subject_id} "
                           f"among {objects} after {_MAX_ATTEMPTS} draws")
    motion = synthesize_motion(plan, body)
    seq_name = f"sub{subject.subject_id}_{spec.name}_{seq_name_index:03d}"
    contacts = contact_labels(spec, plan.scale, motion.joints, motion.global_rot, motion.obj_trans, motion.obj_rot)
    held = np.flatnonzero(plan.channels.attached)
    displacement = motion.obj_trans[held[-1], :2] - motion.obj_trans[held[0], :2]
    yaw_change = float(plan.transport_end[2] - plan.transport_start[2])
    text = describe(action, spec.display, displacement, float(plan.transport_start[2]), yaw_change, rng,
                    gait=plan.transport.gait)
    return GeneratedSequence(seq_name=seq_name, split=subject.split, object_name=spec.name, action=action,
                             record=to_record(seq_name, subject, plan, motion), text=text, contacts=contacts,
                             plan=plan, motion=motion)
