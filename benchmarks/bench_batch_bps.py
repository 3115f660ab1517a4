"""Cost of serving a training batch with the random reference frame (BPS per batch) vs a fixed frame (cached BPS).

    .venv/bin/python benchmarks/bench_batch_bps.py [--sequences 64] [--batch-size 32] [--repeats 30] [--threads 1]

Data: ``--sequences`` synthetic sequences (``mamihoi.synthetic``, the real on-disk format) in a temporary
folder. Two ``HOIDataModule``s on it, ``bps_frame="random"`` (the paper settings: each training window's BPS is
computed when it is served, at the drawn frame) and ``bps_frame="first"`` (the BPS of every window comes from the
cache); both with vertex targets. Each repeat times one ``__getitems__`` of the same ``--batch-size`` random
windows on each module, alternating (interleaved), after a warm-up that builds the k-d trees. ``--threads`` sets
torch's intra-op threads (DataLoader workers run with 1). Prints a table; writes no results file.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import interleaved_timeit, markdown_table  # noqa: E402

from mamihoi.data.datamodule import HOIDataModule  # noqa: E402
from mamihoi.synthetic import generate_dataset  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(tempfile.mkdtemp(prefix="mamihoi_bench_batch_bps_"))
    try:
        generate_dataset(work / "data", num_sequences=args.sequences, seed=args.seed)
        datasets = {}
        for frame in ("random", "first"):
            module = HOIDataModule(work / "data", bps_frame=frame, bps_workers=1, cache_dir=work / f"cache_{frame}")
            module.setup("fit")
            datasets[frame] = module.datasets["train"]
        size = len(datasets["first"])
        rng = np.random.default_rng(args.seed)
        windows = rng.integers(0, size, args.batch_size).tolist()
        draws = rng.integers(0, 2 ** 40, args.batch_size).tolist()
        calls = {
            "random frame (BPS per batch)": lambda: datasets["random"].__getitems__(list(zip(windows, draws))),
            "first frame (cached BPS)": lambda: datasets["first"].__getitems__(windows),
        }
        stats = interleaved_timeit(calls, repeats=args.repeats, warmup=2)
        rows = [{"batch": name, "median_ms": 1e3 * s["median_s"], "min_ms": 1e3 * s["min_s"],
                 "max_ms": 1e3 * s["max_s"]} for name, s in stats.items()]
        print(f"{size} training windows, batch {args.batch_size}, {args.threads} torch thread(s), "
              f"{args.repeats} interleaved repeats\n")
        print(markdown_table(rows, ["batch", "median_ms", "min_ms", "max_ms"]))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
