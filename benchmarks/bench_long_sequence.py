"""Long sequences (paper Table 4) on the demo's synthetic test split: quality over whole paths, seams and cost.

    make demo     # trains the checkpoint measured here (outputs/demo/run/checkpoints/last.ckpt)
    .venv/bin/python benchmarks/bench_long_sequence.py --ckpt_path outputs/demo/run/checkpoints/last.ckpt
        [--data_root DIR] [--overlap 10] [--max_sequences 16] [--cost_frames 600] [--repeats 3] [--seam impose]
    .venv/bin/python benchmarks/bench_long_sequence.py --train_steps 200   # no checkpoint: a short demo run first

Each test sequence (4-12 s) is generated whole by ``sample_long_sequence`` from its frame-0 state and its object
path (the training waypoint pattern on the window grid, ``default_waypoint_mask``), with the checkpoint's test
sampler and seeds. Quality, world frame, against the captured sequence: Te (object COM at the last frame, cm), Txy
(COM x, y at the path's waypoints, cm), C% and FS (``HOIMetrics`` with the module's protocol). Seams: for every
sequence of two windows or more, the largest joint speed across a seam over the 99th percentile of the other joint
speeds (``seam_speed_ratio``; goal below 1.5), the same statistic of the captured motion at the same frames, and
at the first window's frame pair (0, 1), where a single window passes from its given frame 0 to generated frames
(what the model does at a given -> generated boundary without any stitching), and over the whole overlap region
(every pair from the frame before a window's first known frame to its seam). ``--seam crossfade`` (default) or
``impose``: the two seam treatments of ``sample_long_sequence`` (its ``crossfade`` argument).
Cost: a ``--cost_frames`` path (the longest test sequence's path stretched in time) timed against the sum of
sampling its windows one by one with exactly the batches the long run built, interleaved (long, windows, long,
...), medians of ``--repeats``; goal: ratio below 1.1. ``main(argv)`` returns the measurements as a dict.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
from pathlib import Path

import torch

from _common import compare, goal, interleaved
from _results import Record

REPO = Path(__file__).resolve().parents[1]


def load(checkpoint: Path, data_root: Path | None, scratch: Path):
    """The module (EMA weights) and its datamodule, on a copy of the data (caches are rebuilt in the copy only)."""
    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.data.options import upgrade_settings
    from mamihoi.lightning import HOIDiffusionModule

    module = HOIDiffusionModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    settings = upgrade_settings(saved.get("datamodule_hyper_parameters") or {})  # flat (earlier) or grouped
    if "root" not in settings and data_root is None:
        raise SystemExit(f"{checkpoint} holds no datamodule settings: pass --data_root")
    root = Path(data_root or settings["root"])
    root = root if root.is_absolute() else REPO / root
    if not root.is_dir():
        raise SystemExit(f"no dataset at {root}: pass --data_root")
    copy = scratch / "data"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns(".mamihoi_cache"))
    settings.update(root=str(copy), cache_dir=None)
    data = HOIDataModule(**settings)
    data.setup("test")
    data.representation.set_stats(module.normalisation)
    return module, data


def stretched(inputs, frames: int, window: int, overlap: int, waypoint_frames):
    """The same start and object, the path resampled (linearly) to ``frames`` frames."""
    from dataclasses import replace

    from mamihoi.diffusion.long_sequence import default_waypoint_mask

    path = inputs.waypoints.transpose(1, 2)  # [B, 3, N]
    path = torch.nn.functional.interpolate(path, size=frames, mode="linear", align_corners=True).transpose(1, 2)
    mask = default_waypoint_mask(frames, window, overlap, waypoint_frames)[None].expand(len(path), frames, 3)
    return replace(inputs, waypoints=path.contiguous(), waypoint_mask=mask.clone())


def quality(module, data, *, overlap: int, max_sequences: int, crossfade: bool = True) -> dict:
    from mamihoi.diffusion.long_sequence import (
        inputs_from_dataset, module_window_sampler, sample_long_sequence, seam_speed_ratio,
    )

    dataset = data.datasets["test"]
    geometry = dataset.geometry
    window = dataset.config.window
    sampler = module_window_sampler(module, module.test_sampler, stage="test", impose_last_step=not crossfade)
    metrics = module.make_metrics()
    txy, seams, seams_truth, starts, frames, windows, regions = [], [], [], [], [], [], []
    for row in range(min(len(dataset), max_sequences)):
        inputs, truth = inputs_from_dataset(dataset, [row], overlap=overlap)
        with torch.no_grad():
            out = sample_long_sequence(sampler, inputs, geometry, window=window, overlap=overlap,
                                       representation=module.representation, crossfade=crossfade)
        metrics.update(out.motion, truth, objects=data.object_library)
        given = inputs.waypoint_mask[0, 1:-1, 0]
        error = (out.motion.object_com[0, 1:-1, :2] - truth.object_com[0, 1:-1, :2]).norm(dim=-1)
        txy.append(100 * float(error[given].mean()))
        frames.append(truth.num_frames), windows.append(len(out.starts))
        starts.append(float(seam_speed_ratio(out.motion.joints, [0]).ratio[0]))  # a window's own start, no seam
        if out.seams:
            seams.append(float(seam_speed_ratio(out.motion.joints, out.seams).ratio[0]))
            seams_truth.append(float(seam_speed_ratio(truth.joints, out.seams).ratio[0]))
            region = sorted({f for s, n in zip(out.starts[1:], out.known[1:]) for f in range(s - 1, s + n)})
            regions.append(float(seam_speed_ratio(out.motion.joints, region).ratio[0]))
    values = {k: float(v) for k, v in metrics.compute().items()}
    return {
        "sequences": len(frames), "frames": frames, "windows": windows,
        "Te_cm": values["Te_cm"], "Txy_cm": statistics.mean(txy), "Cpct": values["Cpct"], "FS_cm": values["FS_cm"],
        "Ts_cm": values["Ts_cm"], "seam_ratio_max": max(seams, default=float("nan")),
        "seam_ratio_median": statistics.median(seams) if seams else float("nan"),
        "seam_ratio_truth_max": max(seams_truth, default=float("nan")), "seam_ratios": seams,
        "start_ratio_max": max(starts), "start_ratio_median": statistics.median(starts),
        "region_ratio_max": max(regions, default=float("nan")),
        "region_ratio_median": statistics.median(regions) if regions else float("nan"),
        "metric_protocol": module.options["evaluation"].metric_protocol,
    }
    print(f"[bench_long_sequence] quality: {len(frames)} sequences done", flush=True)


def cost(module, data, *, overlap: int, frames: int, repeats: int, crossfade: bool = True) -> dict:
    from mamihoi.diffusion.long_sequence import inputs_from_dataset, module_window_sampler, sample_long_sequence

    dataset = data.datasets["test"]
    geometry = dataset.geometry
    config = dataset.config
    longest = int(  # test windows start at frame 0: the window of the longest sequence
        torch.argmax(dataset.split.frames.seq_length[dataset.split.windows.seq_index]))
    inputs, _ = inputs_from_dataset(dataset, [longest], overlap=overlap)
    inputs = stretched(inputs, frames, config.window, overlap, config.waypoint_frames)
    sampler = module_window_sampler(module, module.test_sampler, stage="test", impose_last_step=not crossfade)
    recorded: list[tuple] = []

    def recording(batch, known, known_mask, index):
        recorded.append((batch, known, known_mask, index))
        return sampler(batch, known, known_mask, index)

    with torch.no_grad():
        sample_long_sequence(recording, inputs, geometry, window=config.window, overlap=overlap,
                             representation=module.representation, crossfade=crossfade)

        def long_run():
            sample_long_sequence(sampler, inputs, geometry, window=config.window, overlap=overlap,
                                 representation=module.representation, crossfade=crossfade)

        def windows_run():
            for args in recorded:
                sampler(*args)

        times = compare(interleaved({"long": long_run, "windows": windows_run}, repeats=repeats, warmup=0),
                        baseline="windows")
    return {"frames": frames, "windows": len(recorded), "long_s": times["long"]["median"],
            "windows_s": times["windows"]["median"], "ratio": times["long"]["ratio"]["median"],
            "ratio_IQR": times["long"]["ratio"]["IQR"], "repeats": repeats,
            "sampler": f"{module.test_sampler.options.sampler} ({module.test_sampler.options.steps} steps)"}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt_path", type=Path, default=None, help="demo-trained checkpoint (default: train one)")
    parser.add_argument("--data_root", type=Path, default=None, help="dataset (default: the checkpoint's)")
    parser.add_argument("--train_steps", type=int, default=200, help="steps of the demo run without --ckpt_path")
    parser.add_argument("--overlap", type=int, default=10)
    parser.add_argument("--max_sequences", type=int, default=16)
    parser.add_argument("--cost_frames", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seam", choices=("crossfade", "impose"), default="crossfade",
                        help="seam treatment (sample_long_sequence's crossfade argument)")
    args = parser.parse_args(argv)
    record = Record("long_sequence", argv)  # created first: it notes the start time and load
    torch.set_grad_enabled(False)
    with tempfile.TemporaryDirectory(prefix="bench_long_") as scratch:
        ckpt = args.ckpt_path
        if ckpt is None:
            from mamihoi.lightning.demo import find_demo_config, run_demo

            run_demo(Path(scratch) / "demo", config=find_demo_config(), steps=args.train_steps, previews=0)
            ckpt = Path(scratch) / "demo" / "run" / "checkpoints" / "last.ckpt"
            args.data_root = args.data_root or Path(scratch) / "demo" / "data"
        elif not ckpt.is_file():
            raise SystemExit(f"no checkpoint at {ckpt}")
        module, data = load(ckpt, args.data_root, Path(scratch))
        fade = args.seam == "crossfade"
        result = {"checkpoint": str(ckpt), "overlap": args.overlap, "window": data.datasets["test"].config.window,
                  "seam": args.seam, "quality": quality(module, data, overlap=args.overlap,
                                                        max_sequences=args.max_sequences, crossfade=fade),
                  "cost": cost(module, data, overlap=args.overlap, frames=args.cost_frames, repeats=args.repeats,
                               crossfade=fade)}
    q, c = result["quality"], result["cost"]
    print(f"long sequences: {q['sequences']} test sequences of {min(q['frames'])}-{max(q['frames'])} frames "
          f"({min(q['windows'])}-{max(q['windows'])} windows of {result['window']}, overlap {args.overlap}), "
          f"{q['metric_protocol']} protocol")
    print(f"  Te {q['Te_cm']:.2f} cm, Txy {q['Txy_cm']:.2f} cm, Ts {q['Ts_cm']:.2f} cm, C% {q['Cpct']:.3f}, "
          f"FS {q['FS_cm']:.3f} cm")
    print(f"  seam speed / within-window p99: max {q['seam_ratio_max']:.3f}, median {q['seam_ratio_median']:.3f} "
          f"(captured motion at the same frames: max {q['seam_ratio_truth_max']:.3f}; goal < 1.5)")
    print(f"  the same statistic at frame pair (0, 1) of the first window (given frame 0 -> generated, no seam): "
          f"max {q['start_ratio_max']:.3f}, median {q['start_ratio_median']:.3f}")
    print(f"  over the whole overlap region ({args.seam}): max {q['region_ratio_max']:.3f}, "
          f"median {q['region_ratio_median']:.3f}")
    print(f"cost: {c['frames']} frames = {c['windows']} windows, {c['long_s']:.2f} s vs {c['windows_s']:.2f} s for "
          f"the windows alone: ratio {c['ratio']:.3f} (goal < 1.1; {c['sampler']}, median of {c['repeats']})")
    record.table(f"Long sequences ({q['sequences']} test sequences, windows of {result['window']}, overlap "
                 f"{args.overlap}, seams: {args.seam})",
                 [{"Te_cm": q["Te_cm"], "Txy_cm": q["Txy_cm"], "Cpct": q["Cpct"], "FS_cm": q["FS_cm"],
                   "seam_ratio_max": q["seam_ratio_max"], "seam_ratio_median": q["seam_ratio_median"],
                   "seam_ratio_truth_max": q["seam_ratio_truth_max"]}],
                 ["Te_cm", "Txy_cm", "Cpct", "FS_cm", "seam_ratio_max", "seam_ratio_median", "seam_ratio_truth_max"])
    record.table(f"Cost of {c['frames']} frames ({c['windows']} windows, {c['sampler']}, interleaved, median of "
                 f"{c['repeats']})", [{"long_s": c["long_s"], "windows_s": c["windows_s"], "ratio": c["ratio"]}],
                 ["long_s", "windows_s", "ratio"])
    record.goals = {"seam_speed_ratio_max": goal(q["seam_ratio_max"], "<=", 1.5, "seam joint speed / in-window p99"),
                    "cost_ratio": goal(c["ratio"], "<=", 1.1, f"{c['frames']} frames / its windows sampled alone")}
    record.measurements = {"config": {k: str(v) for k, v in vars(args).items()}, "result": result}
    record.write()
    return result


if __name__ == "__main__":
    main()
