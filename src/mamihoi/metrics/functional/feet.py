"""Motion quality of the feet (paper Appendix B.3): foot sliding FS, foot height Hfeet, floor estimation
(the released code's DBSCAN over static toe heights, vectorised).

Joint indices follow ``mamihoi.body.skeleton``: ankles 7/8, toes ("feet") 10/11. z is up, metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from mamihoi.body import skeleton as S
from mamihoi.metrics.functional._checks import check_finite, check_float, check_mask, zero_padding

ANKLE_JOINTS: tuple[int, int] = (S.LEFT_ANKLE, S.RIGHT_ANKLE)
TOE_JOINTS: tuple[int, int] = (S.LEFT_FOOT, S.RIGHT_FOOT)
SLIDING_JOINTS: tuple[int, ...] = (*ANKLE_JOINTS, *TOE_JOINTS)
SLIDING_HEIGHTS: tuple[float, ...] = (0.08, 0.08, 0.04, 0.04)
STATIC_TOE_STEP = 0.005  # metres per frame (0.15 m/s at 30 fps), the reference's static-foot threshold
FLOOR_QUANTILE = 0.1  # a robust alternative to the DBSCAN floor (``estimate_floor_height(quantile=...)``)
DBSCAN_EPS = 0.005  # metres: the released code's DBSCAN over static toe heights
DBSCAN_MIN_SAMPLES = 3


def _checked_joints(joints: Tensor, mask: Tensor, validate_args: bool) -> Tensor:
    if not validate_args:
        return mask.sum(dim=1)
    check_float("joints", joints, (None, 3), batch_dims=2)
    lengths = check_mask(mask, joints.shape[0], joints.shape[1])
    check_finite("joints", joints, mask)
    return lengths


def _floor_tensor(floor_height: Tensor | float, joints: Tensor) -> Tensor:
    floor = torch.as_tensor(floor_height, dtype=joints.dtype, device=joints.device)
    if floor.dim() == 0:
        floor = floor.expand(joints.shape[0])
    if tuple(floor.shape) != (joints.shape[0],):
        raise ValueError(f"floor_height: expected a float or shape [{joints.shape[0]}], got {list(floor.shape)}")
    if not bool(torch.isfinite(floor).all()):
        raise ValueError("floor_height: must be finite")
    return floor


def _first_outside(xs: Tensor, lengths: Tensor, start: Tensor, eps: float, *, step: int) -> Tensor:
    """For each sorted position i, move ``start`` (an estimate from ``searchsorted``) to the exact boundary of
    i's eps-neighbourhood on one side: the first position j (``step`` +1: right, -1: left) with
    ``|x_j - x_i| > eps`` computed as a rounded difference, the test a distance-based DBSCAN makes."""
    batch, count = xs.shape
    pos = torch.arange(count, device=xs.device).expand(batch, count)
    real = pos < lengths[:, None]  # padding (+inf) stays put

    def inside(j: Tensor) -> Tensor:
        ok = (j >= 0) & (j < lengths[:, None])
        other = torch.gather(xs, 1, j.clamp(0, count - 1))
        return ok & ((other - xs).abs() <= eps)

    j = start if step > 0 else start - 1  # j: the first candidate outside, on the side of ``step``
    while True:  # a few ulps of disagreement between x_i + eps and a rounded difference; usually 0 passes
        grow = real & inside(j)
        shrink = real & ~grow & (j - step != pos) & ~inside(j - step)
        if not bool(grow.any() or shrink.any()):
            return j
        j = j + step * grow.long() - step * shrink.long()


def dbscan_lowest_cluster_median(
    heights: Tensor, valid: Tensor, *, eps: float = DBSCAN_EPS, min_samples: int = DBSCAN_MIN_SAMPLES
) -> Tensor:
    """Per row, 1-D DBSCAN of the valid ``heights``; the smallest median over its label groups.

    DBSCAN (scikit-learn semantics, Euclidean, inclusive ``|x_i - x_j| <= eps``): a point is *core* when at
    least ``min_samples`` points (itself included) lie within ``eps``; a cluster is a chain of core points
    with gaps ``<= eps`` plus the non-core points within ``eps`` of one of its cores; a non-core point within
    ``eps`` of cores of two clusters goes to the cluster whose earliest core (in row order) comes first, as in
    scikit-learn's expansion order; the rest is noise (label -1). As in the released evaluation code (lijiaman/
    chois_release ``evaluation_metrics.py``, ``determine_floor_height_and_contacts``), the *noise* points form
    one more group, and the result is the smallest group median (mean of the two middle values for an even
    count). In 1-D a DBSCAN is a sort and gap tests: O(N log N) per row, vectorised over rows.

    Args:
        heights: ``[B, N]`` values (metres), in the row order that decides contested points.
        valid: ``[B, N]`` bool, the points to cluster (the others are ignored).

    Returns:
        ``[B]``; NaN for a row without valid points.
    """
    if eps < 0 or min_samples < 1:
        raise ValueError(f"eps and min_samples: expected eps >= 0 and min_samples >= 1, got {eps}, {min_samples}")
    batch, count = heights.shape
    device = heights.device
    inf = torch.full_like(heights, float("inf"))
    xs, order = torch.sort(torch.where(valid, heights, inf), dim=1, stable=True)
    lengths = valid.sum(dim=1)
    pos = torch.arange(count, device=device).expand(batch, count)
    real = pos < lengths[:, None]
    upper = _first_outside(xs, lengths, torch.searchsorted(xs, xs + eps, right=True), eps, step=1)
    lower = _first_outside(xs, lengths, torch.searchsorted(xs, xs - eps, right=False), eps, step=-1)
    core = real & (upper - lower - 1 >= min_samples)

    # clusters: chains of consecutive core points (in sorted order) with gaps <= eps
    none = torch.full_like(pos, -1)
    prev_core = torch.cummax(torch.where(core, pos, none), dim=1).values  # last core at or before i
    prev_strict = torch.cat([none[:, :1], prev_core[:, :-1]], dim=1)
    gap = xs - torch.gather(xs, 1, prev_strict.clamp(min=0))
    starts = core & ((prev_strict < 0) | ~(gap <= eps))
    cluster = torch.cumsum(starts.long(), dim=1) - 1  # cluster id at core positions, 0..K-1 in height order

    # border points: the nearest core below and above, when within eps
    big = torch.full_like(pos, count)
    next_core = torch.flip(torch.cummin(torch.flip(torch.where(core, pos, big), [1]), dim=1).values, [1])
    below_ok = (prev_core >= 0) & ((xs - torch.gather(xs, 1, prev_core.clamp(min=0))).abs() <= eps)
    above_ok = (next_core < count) & ((torch.gather(xs, 1, next_core.clamp(max=count - 1)) - xs).abs() <= eps)
    below = torch.gather(cluster, 1, prev_core.clamp(min=0)).clamp(min=0)  # clamped where unused
    above = torch.gather(cluster, 1, next_core.clamp(max=count - 1)).clamp(min=0)
    # a contested point joins the cluster that scikit-learn expands first: the one whose first core in row
    # order comes first (only possible for min_samples > 3 in 1-D)
    first = torch.full((batch, count + 1), count, dtype=torch.long, device=device)
    first = first.scatter_reduce(1, torch.where(core, cluster, big), torch.where(core, order, big), "amin")
    prefer_above = above_ok & (~below_ok | (torch.gather(first, 1, above) < torch.gather(first, 1, below)))
    border = torch.where(prefer_above, above, below)
    label = torch.where(core, cluster, torch.where(~core & (below_ok | above_ok), border, none))

    # group medians: noise is group 0, cluster k is group k + 1, padding is group count + 1
    group = torch.where(real, label + 1, big + 1)
    group, regroup = torch.sort(group, dim=1, stable=True)  # stable: each group's heights stay ascending
    xs = torch.gather(xs, 1, regroup)
    sizes = torch.zeros(batch, count + 2, dtype=torch.long, device=device).scatter_add_(
        1, group, torch.ones_like(group)
    )[:, : count + 1]
    offsets = torch.cumsum(sizes, dim=1) - sizes
    low = (offsets + (sizes - 1).clamp(min=0) // 2).clamp(max=count - 1)
    high = (offsets + sizes // 2).clamp(max=count - 1)
    median = (torch.gather(xs, 1, low) + torch.gather(xs, 1, high)) / 2
    median = torch.where(sizes > 0, median, torch.full_like(median, float("inf")))
    lowest = median.amin(dim=1)
    return torch.where(lengths > 0, lowest, torch.full_like(lowest, float("nan")))


def estimate_floor_height(
    joints: Tensor,
    mask: Tensor,
    *,
    toe_joints: Sequence[int] = TOE_JOINTS,
    static_step: float = STATIC_TOE_STEP,
    quantile: float | None = None,
    eps: float = DBSCAN_EPS,
    min_samples: int = DBSCAN_MIN_SAMPLES,
    validate_args: bool = True,
) -> Tensor:
    """Per-sequence floor height from the heights of static toes, as the released evaluation code estimates it.

    A toe sample at frame t is *static* when the toe moves (3-D) less than ``static_step`` metres to frame
    t + 1 (the last valid frame reuses the step into it). The static heights of both toes (left toe's frames,
    then the right toe's) are clustered with a 1-D DBSCAN (``eps`` 5 mm, ``min_samples`` 3) and the floor is the
    smallest median over the DBSCAN label groups, the noise group included
    (:func:`dbscan_lowest_cluster_median`; lijiaman/chois_release ``evaluation_metrics.py``,
    ``determine_floor_height_and_contacts``). A sequence without any static sample gets floor 0, as there; a
    single-frame sequence (where the released code fails) gets 0 too.

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        quantile: ``None`` (default) for the DBSCAN estimate above; a value in [0, 1] takes that quantile of
            the static heights instead (linear interpolation; not the released code's estimate).
        eps, min_samples: the DBSCAN parameters.
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).

    Returns:
        ``[B]`` floor heights, metres.
    """
    lengths = _checked_joints(joints, mask, validate_args)
    if quantile is not None and not 0.0 <= quantile <= 1.0:
        raise ValueError(f"quantile: expected None or a value in [0, 1], got {quantile}")
    toes = zero_padding(joints[:, :, list(toe_joints)], mask)  # [B, T, 2, 3]
    frames = joints.shape[1]
    if frames < 2:
        return torch.zeros(joints.shape[0], dtype=joints.dtype, device=joints.device)
    step = torch.linalg.vector_norm(toes[:, 1:] - toes[:, :-1], dim=-1)  # [B, T-1, 2]
    # the step out of frame t, and for the last valid frame the step into it
    t = torch.arange(frames, device=joints.device)
    src = torch.minimum(t[None, :], (lengths - 2).clamp(min=0)[:, None]).clamp(max=frames - 2)
    step_full = torch.gather(step, 1, src[:, :, None].expand(-1, -1, step.shape[-1]))  # [B, T, 2]
    static = (step_full < static_step) & mask[:, :, None] & (lengths >= 2)[:, None, None]
    # toe-major order (all left-toe frames, then the right toe's), the order the released code clusters in
    heights = toes[..., 2].transpose(1, 2).reshape(joints.shape[0], -1)
    static = static.transpose(1, 2).reshape(joints.shape[0], -1)
    if quantile is None:
        floor = dbscan_lowest_cluster_median(heights, static, eps=eps, min_samples=min_samples)
    else:
        masked = torch.where(static, heights, torch.full_like(heights, float("nan")))
        floor = torch.nanquantile(masked, quantile, dim=1)
    return torch.nan_to_num(floor, nan=0.0)


def foot_sliding(
    joints: Tensor,
    mask: Tensor,
    floor_height: Tensor | float,
    *,
    foot_joints: Sequence[int] = SLIDING_JOINTS,
    height_thresholds: Sequence[float] = SLIDING_HEIGHTS,
    validate_args: bool = True,
) -> Tensor:
    """FS: height-weighted horizontal sliding of the feet, averaged over the four foot joints.

    Per joint with threshold H, over the consecutive valid frame pairs (t, t+1) where the height above the
    floor h_t < H: sum |xy_{t+1} - xy_t| * (2 - 2^(h_t / H)), divided by the number of valid frames T.

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).
        floor_height: a float or ``[B]`` metres.

    Returns:
        ``[B]`` metres per frame (x100 for the paper's cm).
    """
    lengths = _checked_joints(joints, mask, validate_args)
    if len(foot_joints) != len(height_thresholds) or len(foot_joints) == 0:
        raise ValueError("foot_joints and height_thresholds must be non-empty and of equal length")
    floor = _floor_tensor(floor_height, joints)
    feet = zero_padding(joints[:, :, list(foot_joints)], mask)  # [B, T, F, 3]
    thresholds = torch.as_tensor(list(height_thresholds), dtype=joints.dtype, device=joints.device)
    height = feet[:, :-1, :, 2] - floor[:, None, None]  # h_t, [B, T-1, F]
    step = torch.linalg.vector_norm(feet[:, 1:, :, :2] - feet[:, :-1, :, :2], dim=-1)
    pair_valid = mask[:, 1:, None]  # both frames valid for a prefix mask
    sliding = (step * (2.0 - torch.pow(2.0, height / thresholds))).abs()
    sliding = torch.where(pair_valid & (height < thresholds), sliding, torch.zeros_like(sliding))
    per_joint = sliding.sum(dim=1) / lengths[:, None].to(joints.dtype)  # [B, F]
    return per_joint.mean(dim=1)


def foot_height(
    joints: Tensor,
    mask: Tensor,
    floor_height: Tensor | float,
    *,
    foot_joints: Sequence[int] = TOE_JOINTS,
    validate_args: bool = True,
) -> Tensor:
    """Hfeet (paper Appendix B.3): mean height of the toe joints above the ground plane over valid frames.

    The paper measures foot height "relative to the ground plane", so pass the ground's z (0 in the
    FullBodyManipulation world, z up), not a floor estimated from the motion itself: a body floating 10 cm
    above the ground must score 10 cm higher than the same body standing. Negative below the plane.

    Args:
        joints: ``[B, T, J, 3]`` metres, z up.
        mask: ``[B, T]`` bool prefix mask.
        floor_height: the ground plane's z, a float or ``[B]`` metres.
        foot_joints: the feet (default the toes 10 / 11, the joints the released code's floor estimate uses).
        validate_args: check shapes, dtypes, the mask and finiteness (skip only for pre-validated inputs).

    Returns:
        ``[B]`` metres.
    """
    lengths = _checked_joints(joints, mask, validate_args)
    floor = _floor_tensor(floor_height, joints)
    z = zero_padding(joints[:, :, list(foot_joints), 2], mask) - floor[:, None, None]  # [B, T, F]
    z = torch.where(mask[:, :, None], z, torch.zeros_like(z))
    return z.sum(dim=(1, 2)) / (lengths.to(joints.dtype) * len(foot_joints))
