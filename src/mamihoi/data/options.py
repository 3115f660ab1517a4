"""The typed option groups of :class:`~mamihoi.data.HOIDataModule`, declared once: ``reader=``, ``windows=``,
``text=``, ``bps=``, ``sdf=``.

Defaults are the released protocol (:mod:`mamihoi.format.protocol`; lijiaman/chois_release
``manip/data/cano_traj_dataset.py`` for the splits, windows and BPS) or, where the datamodule builds a lower-level
object, that object's default (:class:`~mamihoi.data.windows.WindowConfig`,
:class:`~mamihoi.data.fullbody.ReaderConfig`, :class:`~mamihoi.data.text_encoder.CLIPTextEncoder`). jsonargparse
builds the groups from YAML directly (``data.windows.length: 120``). The loader settings (``root``, batch sizes,
workers, ``cache_dir``, validation split, shuffle, seed) stay flat keywords of the datamodule.

The flat constructor keywords of earlier releases (``window``, ``text_pretrained``, ``bps_frame``...) are translated
by :func:`groups_from_flat`, in one place; :data:`FLAT_NAMES` says where each one went, and
:func:`upgrade_settings` reads either form of stored ``datamodule_hyper_parameters``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from mamihoi._options import flat_message as shared_flat_message
from mamihoi._options import apply_flat, options_from
from mamihoi.data.bps import BPS_TARGETS, SURFACE_SAMPLES, BPSTarget
from mamihoi.data.dataset import BPS_FRAMES, BPSFrame
from mamihoi.data.fullbody import ReaderConfig
from mamihoi.data.objects import SDF_GRID_DIM
from mamihoi.data.text_encoder import TEXT_MODEL
from mamihoi.data.windows import WindowConfig
from mamihoi.format.protocol import (
    SKIPPED_OBJECTS, TEST_SUBJECTS, TRAIN_SUBJECTS, WAYPOINT_FRAMES, WINDOW_FRAMES, WINDOW_STRIDE_FRAMES,
)

__all__ = [
    "ReaderOptions", "WindowOptions", "TextOptions", "BPSOptions", "SDFOptions", "FLAT_NAMES", "GROUPS",
    "LOADER_NAMES", "as_group", "flat_message", "group_dicts", "groups_from_flat", "upgrade_settings",
]

@dataclass(frozen=True)
class ReaderOptions:
    """Which FullBodyManipulation sequences are read, and how strictly (:class:`~mamihoi.data.fullbody.ReaderConfig`).

    Attributes:
        train_subjects: subjects of the training split. 1-15, the release's.
        test_subjects: subjects of the test split. 16 and 17, the release's.
        skip_objects: objects left out. The release skips the two-part vacuum and mop.
        scale_tolerance: largest relative spread of a record's per-frame ``obj_scale``. It must be constant.
        missing_text: sequences without text. "error", or "skip" to drop them (as the release does).
    """

    train_subjects: tuple[int, ...] = TRAIN_SUBJECTS
    test_subjects: tuple[int, ...] = TEST_SUBJECTS
    skip_objects: tuple[str, ...] = SKIPPED_OBJECTS
    scale_tolerance: float = ReaderConfig.scale_tolerance
    missing_text: Literal["error", "skip"] = ReaderConfig.missing_text


@dataclass(frozen=True)
class WindowOptions:
    """How sequences are cut into windows (:class:`~mamihoi.data.windows.WindowConfig`).

    Attributes:
        length: frames per window. 120 = 4 s at 30 fps, the release's ``--window``.
        stride: frames between training window starts.
        min_length: fewest valid frames of a window. Padded windows need as many; shorter sequences are an error
            (the release keeps down to 1).
        tail_windows: keep padded tail windows. Training windows that run past a sequence's end.
        full_test_windows: test windows only from full-length sequences. Those of at least ``length`` frames, as
            the release evaluates; False adds the shorter ones as padded windows.
        canonical_heading: the canonical frame's heading. "root_x" (the release's) or "left_hip" (see
            :mod:`mamihoi.data.windows`).
        waypoint_frames: waypoint frames (0-based). The object COM x, y at these frames is the waypoint
            condition (29, 59, 89: every 30 frames, paper Sec. 3.1).
    """

    length: int = WINDOW_FRAMES
    stride: int = WINDOW_STRIDE_FRAMES
    min_length: int = WindowConfig.min_length
    tail_windows: bool = WindowConfig.tail_windows
    full_test_windows: bool = WindowConfig.full_test_windows
    canonical_heading: Literal["root_x", "left_hip"] = WindowConfig.heading
    waypoint_frames: tuple[int, ...] = WAYPOINT_FRAMES


@dataclass(frozen=True)
class TextOptions:
    """The frozen CLIP text encoder whose embeddings are cached (:class:`~mamihoi.data.text_encoder.CLIPTextEncoder`).

    Attributes:
        model_name: open_clip architecture. "ViT-B-32", the release's CLIP.
        pretrained: CLIP weights: a file or an open_clip tag. None = a random tower (not semantic).
        normalise: L2-normalise the embeddings. The release does not.
        device: where the tower runs while the caches are built.
    """

    model_name: str = TEXT_MODEL
    pretrained: str | None = None
    normalise: bool = False
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.pretrained is not None:  # a plain string, so checkpoints load with weights_only
            object.__setattr__(self, "pretrained", str(self.pretrained))


@dataclass(frozen=True)
class BPSOptions:
    """The object's basis point set and the frame it refers to (:mod:`mamihoi.data.bps`).

    Attributes:
        target: what offsets point to. "vertices" (the mesh vertices, as the release) or "surface" (vertices
            plus ``surface_samples`` area-uniform surface samples).
        surface_samples: area-uniform surface samples for ``target="surface"``.
        frame: BPS reference frame. The frame BPS and object-rotation channels refer to: "random" (the release's
            ``--use_random_frame_bps``: drawn per training sample, fixed per evaluation window) or "first".
        basis: a BPS basis file. The release's ``bps.pt`` (:func:`mamihoi.data.bps.load_basis`); None = the
            library's seeded basis (:func:`mamihoi.data.bps.basis_points`). Part of the caches' key.
        eval_frame_seed: seed of the evaluation windows' reference frames. With ``frame="random"``; apart from
            the datamodule's ``seed`` so that runs trained with other seeds are evaluated on the same inputs.
        workers: threads for the k-d tree queries (-1: all cores).
    """

    target: BPSTarget = "vertices"
    surface_samples: int = SURFACE_SAMPLES
    frame: BPSFrame = "random"
    basis: str | None = None
    eval_frame_seed: int = 0
    workers: int = -1

    def __post_init__(self) -> None:
        if self.target not in BPS_TARGETS:
            raise ValueError(f"BPSOptions.target must be one of {BPS_TARGETS}, got {self.target!r}")
        if self.frame not in BPS_FRAMES:
            raise ValueError(f"BPSOptions.frame must be one of {BPS_FRAMES}, got {self.frame!r}")
        if self.surface_samples < 0:
            raise ValueError(f"BPSOptions.surface_samples must be >= 0, got {self.surface_samples}")
        if self.basis is not None:
            object.__setattr__(self, "basis", str(self.basis))


@dataclass(frozen=True)
class SDFOptions:
    """The objects' signed distance grids (:class:`~mamihoi.data.objects.ObjectLibrary`).

    Attributes:
        grid_dim: samples per axis of computed grids. Grids are computed when the dataset ships none, or
            ``use_shipped`` is False.
        use_shipped: read the shipped grids when present. ``rest_object_sdf_256_npy_files``, in the release's
            frame and unit, checked against the meshes; False ignores that folder and computes grids here.
    """

    grid_dim: int = SDF_GRID_DIM
    use_shipped: bool = True


#: group keyword of HOIDataModule -> its dataclass
GROUPS: dict[str, type] = {"reader": ReaderOptions, "windows": WindowOptions, "text": TextOptions,
                           "bps": BPSOptions, "sdf": SDFOptions}
#: the datamodule's flat keywords (loader settings), which no group holds
LOADER_NAMES: tuple[str, ...] = ("root", "batch_size", "eval_batch_size", "num_workers", "pin_memory",
                                 "body_model_folder", "cache_dir", "val_split", "val_fraction", "shuffle",
                                 "drop_last", "seed")

#: each flat constructor keyword of earlier releases -> (group, field)
FLAT_NAMES: dict[str, tuple[str, str]] = {
    "window": ("windows", "length"), "stride": ("windows", "stride"), "min_window_length": ("windows", "min_length"),
    **{name: ("windows", name) for name in ("tail_windows", "full_test_windows", "canonical_heading",
                                            "waypoint_frames")},
    **{f"text_{f.name}": ("text", f.name) for f in fields(TextOptions)},
    "text_normalize": ("text", "normalise"),
    **{f.name: ("reader", f.name) for f in fields(ReaderOptions)},
    "sdf_grid_dim": ("sdf", "grid_dim"), "use_shipped_sdf": ("sdf", "use_shipped"),
    **{f"bps_{f.name}": ("bps", f.name) for f in fields(BPSOptions) if f.name != "eval_frame_seed"},
    "eval_frame_seed": ("bps", "eval_frame_seed"),
}


def as_group(name: str, value: Any) -> Any:
    """``value`` as the dataclass of group ``name``: itself, or a mapping of its fields (a stored checkpoint's)."""
    return options_from(GROUPS[name], value, name)


def groups_from_flat(flat: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Apply flat keywords of earlier releases (``window=64, bps_frame="first"``) onto the option groups.

    ``base``: the groups to start from (name -> dataclass or mapping; missing ones are the defaults). Raises
    ``TypeError`` for an unknown keyword. ``text_normalize`` (the earliest spelling) wins over ``text_normalise``
    unless it is None, as the flat constructor had it (whose saved hyperparameters hold both).
    """
    flat = dict(flat)
    if flat.get("text_normalize") is not None:
        flat["text_normalise"] = flat["text_normalize"]
    flat.pop("text_normalize", None)
    return apply_flat("HOIDataModule", flat, FLAT_NAMES, GROUPS, base, where="mamihoi.data.options")


def flat_message(flat: Mapping[str, Any]) -> str:
    """The deprecation message of flat keywords: ``HOIDataModule(window=...) is deprecated: use
    windows=WindowOptions(length=...)``, one clause per keyword."""
    return shared_flat_message("HOIDataModule", list(flat), FLAT_NAMES, GROUPS)


def group_dicts(groups: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Plain dicts of the groups (what a checkpoint stores and jsonargparse rebuilds)."""
    return {name: asdict(as_group(name, groups[name])) for name in GROUPS}


def upgrade_settings(saved: Mapping[str, Any]) -> dict[str, Any]:
    """Stored ``datamodule_hyper_parameters`` (flat, of earlier releases, or grouped) as today's keyword arguments
    of :class:`~mamihoi.data.HOIDataModule`, the groups as plain dicts; keys it no longer knows are left out.

    The one place that reads saved datamodule settings (``mamihoi.pipeline``, the benchmarks' checkpoint loaders).
    """
    loader = {key: saved[key] for key in LOADER_NAMES if key in saved}
    flat = {key: value for key, value in saved.items() if key in FLAT_NAMES}
    return {**loader, **group_dicts(groups_from_flat(flat, {k: saved[k] for k in GROUPS if k in saved}))}
