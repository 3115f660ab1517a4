"""Benchmark: the full HOIMetrics suite vs a per-frame reference loop, in the same run.

Data: synthetic but plausible sequences (``mamihoi.metrics._testing``): a subdivided box object with a
64^3 SDF grid, walking feet, hands hovering near the object (SMPL-X-sized point sets are not needed for the
comparison; ``--points-per-hand`` sets them), padded batches. The vectorised suite runs on every sequence in
batches; the per-frame loop (numpy, one frame at a time, posed object vertices, scipy grid interpolation) runs
on a subset spread over the set and is extrapolated linearly in frames (its cost is per frame). Both produce
the same numbers on that subset (checked here).

    .venv/bin/python benchmarks/bench_metrics.py            # 1000 sequences x 120 frames
    .venv/bin/python benchmarks/bench_metrics.py --sequences 200 --loop-sequences 5   # quicker
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import markdown_table, peak_rss_mb, write_results  # noqa: E402

from mamihoi.metrics import COLUMNS, HOIMetrics  # noqa: E402
from mamihoi.metrics._testing import box_library, random_motion_pair, reference_metrics, select  # noqa: E402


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

    subset = torch.linspace(0, args.sequences - 1, args.loop_sequences).round().long().tolist()  # spread out
    sub_pred, sub_target = select(prediction, subset), select(target, subset)

    def loop() -> dict[str, float]:
        return reference_metrics(sub_pred, sub_target, library)

    # interleaved repeats; CPU time of this (single-threaded) process is the primary measure because it does not
    # depend on what else the machine runs; wall time is reported too
    vectorised()  # warm-up
    samples: dict[str, list[tuple[float, float]]] = {"fast": [], "loop": []}
    for _ in range(args.repeats):
        for name, fn in (("fast", vectorised), ("loop", loop)):
            cpu, wall = time.process_time(), time.perf_counter()
            result = fn()
            samples[name].append((time.process_time() - cpu, time.perf_counter() - wall))
            if name == "loop":
                loop_values = result
            else:
                values = result
    fast_cpu, fast_wall = (statistics.median(x[i] for x in samples["fast"]) for i in (0, 1))
    loop_cpu, loop_wall = (statistics.median(x[i] for x in samples["loop"]) for i in (0, 1))
    scale = float(lengths.sum()) / float(lengths[subset].sum())  # the loop's cost is linear in frames
    loop_total_cpu, loop_total_wall = loop_cpu * scale, loop_wall * scale

    check = HOIMetrics(library)
    check.update(sub_pred, sub_target)
    fast_subset = {k: float(v) for k, v in check.compute().items()}
    max_rel = max(abs(fast_subset[k] - loop_values[k]) / max(abs(loop_values[k]), 1e-6) for k in COLUMNS)

    speedup_cpu, speedup_wall = loop_total_cpu / fast_cpu, loop_total_wall / fast_wall
    rows = [
        {"implementation": "HOIMetrics (vectorised)", "sequences": args.sequences, "CPU s": fast_cpu,
         "wall s": fast_wall, "CPU ms/sequence": 1e3 * fast_cpu / args.sequences, "speed-up (CPU)": speedup_cpu,
         "speed-up (wall)": speedup_wall},
        {"implementation": f"per-frame loop ({args.loop_sequences} seq, x{scale:.0f})", "sequences": args.sequences,
         "CPU s": loop_total_cpu, "wall s": loop_total_wall, "CPU ms/sequence": 1e3 * loop_total_cpu / args.sequences,
         "speed-up (CPU)": 1.0, "speed-up (wall)": 1.0},
    ]
    columns = ["implementation", "sequences", "CPU s", "wall s", "CPU ms/sequence", "speed-up (CPU)", "speed-up (wall)"]
    print(markdown_table(rows, columns))
    print(f"\nmedians of {args.repeats} interleaved runs, {args.threads} thread(s); the per-frame loop ran on "
          f"{args.loop_sequences} sequences spread over the set, scaled by their share of the frames "
          f"(x{scale:.1f}); largest relative difference of the two on that subset: {max_rel:.2e}; "
          f"peak RSS {peak_rss_mb():.0f} MiB")
    print(markdown_table([values], list(COLUMNS)))
    path = write_results(
        "metrics",
        {
            "command": " ".join(["benchmarks/bench_metrics.py", *sys.argv[1:]]),
            "config": vars(args) | {"object_vertices": num_vertices, "sdf_grid": 64},
            "vectorised": {"cpu_s": fast_cpu, "wall_s": fast_wall, "samples": samples["fast"]},
            "loop": {"subset_sequences": args.loop_sequences, "cpu_s": loop_cpu, "wall_s": loop_wall,
                     "extrapolated_cpu_s": loop_total_cpu, "extrapolated_wall_s": loop_total_wall,
                     "samples": samples["loop"]},
            "speedup_cpu": speedup_cpu,
            "speedup_wall": speedup_wall,
            "max_relative_difference_on_subset": max_rel,
            "values": values,
            "peak_rss_mb": peak_rss_mb(),
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
