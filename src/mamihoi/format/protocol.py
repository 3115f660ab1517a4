"""The evaluation protocol's fixed facts, declared once: every default elsewhere refers to these names.

They come from the paper (Sec. 4.1, "Input Condition Representation" in Sec. 3.1) and the CHOIS release the
paper's numbers are computed with (lijiaman/chois_release):

- :data:`WINDOW_FRAMES`: frames per training / evaluation window (``--window 120``, ``trainer_chois.py``).
- :data:`WINDOW_STRIDE_FRAMES`: frames between training window starts, ``window // 4`` in
  ``manip/data/cano_traj_dataset.py`` (the window loop of ``CanoObjectTrajDataset``).
- :data:`WAYPOINT_FRAMES`: the frames whose object COM x, y is a waypoint, "2D object positions every 30
  frames" (paper Sec. 3.1), 0-based: ``trainer_chois.py``,
  ``Trainer.prep_mimic_A_star_path_condition_mask_pos_xy_only`` (the ``Txy`` metric reads the same frames).
- :data:`TRAIN_SUBJECTS` / :data:`TEST_SUBJECTS`: FullBodyManipulation's subject split, subjects 1-15 train and
  16-17 test (``manip/data/cano_traj_dataset.py``, ``CanoObjectTrajDataset.__init__``: ``s_idx >= 16`` is test).
- :data:`SKIPPED_OBJECTS`: the two-part objects the release leaves out (``manip/data/cano_traj_dataset.py``).

Importing this module needs nothing but the standard library.
"""

from __future__ import annotations

__all__ = [
    "WINDOW_FRAMES", "WINDOW_STRIDE_FRAMES", "WAYPOINT_FRAMES", "TRAIN_SUBJECTS", "TEST_SUBJECTS",
    "SKIPPED_OBJECTS",
]

#: frames per window (the release's ``--window``)
WINDOW_FRAMES: int = 120
#: frames between the starts of consecutive training windows
WINDOW_STRIDE_FRAMES: int = 30
#: 0-based frames of the xy waypoints (and of the ``Txy`` metric)
WAYPOINT_FRAMES: tuple[int, ...] = (29, 59, 89)
#: subject numbers of FullBodyManipulation's training split
TRAIN_SUBJECTS: tuple[int, ...] = tuple(range(1, 16))
#: subject numbers of FullBodyManipulation's test split
TEST_SUBJECTS: tuple[int, ...] = (16, 17)
#: objects whose sequences the release skips (two-part objects)
SKIPPED_OBJECTS: tuple[str, ...] = ("vacuum", "mop")
