"""Suite-wide test settings: small thread pools (CI has 2 cores), headless plotting, no network; the DDP runner."""

import multiprocessing
import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


import pytest  # noqa: E402


@pytest.fixture
def run_ddp_workers(tmp_path):
    """``run(worker, nprocs=2, timeout_s=120)`` starts ``worker(rank, world_size, init_file, out_dir)`` in ``nprocs``
    processes (fork where available) with ``out_dir = tmp_path``, and fails the test instead of hanging."""
    import torch.multiprocessing as mp

    def run(worker, nprocs: int = 2, timeout_s: int = 120) -> None:
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = mp.start_processes(worker, args=(nprocs, str(tmp_path / "init"), str(tmp_path)), nprocs=nprocs,
                                     join=False, start_method=method)
        for _ in range(timeout_s):
            if context.join(timeout=1):
                return
        for process in context.processes:
            process.kill()
        pytest.fail(f"DDP workers did not finish within {timeout_s} s")

    return run
