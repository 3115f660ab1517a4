"""How much interaction the windows of a dataset folder show, as the DataModule cuts them.

``python -m mamihoi.synthetic.window_stats --root DIR`` reads ``DIR`` with
:func:`mamihoi.data.fullbody.read_fullbody`, cuts each split into windows with
:func:`mamihoi.data.windows.window_starts` (train: every ``stride`` frames, test: the first window of each
sequence), takes the object centre from :func:`mamihoi.data.windows.compute_frames` (``s R m + t`` with ``m``
the rest vertex mean of the mesh under ``captured_objects/``) and prints per split:

* windows: how many;
* contact %: share of windows whose valid frames have a hand contact label (left or right) on at least
  ``contact_fraction`` (default 20 %) of them;
* displaced %: share of windows where the object centre gets farther than ``displacement`` (default 30 cm) from
  where it is at the window's first frame (maximum over the valid frames, 3D distance);
* median displacement (cm) and median hand-contact fraction of the windows.

It works on any root in the FullBodyManipulation layout (the real release too). Everything is vectorised over
windows and frames (one gather through :func:`mamihoi.data.windows.frame_indices`; no SDF or BPS is needed).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mamihoi.data.fullbody import FullBodyData, read_fullbody
from mamihoi.data.objects import load_object_mesh
from mamihoi.data.windows import WindowConfig, compute_frames, frame_indices, window_starts

__all__ = ["WindowInteraction", "SplitSummary", "window_interaction", "summarize", "rest_vertex_means",
           "dataset_window_stats", "main"]


@dataclass
class WindowInteraction:
    """Per-window interaction measures of one split (``N`` windows).

    Attributes:
        seq_index, start, length: ``[N]`` int64, the windows as :func:`~mamihoi.data.windows.window_starts`
            gives them. contact_fraction: ``[N]`` share of valid frames with a hand contact label on.
        displacement: ``[N]`` metres, max over valid frames of ``|c_t - c_0|`` (object centre, 3D).
        seq_names: the split's sequence names (``seq_index`` refers to them).
    """

    seq_index: np.ndarray
    start: np.ndarray
    length: np.ndarray
    contact_fraction: np.ndarray
    displacement: np.ndarray
    seq_names: list[str]


@dataclass
class SplitSummary:
    """The printed row: ``windows``, ``contact_share`` and ``displaced_share`` in [0, 1], medians in cm / [0, 1]."""

    windows: int
    contact_share: float
    displaced_share: float
    median_displacement_cm: float
    median_contact_fraction: float


def window_interaction(data: FullBodyData, split: str, rest_means: dict[str, torch.Tensor],
                       config: WindowConfig = WindowConfig()) -> WindowInteraction:
    """Contact fraction and object displacement of every window of ``data.splits[split]``.

    ``rest_means[name]`` is the rest vertex mean ``[3]`` of each object's mesh (metres). The frames come from
    :func:`~mamihoi.data.windows.compute_frames` (the object centre and contacts the windows are built from).
    """
    records = data.splits.get(split)
    if not records:
        raise ValueError(f"window_interaction: split {split!r} has no sequences under {data.root}")
    store = compute_frames(records, rest_means)
    seq_index, start, length = window_starts(store.seq_length, config, train=split == "train")
    frames, valid = frame_indices(store, torch.from_numpy(seq_index), torch.from_numpy(start),
                                  torch.from_numpy(length), config.window)
    centre = store.object_com.double()[frames]  # [N, W, 3]; padded frames repeat the last valid one
    distance = (centre - centre[:, :1]).norm(dim=-1).amax(dim=1)
    hand = (store.contacts[frames][..., :2] > 0.5).any(dim=-1) & valid
    return WindowInteraction(seq_index=seq_index, start=start, length=length,
                             contact_fraction=hand.sum(dim=1).numpy() / length, displacement=distance.numpy(),
                             seq_names=[r.seq_name for r in records])


def summarize(stats: WindowInteraction, *, contact_fraction: float = 0.2, displacement: float = 0.3) -> SplitSummary:
    """The table row of one split: shares of windows over the two thresholds (fraction, metres) and medians."""
    return SplitSummary(
        windows=len(stats.seq_index),
        contact_share=float(np.mean(stats.contact_fraction >= contact_fraction)),
        displaced_share=float(np.mean(stats.displacement > displacement)),
        median_displacement_cm=100.0 * float(np.median(stats.displacement)),
        median_contact_fraction=float(np.median(stats.contact_fraction)),
    )


def rest_vertex_means(root: str | Path, names) -> dict[str, torch.Tensor]:
    """``{name: [3]}`` rest vertex mean of ``captured_objects/{name}_cleaned_simplified.obj`` (float32 as the
    :class:`~mamihoi.data.objects.ObjectLibrary` computes it)."""
    return {n: torch.as_tensor(np.asarray(load_object_mesh(root, n).vertices), dtype=torch.float32).mean(0)
            for n in names}


def dataset_window_stats(root: str | Path, config: WindowConfig = WindowConfig(), *,
                         splits: tuple[str, ...] = ("train", "test")) -> dict[str, WindowInteraction]:
    """:func:`window_interaction` of each split present under ``root``."""
    data = read_fullbody(root, splits=splits)
    means = rest_vertex_means(root, data.object_names)
    return {s: window_interaction(data, s, means, config) for s in splits if data.splits.get(s)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mamihoi.synthetic.window_stats",
                                     description="interaction statistics of a dataset's windows")
    parser.add_argument("--root", required=True, help="dataset folder (FullBodyManipulation layout)")
    parser.add_argument("--window", type=int, default=WindowConfig.window, help="frames per window (default 120)")
    parser.add_argument("--stride", type=int, default=WindowConfig.stride, help="training stride (default 30)")
    parser.add_argument("--contact-fraction", type=float, default=0.2,
                        help="a contact window has hand contact on at least this share of frames (default 0.2)")
    parser.add_argument("--displacement", type=float, default=0.3,
                        help="a displaced window moves the object farther than this, metres (default 0.3)")
    args = parser.parse_args(argv)
    # waypoints play no part here; keep the defaults' min_length unless the window is shorter
    config = WindowConfig(window=args.window, stride=args.stride, min_length=min(WindowConfig.min_length, args.window),
                          waypoint_frames=())
    stats = dataset_window_stats(args.root, config)
    print(f"windows of {args.root} (window {config.window}, stride {config.stride}; contact: hand label on "
          f">= {100 * args.contact_fraction:.0f} % of valid frames; displaced: object centre > "
          f"{100 * args.displacement:.0f} cm from its window-start position)")
    print(f"{'split':<6} {'windows':>8} {'contact %':>10} {'displaced %':>12} {'median disp cm':>15} "
          f"{'median contact':>15}")
    for split, s in stats.items():
        row = summarize(s, contact_fraction=args.contact_fraction, displacement=args.displacement)
        print(f"{split:<6} {row.windows:>8} {100 * row.contact_share:>10.1f} {100 * row.displaced_share:>12.1f} "
              f"{row.median_displacement_cm:>15.1f} {row.median_contact_fraction:>15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
