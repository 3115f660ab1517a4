"""Cost of serving a training batch with the random reference frame (BPS per batch) vs a fixed frame (cached BPS).

    .venv/bin/python benchmarks/bench_batch_bps.py [--sequences 64] [--batch-size 32] [--repeats 30] [--threads 1]

Data: ``--sequences`` synthetic sequences (``mamihoi.synthetic``, the real on-disk format) in a temporary
folder. Two ``HOIDataModule``s on it, ``bps_frame="random"`` (the paper settings: each training window's BPS is
computed when it is served, at the drawn frame) and ``bps_frame="first"`` (the BPS of every window comes from the
cache); both with vertex targets. Each repeat times one ``__getitems__`` of the same ``--batch-size`` random
windows on each module, interleaved (random order per round), after a warm-up that builds the k-d trees; the
ratio is the median of the per-round ratios to the cached batch. ``--threads`` sets torch's intra-op threads
(DataLoader workers run with 1). Writes a run record (``_results.Record``).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch


from _common import compare, interleaved, timing_columns
from _results import Record

from mamihoi.data.datamodule import HOIDataModule
from mamihoi.synthetic import generate_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    record = Record("batch_bps")
    torch.set_num_threads(args.threads)
    work = Path(tempfile.mkdtemp(prefix="mamihoi_bench_batch_bps_"))
    try:
        generate_dataset(work / "data", num_sequences=args.sequences, seed=args.seed)
        datasets = {}
        for frame in ("random", "first"):
            module = HOIDataModule(work / "data", bps={"frame": frame, "workers": 1}, cache_dir=work / f"cache_{frame}")
            module.setup("fit")
            datasets[frame] = module.datasets["train"]
        size = len(datasets["first"])
        rng = np.random.default_rng(args.seed)
        windows = rng.integers(0, size, args.batch_size).tolist()
        draws = rng.integers(0, 2 ** 40, args.batch_size).tolist()
        random_label, cached_label = "random frame (BPS per batch)", "first frame (cached BPS)"
        calls = {
            random_label: lambda: datasets["random"].__getitems__(list(zip(windows, draws))),
            cached_label: lambda: datasets["first"].__getitems__(windows),
        }
        stats = compare(interleaved(calls, repeats=args.repeats, warmup=2, seed=args.seed), baseline=cached_label)
        rows = [{"batch": name, **timing_columns(s)} for name, s in stats.items()]
        record.table(f"One training batch: {size} training windows, batch {args.batch_size}, {args.threads} torch "
                     f"thread(s), {args.repeats} interleaved rounds", rows,
                     ["batch", "median_ms", "IQR_ms", "range_ms", "rounds", "ratio", "ratio_IQR"])
        record.measurements = {"config": vars(args), "train_windows": size, "stats": stats}
        record.write()
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
