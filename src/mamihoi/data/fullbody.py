"""Reader for the FullBodyManipulation (OMOMO) release in its real on-disk format.

Layout under ``root`` (names exactly as in the public download)::

    train_diffusion_manip_seq_joints24.p          joblib dict {any key: record}
    test_diffusion_manip_seq_joints24.p
    captured_objects/{object}_cleaned_simplified.obj
    omomo_text_anno_json_data/{seq_name}.json     {seq_name: sentence}
    contact_labels_w_semantics_npy_files/{seq_name}.npy   [T, 4] (lhand, rhand, lfoot, rfoot)
    rest_object_sdf_256_npy_files/{object}.ply.npy (+ .ply.json)   read by ObjectLibrary, not here

A record holds ``seq_name`` (``sub{N}_{object}_{idx}``), ``betas`` [1, 16], ``gender``, ``trans`` [T, 3],
``root_orient`` [T, 3] and ``pose_body`` [T, 63] or [T, 21, 3] (axis-angle, radians), ``rest_offsets`` [24, 3],
``trans2joint`` [3], ``obj_trans`` [T, 3, 1], ``obj_rot`` [T, 3, 3], ``obj_scale`` [T]; other keys are ignored.

Split rule: a sequence's split comes from the subject number in its ``seq_name`` (``ReaderConfig``: subjects
1-15 train, 16-17 test). A record whose file disagrees with its subject's split is an error by default
(``split_mismatch="warn"`` follows the subject and logs a warning instead). Sequences of the two-part objects
``vacuum`` and ``mop`` are skipped (counted in the log, not an error).

Everything is validated before anything is returned: all problems found are reported together in one
:class:`DatasetFormatError`, each naming the file, the sequence and the key.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mamihoi.data.objects import MESH_FOLDER as MESH_DIR
from mamihoi.data.objects import SHIPPED_SDF_FOLDER as SDF_DIR
from mamihoi.data.sdf_grid import ReferencePose
from mamihoi.data.objects import mesh_path
from mamihoi.format.protocol import SKIPPED_OBJECTS, TEST_SUBJECTS, TRAIN_SUBJECTS

__all__ = [
    "TRAIN_FILE", "TEST_FILE", "MESH_DIR", "TEXT_DIR", "CONTACT_DIR", "SDF_DIR", "SEQ_NAME_PATTERN",
    "DatasetFormatError", "ReaderConfig", "SequenceRecord", "FullBodyData", "mesh_path", "parse_seq_name",
    "read_fullbody", "input_files",
]

logger = logging.getLogger(__name__)

TRAIN_FILE = "train_diffusion_manip_seq_joints24.p"
TEST_FILE = "test_diffusion_manip_seq_joints24.p"
TEXT_DIR = "omomo_text_anno_json_data"
CONTACT_DIR = "contact_labels_w_semantics_npy_files"
SEQ_NAME_PATTERN = re.compile(r"^sub(\d+)_([A-Za-z0-9_]+?)_(\d+)$")
SPLIT_FILES: dict[str, str] = {"train": TRAIN_FILE, "test": TEST_FILE}
_MAX_LISTED_PROBLEMS = 25


class DatasetFormatError(ValueError):
    """The data under a root does not follow the FullBodyManipulation format; ``problems`` lists every issue."""

    def __init__(self, root: Path, problems: list[str]) -> None:
        self.root = root
        self.problems = list(problems)
        listed = "\n".join(f"  - {p}" for p in problems[:_MAX_LISTED_PROBLEMS])
        more = len(problems) - _MAX_LISTED_PROBLEMS
        tail = f"\n  ... and {more} more" if more > 0 else ""
        super().__init__(
            f"{len(problems)} problem(s) in the FullBodyManipulation data under {root}:\n{listed}{tail}"
        )


@dataclass(frozen=True)
class ReaderConfig:
    """What to read and how strictly.

    Attributes:
        train_subjects: subject numbers of the training split.
        test_subjects: subject numbers of the test split.
        skip_objects: object names whose sequences are skipped (two-part objects in the release).
        min_length: sequences with fewer frames are an error (windows need at least this many valid frames).
        scale_tolerance: largest allowed relative spread ``(max - min) / |mean|`` of a record's ``obj_scale``.
        split_mismatch: ``"error"`` or ``"warn"`` when a record's file disagrees with its subject's split.
        missing_text: ``"error"``, or ``"skip"`` to drop sequences without a text annotation (with a logged
            count), which is what the reference code does with the release's unannotated sequences.
    """

    train_subjects: tuple[int, ...] = TRAIN_SUBJECTS
    test_subjects: tuple[int, ...] = TEST_SUBJECTS
    skip_objects: tuple[str, ...] = SKIPPED_OBJECTS
    min_length: int = 30
    scale_tolerance: float = 1e-3
    split_mismatch: Literal["error", "warn"] = "error"
    missing_text: Literal["error", "skip"] = "error"

    def __post_init__(self) -> None:
        overlap = set(self.train_subjects) & set(self.test_subjects)
        if overlap:
            raise ValueError(f"ReaderConfig: subjects {sorted(overlap)} are in both train_subjects and test_subjects")
        if self.min_length < 1:
            raise ValueError(f"ReaderConfig: min_length must be >= 1, got {self.min_length}")
        if self.split_mismatch not in ("error", "warn"):
            raise ValueError(f"ReaderConfig: split_mismatch must be 'error' or 'warn', got {self.split_mismatch!r}")
        if self.missing_text not in ("error", "skip"):
            raise ValueError(f"ReaderConfig: missing_text must be 'error' or 'skip', got {self.missing_text!r}")

    def split_of(self, subject: int) -> str | None:
        if subject in self.train_subjects:
            return "train"
        if subject in self.test_subjects:
            return "test"
        return None


@dataclass
class SequenceRecord:
    """One validated sequence (float64 arrays, radians, metres). ``T`` = number of frames."""

    seq_name: str
    subject: int
    object_name: str
    split: str
    source_file: str
    betas: np.ndarray          # [16]
    gender: str
    trans: np.ndarray          # [T, 3]
    root_orient: np.ndarray    # [T, 3] axis-angle
    pose_body: np.ndarray      # [T, 63] axis-angle, 21 joints
    rest_offsets: np.ndarray   # [24, 3]
    trans2joint: np.ndarray    # [3]
    obj_trans: np.ndarray      # [T, 3]
    obj_rot: np.ndarray        # [T, 3, 3]
    obj_scale: float           # constant per sequence (validated)
    contacts: np.ndarray       # [T, 4] float32
    text: str

    @property
    def num_frames(self) -> int:
        return int(self.trans.shape[0])


@dataclass
class FullBodyData:
    """Validated records by split, plus what was skipped."""

    root: Path
    splits: dict[str, list[SequenceRecord]]
    skipped: dict[str, int] = field(default_factory=dict)  # object name -> skipped sequence count
    without_text: list[str] = field(default_factory=list)  # sequences dropped by missing_text="skip"
    # object name -> its pose at frame 0 of its first valid record in file order (train file first): the release
    # rest frame of rest_object_geo/ and of the shipped SDF files (cano_traj_dataset.py,
    # extract_rest_pose_object_geometry_and_rotation)
    reference_poses: dict[str, ReferencePose] = field(default_factory=dict)

    @property
    def object_names(self) -> list[str]:
        """Sorted names of the objects used by the kept sequences (the ObjectLibrary index order)."""
        return sorted({r.object_name for recs in self.splits.values() for r in recs})


def parse_seq_name(seq_name: str) -> tuple[int, str, int]:
    """``"sub3_largebox_012"`` -> ``(3, "largebox", 12)``; raises ``ValueError`` on another pattern."""
    match = SEQ_NAME_PATTERN.match(seq_name)
    if match is None:
        raise ValueError(f"seq_name {seq_name!r} does not match 'sub{{N}}_{{object}}_{{idx}}'")
    return int(match.group(1)), match.group(2), int(match.group(3))


def input_files(root: Path | str, splits: tuple[str, ...] = ("train", "test")) -> list[Path]:
    """The files whose sizes and mtimes key the caches (pickles, meshes, texts, contacts; existing ones only)."""
    root = Path(root)
    files = [root / SPLIT_FILES[s] for s in splits]
    for folder in (MESH_DIR, TEXT_DIR, CONTACT_DIR):
        if (root / folder).is_dir():
            files.extend(sorted(p for p in (root / folder).iterdir() if p.is_file()))
    return [f for f in files if f.is_file()]


# ----------------------------------------------------------------------------------------------------- checks
_SHAPES: dict[str, tuple[Any, ...]] = {  # "T" is the record's frame count
    "trans": ("T", 3), "root_orient": ("T", 3), "pose_body": ("T", 63), "rest_offsets": (24, 3),
    "trans2joint": (3,), "obj_rot": ("T", 3, 3),
}
_REQUIRED_KEYS = ("seq_name", "betas", "gender", "trans", "root_orient", "pose_body", "rest_offsets",
                  "trans2joint", "obj_trans", "obj_rot", "obj_scale")
_HUMAN_KEYS = ("trans", "root_orient", "pose_body")
_OBJECT_KEYS = ("obj_trans", "obj_rot", "obj_scale")


def _as_float_array(value: Any) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return arr


def _shape_ok(shape: tuple[int, ...], expected: tuple[Any, ...]) -> bool:
    """Shape check where "T" matches any frame count (frame counts are compared separately)."""
    return len(shape) == len(expected) and all(e == "T" or e == n for e, n in zip(expected, shape))


def _validate_record(
    record: Any, where: str, config: ReaderConfig, problems: list[str]
) -> dict[str, Any] | None:
    """Check one pickle record; append problems; return normalised fields (without text/contacts) or None."""
    if not isinstance(record, dict):
        problems.append(f"{where}: record is a {type(record).__name__}, expected a dict")
        return None
    missing = [k for k in _REQUIRED_KEYS if k not in record]
    seq_name = record.get("seq_name")
    if isinstance(seq_name, bytes):
        seq_name = seq_name.decode()
    if isinstance(seq_name, np.ndarray) and seq_name.shape == ():
        seq_name = str(seq_name)
    label = f"{where}: sequence {seq_name!r}" if isinstance(seq_name, str) else where
    if missing:
        problems.append(f"{label}: missing key(s) {missing}")
        return None
    if not isinstance(seq_name, str):
        problems.append(f"{label}: key 'seq_name' is a {type(seq_name).__name__}, expected str")
        return None
    try:
        subject, object_name, _ = parse_seq_name(seq_name)
    except ValueError as exc:
        problems.append(f"{label}: bad seq_name: {exc}")
        return None
    start = len(problems)
    arrays: dict[str, np.ndarray] = {}
    for key in ("betas", "trans", "root_orient", "pose_body", "rest_offsets", "trans2joint",
                "obj_trans", "obj_rot", "obj_scale"):
        arr = _as_float_array(record[key])
        if arr is None:
            problems.append(f"{label}: key '{key}' is not numeric ({type(record[key]).__name__})")
            continue
        if not np.isfinite(arr).all():
            problems.append(f"{label}: key '{key}' has {int((~np.isfinite(arr)).sum())} NaN/inf value(s)")
        arrays[key] = arr
    if len(problems) > start:
        return None
    if arrays["obj_trans"].ndim == 3 and arrays["obj_trans"].shape[2:] == (1,):
        arrays["obj_trans"] = arrays["obj_trans"][..., 0]
    if arrays["obj_scale"].ndim == 2 and arrays["obj_scale"].shape[1:] == (1,):
        arrays["obj_scale"] = arrays["obj_scale"][:, 0]
    if arrays["pose_body"].ndim == 3 and arrays["pose_body"].shape[1:] == (21, 3):  # the release reshapes to Tx21x3
        arrays["pose_body"] = arrays["pose_body"].reshape(-1, 63)
    if arrays["betas"].size != 16 or arrays["betas"].ndim > 2:
        problems.append(f"{label}: key 'betas' has shape {arrays['betas'].shape}, expected (1, 16)")
    for key, expected in {**_SHAPES, "obj_trans": ("T", 3), "obj_scale": ("T",)}.items():
        if not _shape_ok(arrays[key].shape, expected):
            exp = "(" + ", ".join(map(str, expected)) + ("," if len(expected) == 1 else "") + ")"
            hint = {"obj_trans": " (Tx3x1 is also accepted)", "pose_body": " (Tx21x3 is also accepted)"}.get(key, "")
            problems.append(f"{label}: key '{key}' has shape {arrays[key].shape}, expected {exp}{hint}")
    if len(problems) > start:
        return None
    T = arrays["trans"].shape[0]
    human_T = {k: arrays[k].shape[0] for k in _HUMAN_KEYS}
    object_T = {k: arrays[k].shape[0] for k in _OBJECT_KEYS}
    if len(set(human_T.values())) > 1:
        problems.append(f"{label}: human keys disagree on the frame count: {human_T}")
        return None
    if len(set(object_T.values())) > 1 or T not in object_T.values():
        problems.append(
            f"{label}: human frames ({T}, from 'trans') differ from object frames {object_T}"
        )
        return None
    if T < config.min_length:
        problems.append(f"{label}: only {T} frames, fewer than min_length={config.min_length}")
        return None
    scale = arrays["obj_scale"]
    mean_scale = float(scale.mean())
    if mean_scale <= 0:
        problems.append(f"{label}: key 'obj_scale' has non-positive mean {mean_scale:g}")
        return None
    spread = float(scale.max() - scale.min()) / mean_scale
    if spread > config.scale_tolerance:
        problems.append(
            f"{label}: key 'obj_scale' is not constant over frames (relative spread {spread:.3g} > "
            f"scale_tolerance={config.scale_tolerance:g}); per-frame scales are not supported"
        )
        return None
    gender = record["gender"]
    if isinstance(gender, bytes):
        gender = gender.decode()
    gender = str(np.asarray(gender).reshape(-1)[0]) if isinstance(gender, np.ndarray) else str(gender)
    return {
        "seq_name": seq_name, "subject": subject, "object_name": object_name, "gender": gender,
        "betas": arrays["betas"].reshape(16), "trans": arrays["trans"], "root_orient": arrays["root_orient"],
        "pose_body": arrays["pose_body"], "rest_offsets": arrays["rest_offsets"],
        "trans2joint": arrays["trans2joint"], "obj_trans": arrays["obj_trans"], "obj_rot": arrays["obj_rot"],
        "obj_scale": mean_scale,
    }


def _read_text(root: Path, seq_name: str, problems: list[str]) -> str | None:
    path = root / TEXT_DIR / f"{seq_name}.json"
    if not path.is_file():
        problems.append(f"{path}: missing text annotation for sequence {seq_name!r} (missing_text='skip' drops "
                        f"unannotated sequences)")
        return None
    try:
        content = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problems.append(f"{path}: unreadable JSON for sequence {seq_name!r}: {exc}")
        return None
    if not isinstance(content, dict) or not isinstance(content.get(seq_name), str):
        problems.append(f"{path}: expected {{{seq_name!r}: sentence}}, got keys "
                        f"{list(content)[:3] if isinstance(content, dict) else type(content).__name__}")
        return None
    return content[seq_name]


def _read_contacts(root: Path, seq_name: str, num_frames: int, problems: list[str]) -> np.ndarray | None:
    path = root / CONTACT_DIR / f"{seq_name}.npy"
    if not path.is_file():
        problems.append(f"{path}: missing contact labels for sequence {seq_name!r}")
        return None
    try:
        contacts = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        problems.append(f"{path}: unreadable contact labels for sequence {seq_name!r}: {exc}")
        return None
    if contacts.shape != (num_frames, 4):
        problems.append(f"{path}: contact labels of {seq_name!r} have shape {contacts.shape}, "
                        f"expected ({num_frames}, 4) (frames of the sequence x lhand/rhand/lfoot/rfoot)")
        return None
    contacts = contacts.astype(np.float32)
    if not np.isfinite(contacts).all():
        problems.append(f"{path}: contact labels of {seq_name!r} contain NaN/inf")
        return None
    return contacts


def _load_pickle(path: Path, problems: list[str]) -> list[Any] | None:
    import joblib

    if not path.is_file():
        problems.append(f"{path}: missing file (expected the joblib pickle {path.name} of the release)")
        return None
    try:
        content = joblib.load(path)
    except Exception as exc:  # joblib/pickle raise many exception types on corrupt files
        problems.append(f"{path}: unreadable pickle ({type(exc).__name__}: {exc})")
        return None
    if not isinstance(content, dict):
        problems.append(f"{path}: expected a dict of sequence records, got {type(content).__name__}")
        return None
    return list(content.values())


def _log_scale_spread(splits: dict[str, list[SequenceRecord]], poses: dict[str, ReferencePose]) -> None:
    """Log where a sequence's object scale differs from its reference pose's: the release bakes the latter into the
    rest geometry (BPS, SDF, vertices), mamihoi uses each sequence's own."""
    spread: dict[str, float] = {}
    for r in (r for recs in splits.values() for r in recs):
        spread[r.object_name] = max(spread.get(r.object_name, 0.0), abs(r.obj_scale / poses[r.object_name].scale - 1))
    varying = {name: round(value, 4) for name, value in spread.items() if value > 1e-3}
    if varying:
        logger.info("object scale differs between sequences of one object (largest |s / s_ref - 1|): %s; the release "
                    "uses the reference-pose scale for the geometry, mamihoi each sequence's own", varying)


