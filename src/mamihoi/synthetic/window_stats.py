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
* median displacement (cm) and median hand-contact fraction of the windows;
* directions: where the windows that move the object across the floor (farther than ``displacement`` in the
  floor plane: lifting alone does not count) move it relative to the body, the histogram a model learns its
  "which way do objects go" prior from. The direction of a window is the angle of the object centre's floor
  displacement at its farthest frame, relative to the body's heading at the window's first frame: the xy of
  ``R_root e_x`` (the release's heading rule; the pelvis' x axis is the body's left), turned by -90 degrees to
  the body's forward (:func:`window_interaction`, ``direction``). The table gives the shares of the four
  90-degree sectors centred on forward, left, backward and right, and the largest share any 90-degree sector
  holds (:func:`max_sector_share`).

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

from mamihoi.body.rotations import rot6d_to_matrix
from mamihoi.data.fullbody import FullBodyData, read_fullbody
from mamihoi.data.objects import load_object_mesh
from mamihoi.data.windows import WindowConfig, compute_frames, frame_indices, window_starts

__all__ = ["WindowInteraction", "SplitSummary", "DirectionSummary", "SECTORS", "window_interaction", "summarize",
           "directions", "max_sector_share", "rest_vertex_means", "dataset_window_stats", "main"]

#: the direction sectors of the table: name -> centre, degrees counter-clockwise from the body's forward
SECTORS = {"forward": 0.0, "left": 90.0, "backward": 180.0, "right": -90.0}


@dataclass
class WindowInteraction:
    """Per-window interaction measures of one split (``N`` windows).

    Attributes:
        seq_index, start, length: ``[N]`` int64, the windows as :func:`~mamihoi.data.windows.window_starts`
            gives them. contact_fraction: ``[N]`` share of valid frames with a hand contact label on.
        displacement: ``[N]`` metres, max over valid frames of ``|c_t - c_0|`` (object centre, 3D).
        floor_displacement: ``[N]`` metres, the same in the floor plane (x, y).
        direction: ``[N]`` degrees in (-180, 180], counter-clockwise from the body's forward at the window's first
            frame: the angle of the floor displacement at its farthest frame (see the module docstring;
            meaningless for windows that barely move on the floor).
        seq_names: the split's sequence names (``seq_index`` refers to them).
    """

    seq_index: np.ndarray
    start: np.ndarray
    length: np.ndarray
    contact_fraction: np.ndarray
    displacement: np.ndarray
    floor_displacement: np.ndarray
    direction: np.ndarray
    seq_names: list[str]


@dataclass
class SplitSummary:
    """The printed row: ``windows``, ``contact_share`` and ``displaced_share`` in [0, 1], medians in cm / [0, 1]."""

    windows: int
    contact_share: float
    displaced_share: float
    median_displacement_cm: float
    median_contact_fraction: float


@dataclass
class DirectionSummary:
    """The direction row of one split: ``moving`` windows (floor displacement beyond the threshold), ``shares`` of
    each of :data:`SECTORS` among them and ``max_sector`` the largest share any 90-degree sector holds, in [0, 1]."""

    moving: int
    shares: dict[str, float]
    max_sector: float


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
    offset = centre - centre[:, :1]
    distance = offset.norm(dim=-1).amax(dim=1)
    floor, farthest = offset[..., :2].norm(dim=-1).max(dim=1)
    move = offset[torch.arange(len(offset)), farthest, :2]  # [N, 2]
    heading = rot6d_to_matrix(store.joint_rot6d[frames[:, 0], 0].double())[:, :2, 0]  # R_root e_x: the body's left
    # forward is the left turned by -90 degrees: relative to it, the angle from the left plus 90; into (-180, 180]
    angle = torch.rad2deg(torch.atan2(move[:, 1], move[:, 0]) - torch.atan2(heading[:, 1], heading[:, 0])) + 90.0
    direction = 180.0 - torch.remainder(180.0 - angle, 360.0)
    hand = (store.contacts[frames][..., :2] > 0.5).any(dim=-1) & valid
    return WindowInteraction(seq_index=seq_index, start=start, length=length,
                             contact_fraction=hand.sum(dim=1).numpy() / length, displacement=distance.numpy(),
                             floor_displacement=floor.numpy(), direction=direction.numpy(),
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


def max_sector_share(angles_deg: np.ndarray, width: float = 90.0) -> float:
    """The largest share of ``angles_deg [N]`` (degrees) that one sector of ``width`` degrees holds, over every
    placement of the sector on the circle (0 for no angles)."""
    if len(angles_deg) == 0:
        return 0.0
    a = np.sort(np.mod(np.asarray(angles_deg, np.float64), 360.0))
    # a sector [a_i, a_i + width] starting at each angle (the best one starts at an angle); the circle unrolled
    unrolled = np.concatenate([a, a + 360.0])
    inside = np.searchsorted(unrolled, a + width, side="right") - np.arange(len(a))
    return float(inside.max() / len(a))


def directions(stats: WindowInteraction, *, displacement: float = 0.3) -> DirectionSummary:
    """Direction shares of the windows whose object moves farther than ``displacement`` metres on the floor."""
    moving = stats.direction[stats.floor_displacement > displacement]
    shares = {}
    for name, centre in SECTORS.items():
        off = np.mod(moving - centre + 180.0, 360.0) - 180.0  # (-180, 180] from the centre
        shares[name] = float(np.mean((off >= -45.0) & (off < 45.0))) if len(moving) else 0.0
    return DirectionSummary(moving=len(moving), shares=shares, max_sector=max_sector_share(moving))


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
    print(f"\ndirections of the object in the windows that move it > {100 * args.displacement:.0f} cm across the "
          "floor, relative to the body at the window's first frame (90-degree sectors centred on each; max: the "
          "largest share any 90-degree sector holds)")
    print(f"{'split':<6} {'moving':>8} " + " ".join(f"{name + ' %':>11}" for name in SECTORS)
          + f" {'max sector %':>13}")
    for split, s in stats.items():
        d = directions(s, displacement=args.displacement)
        print(f"{split:<6} {d.moving:>8} " + " ".join(f"{100 * d.shares[name]:>11.1f}" for name in SECTORS)
              + f" {100 * d.max_sector:>13.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
