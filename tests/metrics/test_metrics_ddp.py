"""Two CPU processes (gloo) holding different sequences reduce to the same values as one process."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from _metrics_testing import box_library, random_motion_pair, select

from mamihoi.metrics import HOIMetrics

LENGTHS = [40, 33, 12, 40, 27]
ROWS = ([0, 1, 2], [3, 4])  # uneven on purpose


def _metric_on(rows: list[int]) -> tuple[HOIMetrics, dict[str, torch.Tensor]]:
    library = box_library(names=("box_small", "box_large"))
    prediction, target = random_motion_pair(library, LENGTHS, 40, seed=11, points_per_hand=3)
    metric = HOIMetrics(library, contact_averaging="sequence")
    metric.update(select(prediction, rows), select(target, rows))
    return metric, metric.compute()


def _worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        metric, values = _metric_on(ROWS[rank])
        frame = HOIMetrics(metric["interaction"].objects, contact_averaging="frame")
        library = metric["interaction"].objects
        prediction, target = random_motion_pair(library, LENGTHS, 40, seed=11, points_per_hand=3)
        frame.update(select(prediction, ROWS[rank]), select(target, ROWS[rank]))
        torch.save({"sequence": values, "frame": frame.compute()}, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_available(), reason="torch.distributed is not available")
def test_two_process_ddp_equals_one_process(tmp_path: Path) -> None:
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    _, single = _metric_on(ROWS[0] + ROWS[1])
    library = box_library(names=("box_small", "box_large"))
    prediction, target = random_motion_pair(library, LENGTHS, 40, seed=11, points_per_hand=3)
    frame = HOIMetrics(library, contact_averaging="frame")
    frame.update(prediction, target)
    single_frame = frame.compute()
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        for key, value in single.items():
            torch.testing.assert_close(got["sequence"][key], value, rtol=1e-6, atol=1e-7, msg=key)
        for key, value in single_frame.items():
            torch.testing.assert_close(got["frame"][key], value, rtol=1e-6, atol=1e-7, msg=key)
    # one rank alone would give different numbers: the reduction really happened
    _, alone = _metric_on(ROWS[0])
    assert any(not torch.allclose(alone[k], single[k]) for k in single)
