"""Benchmark: the full HOIMetrics suite vs a per-frame reference loop, in the same run.

Data: synthetic but plausible sequences (``mamihoi.metrics._testing``): a subdivided box object with a
64^3 SDF grid, walking feet, hands hovering near the object (SMPL-X-sized point sets are not needed for the
comparison; ``--points-per-hand`` sets them), padded batches. The vectorised suite runs on every sequence in
batches; the per-frame loop (numpy, one frame at a time, posed object vertices, scipy grid interpolation) runs
on a subset spread over the set and is extrapolated linearly in frames (its cost is per frame). Both produce
the same numbers on that subset (checked here). ``--repeats`` interleaved rounds (random order per round, after a
warm-up); CPU time of this single-threaded process is the primary measure, wall time is reported too; the speed-up
is the median over rounds of (extrapolated loop / vectorised) of the same round. Goal: >= 20x.

    .venv/bin/python benchmarks/bench_metrics.py            # 1000 sequences x 120 frames
    .venv/bin/python benchmarks/bench_metrics.py --sequences 200 --loop-sequences 5   # quicker
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


from _common import compare, goal, interleaved, peak_rss_mb
from _results import Record

from mamihoi.metrics import COLUMNS, HOIMetrics
from mamihoi.metrics._testing import box_library, random_motion_pair, reference_metrics, select

SPEEDUP_GOAL = 20.0  # the vectorised suite against the per-frame loop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--points-per-hand", type=int, default=8, help="8 = the proxy point count")
    parser.add_argument("--batch-size", type=int, default=100, help="sequences per update() call")
    parser.add_argument("--loop-sequences", type=int, default=10, help="subset run by the per-frame loop")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: both implementations on one core, robust on shared machines)")
    args = parser.parse_args()
    record = Record("metrics")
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

    wall: dict[str, list[float]] = {"fast": [], "loop": []}
    outputs: dict[str, dict[str, float]] = {}

    def timed(name: str, fn) -> float:
        cpu, start = time.process_time(), time.perf_counter()
        outputs[name] = fn()
        wall[name].append(time.perf_counter() - start)
        return time.process_time() - cpu

    cpu = interleaved({"fast": lambda: timed("fast", vectorised), "loop": lambda: timed("loop", loop)},
                      repeats=args.repeats, warmup=1, measure=lambda cpu_s, _: cpu_s)
    wall = {name: values[-args.repeats:] for name, values in wall.items()}  # without the warm-up's
    scale = float(lengths.sum()) / float(lengths[subset].sum())  # the loop's cost is linear in frames
    stats = {"CPU": compare(cpu, baseline="fast"), "wall": compare(wall, baseline="fast")}
    speedup = {kind: {k: ([scale * x for x in v] if isinstance(v, list) else scale * v if k == "median" else v)
                      for k, v in stats[kind]["loop"]["ratio"].items()} for kind in stats}

    check = HOIMetrics(library)
    check.update(sub_pred, sub_target)
    fast_subset = {k: float(v) for k, v in check.compute().items()}
    loop_values, values = outputs["loop"], outputs["fast"]
    max_rel = max(abs(fast_subset[k] - loop_values[k]) / max(abs(loop_values[k]), 1e-6) for k in COLUMNS)

    rows = []
    for name, label, factor in (("fast", "HOIMetrics (vectorised)", 1.0),
                                ("loop", f"per-frame loop ({args.loop_sequences} seq, x{scale:.1f})", scale)):
        row = {"implementation": label, "sequences": args.sequences}
        for kind in ("CPU", "wall"):
            entry = stats[kind][name]
            row.update({f"{kind}_s": factor * entry["median"], f"{kind}_IQR_s": [factor * v for v in entry["IQR"]],
                        f"{kind}_range_s": [factor * v for v in entry["range"]]})
        row["rounds"] = stats["CPU"][name]["n"]
        if name == "loop":
            row.update(speedup_CPU=speedup["CPU"]["median"], speedup_CPU_IQR=speedup["CPU"]["IQR"],
                       speedup_wall=speedup["wall"]["median"])
        rows.append(row)
    record.table(f"HOIMetrics vs the per-frame loop ({args.sequences} x {args.frames} frames, {args.threads} "
                 f"thread(s), {args.repeats} interleaved rounds; the loop extrapolated from {args.loop_sequences} "
                 "sequences by frames)", rows,
                 ["implementation", "sequences", "CPU_s", "CPU_IQR_s", "CPU_range_s", "wall_s", "wall_IQR_s",
                  "wall_range_s", "rounds", "speedup_CPU", "speedup_CPU_IQR", "speedup_wall"])
    record.table("Metric values (vectorised, every sequence)", [values], list(COLUMNS))
    record.note(f"data: {num_vertices} object vertices, {2 * args.points_per_hand} hand points/frame; the loop ran on "
                f"{args.loop_sequences} sequences spread over the set, scaled by their share of the frames "
                f"(x{scale:.2f}); largest relative difference of the two on that subset: {max_rel:.2e}; peak RSS "
                f"{peak_rss_mb():.0f} MiB.")
    record.goals = {f"speedup_{kind}": goal(speedup[kind]["median"], ">=", SPEEDUP_GOAL) for kind in ("CPU", "wall")}
    record.measurements = {"config": vars(args) | {"object_vertices": num_vertices, "sdf_grid": 64},
                           "loop_scale": scale, "CPU_s": stats["CPU"], "wall_s": stats["wall"],
                           "max_relative_difference_on_subset": max_rel, "values": values}
    record.write()


if __name__ == "__main__":
    main()
