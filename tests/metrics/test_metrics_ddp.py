"""Two CPU processes (gloo) holding different sequences reduce to the same values as one process.

The processes are started by ``torch.multiprocessing`` with the ``fork`` method where the platform has it
(children inherit the imported modules, so the test takes seconds instead of re-importing torch twice), else
``spawn``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.distributed as dist
from mamihoi.metrics._testing import box_library, random_motion_pair, select

from mamihoi.metrics import HOIMetrics

LENGTHS = [40, 33, 12, 40, 27]
ROWS = ([0, 1, 2], [3, 4])  # uneven on purpose
AVERAGING = ("sequence", "frame")


def _values(rows: list[int]) -> dict[str, dict[str, torch.Tensor]]:
    """Both contact averagings of HOIMetrics on the sequences ``rows`` (synchronised when a group exists)."""
    library = box_library(names=("box_small", "box_large"))
    prediction, target = random_motion_pair(library, LENGTHS, 40, seed=11, points_per_hand=3)
    out = {}
    for averaging in AVERAGING:
        metric = HOIMetrics(library, contact_averaging=averaging)
        metric.update(select(prediction, rows), select(target, rows))
        out[averaging] = metric.compute()
    return out


def _worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        torch.save(_values(ROWS[rank]), Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_available(), reason="torch.distributed is not available")
def test_two_process_ddp_equals_one_process(tmp_path: Path, run_ddp_workers) -> None:
    run_ddp_workers(_worker)
    single = _values(ROWS[0] + ROWS[1])
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        for averaging in AVERAGING:
            for key, value in single[averaging].items():
                torch.testing.assert_close(got[averaging][key], value, rtol=1e-6, atol=1e-7, msg=key)
    # one rank alone gives different numbers: the reduction really happened
    alone = _values(ROWS[0])["sequence"]
    assert any(not torch.allclose(alone[k], single["sequence"][k]) for k in alone)
