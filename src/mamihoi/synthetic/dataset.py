"""``generate_dataset``: a complete FullBodyManipulation-format folder from a seed, deterministic."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mamihoi.data.sdf_grid import SDF_GRID_DIM
from mamihoi.synthetic.body import BodyGeometry
from mamihoi.synthetic.objects import get_object, object_names, unseen_objects as make_unseen_objects
from mamihoi.synthetic.sequence import GeneratedSequence, generate_sequence
from mamihoi.synthetic.subjects import TEST_SUBJECTS, TRAIN_SUBJECTS, make_subject
from mamihoi.synthetic.writer import (
    prepare_root,
    reference_poses,
    write_annotations,
    write_object_files,
    write_split,
)

__all__ = ["DatasetSummary", "generate_dataset", "generate_sequences"]


@dataclass
class DatasetSummary:
    """What :func:`generate_dataset` wrote.

    Attributes:
        root: the dataset folder. num_train, num_test: sequences per split. objects: object names written.
        seconds: wall time. sequences: names per split. actions: action -> count.
        unseen_objects: the held-out shapes (only in test sequences; empty unless asked for).
    """

    root: Path
    num_train: int
    num_test: int
    objects: list[str]
    seconds: float
    sequences: dict[str, list[str]] = field(default_factory=dict)
    actions: dict[str, int] = field(default_factory=dict)
    unseen_objects: list[str] = field(default_factory=list)


def _split_plan(num_sequences: int, test_fraction: float, seed: int) -> np.ndarray:
    """Boolean ``[N]``: which sequences go to the test subjects (both splits non-empty when N >= 2)."""
    num_test = int(round(test_fraction * num_sequences))
    if num_sequences >= 2:
        num_test = min(max(num_test, 1), num_sequences - 1)
    order = np.random.default_rng([int(seed), 104729]).permutation(num_sequences)
    is_test = np.zeros(num_sequences, dtype=bool)
    is_test[order[:num_test]] = True
    return is_test


def _check_arguments(num_sequences: int, objects: Sequence[str] | None, test_fraction: float) -> tuple[str, ...]:
    if not isinstance(num_sequences, (int, np.integer)) or num_sequences < 1:
        raise ValueError(f"num_sequences must be an integer >= 1, got {num_sequences!r}")
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"test_fraction must be in [0, 1], got {test_fraction}")
    names = tuple(objects) if objects is not None else object_names()
    if not names:
        raise ValueError("objects must not be empty")
    for name in names:
        get_object(name)  # raises a KeyError naming the valid objects
    return names


def generate_sequences(num_sequences: int, *, seed: int = 0, objects: Sequence[str] | None = None,
                       test_fraction: float = 0.2, fps: int = 30, unseen_objects: int = 0) -> list[GeneratedSequence]:
    """Synthesize ``num_sequences`` sequences in memory (sequence ``i`` uses its own seeded stream).

    ``unseen_objects=N`` adds N held-out shapes (:func:`~mamihoi.synthetic.objects.unseen_objects`) used by
    test sequences only: every second test sequence (the 1st, 3rd...) takes the next one in turn, so no training
    sequence ever shows them; the other sequences are drawn as without them.
    """
    names = _check_arguments(num_sequences, objects, test_fraction)
    held_out = {s.name: s for s in make_unseen_objects(unseen_objects, seed)}
    unseen_names = tuple(held_out)
    is_test = _split_plan(num_sequences, test_fraction, seed)
    # Objects in a seeded round robin, so that every object appears once there are enough sequences; carry
    # bearings likewise, each block of four sequences dealing the four quadrants around the body once.
    order = np.random.default_rng([int(seed), 15485863]).permutation(len(names))
    blocks = np.tile(np.arange(4), ((num_sequences + 3) // 4, 1))
    quadrants = np.random.default_rng([int(seed), 32452843]).permuted(blocks, axis=1).ravel()
    bodies: dict[int, tuple] = {}
    out = []
    test_count = 0
    for i in range(num_sequences):
        rng = np.random.default_rng([int(seed), int(i)])
        pool = TEST_SUBJECTS if is_test[i] else TRAIN_SUBJECTS
        subject_id = int(pool[int(rng.integers(len(pool)))])
        if subject_id not in bodies:
            subject = make_subject(subject_id, seed)
            bodies[subject_id] = (subject, BodyGeometry(subject.rest_offsets))
        subject, body = bodies[subject_id]
        first, pool_names = names[int(order[i % len(names)])], names
        if is_test[i] and unseen_names:
            if test_count % 2 == 0:
                first, pool_names = unseen_names[(test_count // 2) % len(unseen_names)], unseen_names
            test_count += 1
        out.append(generate_sequence(i, subject, body, rng, pool_names, first_object=first, fps=fps,
                                     specs=held_out or None, quadrant=int(quadrants[i])))
    return out


def generate_dataset(root: str | Path, *, num_sequences: int = 64, seed: int = 0,
                     objects: Sequence[str] | None = None, sdf_grid_dim: int = SDF_GRID_DIM, test_fraction: float = 0.2,
                     fps: int = 30, overwrite: bool = False, unseen_objects: int = 0) -> DatasetSummary:
    """Write a synthetic dataset in the real FullBodyManipulation format under ``root``.

    Args:
        root: output folder (created). Nothing is written or cached outside it.
        num_sequences: number of sequences (4-12 s each at ``fps``).
        seed: everything is a deterministic function of the arguments.
        objects: object names to draw from (default: the whole catalogue, see
            :func:`mamihoi.synthetic.object_names`).
        sdf_grid_dim: samples per axis of the SDF grids (the release ships 256).
        test_fraction: share of sequences performed by the test subjects 16-17 (the rest by 1-15).
        fps: frames per second.
        overwrite: replace dataset files already under ``root`` (otherwise an error).
        unseen_objects: held-out shapes seen only in the test split (0: none; the output is then unchanged),
            for the unseen-geometry evaluation; see :func:`generate_sequences`.
    """
    start = time.perf_counter()
    _check_arguments(num_sequences, objects, test_fraction)
    if sdf_grid_dim < 2:
        raise ValueError(f"sdf_grid_dim must be >= 2, got {sdf_grid_dim}")
    root = prepare_root(root, overwrite=overwrite)
    sequences = generate_sequences(num_sequences, seed=seed, objects=objects, test_fraction=test_fraction,
                                   fps=fps, unseen_objects=unseen_objects)
    used = sorted({s.object_name for s in sequences})
    held_out = {s.name: s for s in make_unseen_objects(unseen_objects, seed)}
    records = {split: [s.record for s in sequences if s.split == split] for split in ("train", "test")}
    write_object_files(root, [held_out[n] if n in held_out else get_object(n) for n in used], reference_poses(records["train"], records["test"]),
                       sdf_grid_dim=sdf_grid_dim)
    for split in ("train", "test"):
        write_split(root, split, records[split])
    for s in sequences:
        write_annotations(root, s.seq_name, s.text, s.contacts)
    actions: dict[str, int] = {}
    for s in sequences:
        actions[s.action] = actions.get(s.action, 0) + 1
    names = {split: [s.seq_name for s in sequences if s.split == split] for split in ("train", "test")}
    return DatasetSummary(root=root, num_train=len(names["train"]), num_test=len(names["test"]), objects=used,
                          seconds=time.perf_counter() - start, sequences=names, actions=actions,
                          unseen_objects=[n for n in used if n in held_out])
