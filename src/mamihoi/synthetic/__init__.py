"""Synthetic human-object interaction data in the real FullBodyManipulation (OMOMO) on-disk format.

``generate_dataset(root, num_sequences=64, seed=0)`` writes the pickles, object meshes, SDF grids, sentences and
contact labels; every sequence is a person next to an object or a step or two away, grasping it with both palms
on its surface within about 2.5 s and carrying, pushing or pulling it along a path with turns before setting it
down, so that most 4 s windows show manipulation (:mod:`mamihoi.synthetic.window_stats` measures it).
Motions are built kinematically (footstep planning with pinned stance feet, two-bone IK for legs and arms) and
stored as local axis-angle rotations that :func:`mamihoi.body.forward_kinematics` turns back into the
synthesized joints.
Command line: ``python -m mamihoi.synthetic --root DIR --sequences 64 --seed 0``.
"""

from mamihoi.synthetic.dataset import DatasetSummary, generate_dataset, generate_sequences
from mamihoi.synthetic.objects import CATALOG, ObjectSpec, get_object, object_names
from mamihoi.synthetic.sequence import GeneratedSequence, generate_sequence
from mamihoi.synthetic.subjects import Subject, make_subject

__all__ = [
    "generate_dataset", "generate_sequences", "generate_sequence", "DatasetSummary", "GeneratedSequence",
    "CATALOG", "ObjectSpec", "get_object", "object_names", "Subject", "make_subject",
]