def read_fullbody(
    root: Path | str, *, config: ReaderConfig | None = None, splits: tuple[str, ...] = ("train", "test")
) -> FullBodyData:
    """Read and validate the pickles, texts and contact labels under ``root``.

    Both files in ``splits`` are read (the split of a sequence comes from its subject). Raises
    :class:`DatasetFormatError` listing every problem, or ``FileNotFoundError`` for a missing root.
    """
    config = config or ReaderConfig()
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"FullBodyManipulation root {root} does not exist; download the release (see "
                                f"docs/tutorials/train-fullbody.md) or run `python -m mamihoi.synthetic --root {root}`")
    unknown = [s for s in splits if s not in SPLIT_FILES]
    if unknown:
        raise ValueError(f"splits: unknown split(s) {unknown}; expected a subset of {tuple(SPLIT_FILES)}")
    problems: list[str] = []
    skipped: dict[str, int] = {}
    fields_by_split: dict[str, list[dict[str, Any]]] = {s: [] for s in splits}
    seen: dict[str, str] = {}
    reference_poses: dict[str, ReferencePose] = {}
    mismatched = 0
    for file_split in splits:
        path = root / SPLIT_FILES[file_split]
        records = _load_pickle(path, problems)
        for i, record in enumerate(records or []):
            name = record.get("seq_name") if isinstance(record, dict) else None
            parsed = SEQ_NAME_PATTERN.match(name) if isinstance(name, str) else None
            if parsed is not None and parsed.group(2) in config.skip_objects:
                skipped[parsed.group(2)] = skipped.get(parsed.group(2), 0) + 1
                continue
            fields = _validate_record(record, f"{path.name}[record {i}]", config, problems)
            if fields is None:
                continue
            seq = fields["seq_name"]
            if seq in seen:
                problems.append(f"{path.name}: sequence {seq!r} appears twice (also in {seen[seq]})")
                continue
            seen[seq] = path.name
            if fields["object_name"] not in reference_poses:
                reference_poses[fields["object_name"]] = ReferencePose(
                    np.array(fields["obj_rot"][0]), float(fields["obj_scale"]), seq)
            split = config.split_of(fields["subject"])
            if split is None:
                problems.append(f"{path.name}: sequence {seq!r}: subject {fields['subject']} is in neither "
                                f"train_subjects {config.train_subjects} nor test_subjects {config.test_subjects}")
                continue
            if split != file_split:
                if config.split_mismatch == "error":
                    problems.append(f"{path.name}: sequence {seq!r}: subject {fields['subject']} belongs to the "
                                    f"{split} split but the record is in the {file_split} file "
                                    f"(set split_mismatch='warn' to follow the subject)")
                    continue
                mismatched += 1
            if split in fields_by_split:
                fields_by_split[split].append({**fields, "source_file": path.name, "split": split})
    objects = sorted({f["object_name"] for recs in fields_by_split.values() for f in recs})
    for name in objects:
        if not mesh_path(root, name).is_file():
            users = [f["seq_name"] for recs in fields_by_split.values() for f in recs if f["object_name"] == name]
            problems.append(f"{mesh_path(root, name)}: missing mesh for unknown object {name!r} "
                            f"(used by {len(users)} sequence(s), e.g. {users[0]!r})")
    result: dict[str, list[SequenceRecord]] = {s: [] for s in splits}
    no_text: list[str] = []
    for split, recs in fields_by_split.items():
        for fields in recs:
            if config.missing_text == "skip" and not (root / TEXT_DIR / f"{fields['seq_name']}.json").is_file():
                no_text.append(fields["seq_name"])
                continue
            text = _read_text(root, fields["seq_name"], problems)
            contacts = _read_contacts(root, fields["seq_name"], fields["trans"].shape[0], problems)
            if text is not None and contacts is not None:
                result[split].append(SequenceRecord(**fields, contacts=contacts, text=text))
    if problems:
        raise DatasetFormatError(root, problems)
    if skipped:
        logger.info("skipped %d sequence(s) of two-part objects: %s", sum(skipped.values()), skipped)
    if no_text:
        logger.warning("skipped %d sequence(s) without a text annotation (missing_text='skip'), e.g. %s",
                       len(no_text), no_text[:3])
    if mismatched:
        logger.warning("%d sequence(s) were in the file of the other split; they follow their subject", mismatched)
    for recs in result.values():
        recs.sort(key=lambda r: r.seq_name)
    _log_scale_spread(result, reference_poses)
    return FullBodyData(root=root, splits=result, skipped=skipped, without_text=no_text,
                        reference_poses=reference_poses)
