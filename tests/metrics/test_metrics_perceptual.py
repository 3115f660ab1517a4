"""The perceptual metric classes: equal to their functions, independent of batch splits, DDP-correct (gloo).

Standalone (they can move onto the shared metric harness, ``tests/metrics/harness.py``, once it lands).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from mamihoi.metrics.functional.perceptual import diversity, frechet_distance, r_precision, r_precision_pools
from mamihoi.metrics.perceptual import (
    Diversity, FrechetDistance, MultiModality, RPrecision, TextMotionMetrics,
)

N, D = 80, 6
SPLITS = ([0, 30], [30, 37], [37, 80])  # uneven batches
RANK_ROWS = ((0, 45), (45, 80))


def _features(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(text, prediction, target) ``[N, D]``: the motions are noisy copies of the text, so R-precision is between
    chance and 1, and the prediction is shifted, so FID > 0."""
    g = torch.Generator().manual_seed(seed)
    text = torch.randn(N, D, generator=g, dtype=torch.float64)
    target = text + 0.8 * torch.randn(N, D, generator=g, dtype=torch.float64)
    prediction = text + 1.5 * torch.randn(N, D, generator=g, dtype=torch.float64) + 0.3
    return text, prediction, target


def _metrics(rows: list[tuple[int, int]], seed: int = 3) -> dict[str, torch.Tensor]:
    text, prediction, target = _features()
    metric = TextMotionMetrics(diversity_times=40, seed=seed, prefix="test/")
    for lo, hi in rows:
        metric.update(text[lo:hi], prediction[lo:hi], target[lo:hi])
    return metric.compute()


def test_members_equal_their_functions_with_the_seeded_draws() -> None:
    text, prediction, target = _features()
    fid = FrechetDistance()
    fid.update(prediction, target)
    torch.testing.assert_close(fid.compute(), frechet_distance(prediction, target))
    rp = RPrecision(seed=5)
    rp.update(text, prediction)
    pools = r_precision_pools(N, 32, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(rp.compute(), r_precision(text, prediction, pools, 3))
    div = Diversity(times=40, seed=5)
    div.update(prediction)
    torch.testing.assert_close(div.compute(), diversity(prediction, 40, generator=torch.Generator().manual_seed(5)))
    assert (FrechetDistance.higher_is_better, RPrecision.higher_is_better) == (False, True)


def test_batch_splits_give_the_same_values_and_compute_is_deterministic() -> None:
    whole = _metrics([(0, N)])
    split = _metrics([tuple(s) for s in SPLITS])
    assert set(whole) == {f"test/{k}" for k in ("R_prec_top1", "R_prec_top2", "R_prec_top3", "GT_R_prec_top1",
                                                "GT_R_prec_top2", "GT_R_prec_top3", "FID", "MM_Dist",
                                                "Diversity", "GT_Diversity")}
    for key, value in whole.items():
        torch.testing.assert_close(split[key], value, msg=key)
    assert whole["test/FID"] > 0.1
    assert 0 < whole["test/R_prec_top1"] <= whole["test/R_prec_top3"] < 1
    assert whole["test/GT_R_prec_top3"] > whole["test/R_prec_top3"]  # the target is closer to its text
    other_seed = _metrics([(0, N)], seed=4)
    assert other_seed["test/R_prec_top3"] != whole["test/R_prec_top3"] or \
        other_seed["test/Diversity"] != whole["test/Diversity"]


def test_multimodality_groups_by_text_id() -> None:
    g = torch.Generator().manual_seed(1)
    grouped = torch.randn(3, 7, D, generator=g, dtype=torch.float64)  # 3 texts x 7 motions
    ids = torch.arange(3).repeat_interleave(7)
    perm = torch.randperm(21, generator=g)
    metric = MultiModality(times=4, seed=2)
    metric.update(grouped.reshape(21, D)[perm], ids[perm])
    # inside each text the order of arrival is kept: rebuild [C, R, D] in that order
    order = torch.sort(ids[perm], stable=True).indices
    rebuilt = grouped.reshape(21, D)[perm][order].reshape(3, 7, D)
    from mamihoi.metrics.functional.perceptual import multimodality

    expected = multimodality(rebuilt, 4, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(metric.compute(), expected)
    with pytest.raises(ValueError, match="no text has more than"):
        bad = MultiModality(times=7)
        bad.update(grouped.reshape(21, D), ids)
        bad.compute()


def test_bad_update_names_the_argument() -> None:
    with pytest.raises(ValueError, match=r"prediction must be a float \[B, D\] tensor"):
        FrechetDistance().update(torch.randn(4), torch.randn(4, 2))
    with pytest.raises(ValueError, match="shapes differ"):
        RPrecision().update(torch.randn(4, 2), torch.randn(5, 2))


def _worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        torch.save(_metrics([RANK_ROWS[rank]]), Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_available(), reason="torch.distributed is not available")
def test_two_process_ddp_equals_one_process_in_gathered_order(tmp_path: Path, run_ddp_workers) -> None:
    run_ddp_workers(_worker)
    single = _metrics(list(RANK_ROWS))  # rank 0's rows, then rank 1's: the order the gather concatenates
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        for key, value in single.items():
            torch.testing.assert_close(got[key], value, msg=key)
    alone = _metrics([RANK_ROWS[0]])
    assert not torch.allclose(alone["test/FID"], single["test/FID"])  # the gather really happened
