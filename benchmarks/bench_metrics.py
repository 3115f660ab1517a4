"""Benchmark: the full HOIMetrics suite vs a per-frame reference loop, in the same run.

Data: synthetic but plausible sequences (``tests/metrics/_metrics_testing.py``): a subdivided box object with a
64^3 SDF grid, walking feet, hands hovering near the object (SMPL-X-sized point sets are not needed for the
comparison; ``--points-per-hand`` sets them), padded batches. The vectorised suite runs on every sequence in
batches; the per-frame loop (numpy, one frame at a time, posed object vertices, scipy grid interpolation) runs
on a subset and is extrapolated linearly in the number of sequences (its cost is per sequence). Both produce
the same numbers on that subset (checked here).

    .venv/bin/python benchmarks/bench_metrics.py            # 1000 sequences x 120 frames
    .venv/bin/python benchmarks/bench_metrics.py --sequences 200 --loop-sequences 5   # quicker
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "metrics"))

from _common import machine, markdown_table, peak_rss_mb, timeit, write_results  # noqa: E402
from _metrics_testing import box_library, random_motion_pair, reference_metrics, select  # noqa: E402

from mamihoi.metrics import COLUMNS, HOIMetrics  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--points-per-hand", type=int, default=8, help="8 = the proxy point count")
    parser.add_argument("--batch-size", type=int, default=100, help="sequences per update() call")
    parser.add_argument("--loop-sequences", type=int, default=10, help="subset run by the per-frame loop")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: both implementations on one core, robust on shared machines)")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    start = time.perf_counter()
    library = box_library(subdivisions=3, grid_dim=64, names=("box",))
    num_vertices = len(library.meshes[0].vertices)
    generator = torch.Generator().manual_seed(0)
    lengths = torch.randint(args.frames // 2, args.frames + 1, (args.sequences,), generator=generator)
    lengths[: args.sequences // 2] = args.frames  # half full windows, half padded
    prediction, target = random_motion_pair(
        library, lengths.tolist(), args.frames, seed=0, points_per_hand=args.points_per_hand, dtype=torch.float32
    )
    print(f"data: {args.sequences} x {args.frames} frames, {num_vertices} object vertices, "
          f"{2 * args.points_per_hand} hand points/frame, built in {time.perf_counter() - start:.1f} s")

    batches = [list(range(i, min(i + args.batch_size, args.sequences)))
               for i in range(0, args.sequences, args.batch_size)]
    split = [(select(prediction, rows), select(target, rows)) for rows in batches]

    def vectorised() -> dict[str, float]:
        metric = HOIMetrics(library)
        for pred, tgt in split:
            metric.update(pred, tgt)
        return {k: float(v) for k, v in metric.compute().items()}

    fast = timeit(vectorised, repeats=args.repeats, warmup=1)

    subset = list(range(args.loop_sequences))
    sub_pred, sub_target = select(prediction, subset), select(target, subset)
    loop_start = time.perf_counter()
    loop_values = reference_metrics(sub_pred, sub_target, library)
    loop_s = time.perf_counter() - loop_start
    loop_total_s = loop_s * args.sequences / args.loop_sequences

    check = HOIMetrics(library)
    check.update(sub_pred, sub_target)
    fast_subset = {k: float(v) for k, v in check.compute().items()}
    max_rel = max(abs(fast_subset[k] - loop_values[k]) / max(abs(loop_values[k]), 1e-6) for k in COLUMNS)

    speedup = loop_total_s / fast["median_s"]
    rows = [
        {"implementation": "HOIMetrics (vectorised)", "sequences": args.sequences, "seconds": fast["median_s"],
         "ms/sequence": 1e3 * fast["median_s"] / args.sequences, "speed-up": speedup},
        {"implementation": f"per-frame loop ({args.loop_sequences} seq, extrapolated)", "sequences": args.sequences,
         "seconds": loop_total_s, "ms/sequence": 1e3 * loop_s / args.loop_sequences, "speed-up": 1.0},
    ]
    print(markdown_table(rows, ["implementation", "sequences", "seconds", "ms/sequence", "speed-up"]))
    print(f"\nvectorised: median of {args.repeats} runs (min {fast['min_s']:.3f} s, max {fast['max_s']:.3f} s); "
          f"per-frame loop measured on {args.loop_sequences} sequences ({loop_s:.2f} s) and scaled by "
          f"{args.sequences / args.loop_sequences:.0f}; largest relative difference of the two on that subset: "
          f"{max_rel:.2e}; peak RSS {peak_rss_mb():.0f} MiB")
    values = vectorised()
    print(markdown_table([values], list(COLUMNS)))
    path = write_results(
        "metrics",
        {
            "command": " ".join(["benchmarks/bench_metrics.py", *sys.argv[1:]]),
            "config": vars(args) | {"object_vertices": num_vertices, "sdf_grid": 64},
            "vectorised": fast,
            "loop": {"subset_sequences": args.loop_sequences, "subset_s": loop_s, "extrapolated_s": loop_total_s},
            "speedup": speedup,
            "max_relative_difference_on_subset": max_rel,
            "values": values,
            "peak_rss_mb": peak_rss_mb(),
            "machine": machine(),
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
