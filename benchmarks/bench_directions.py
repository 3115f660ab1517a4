"""Paths in eight directions on trained models: how far from the path's end the object ends, per direction.

    .venv/bin/python benchmarks/bench_directions.py --model "old data=OLD.ckpt" --model "new data=NEW.ckpt"

Setup (issue 24): the library object ``largebox`` at the origin (yaw 0); straight 1 m paths in the eight directions
0, 45, ..., 315 degrees from +x, with waypoints a quarter, half and three quarters of the way at frames 29, 59 and
89 and the end at frame 119; prompt ``--prompt``; DPM-Solver++ with 20 steps; seeds ``--seeds`` (0 and 1), all
through ``HOIPipeline``. Two starts for every path:

* ``default``: the pipeline's default start (:func:`mamihoi.pipeline.start.default_start`: behind the object on
  the line of the path, facing along it), so every path is straight ahead of the body;
* ``fixed``: the body on the object's +y side facing -y (where the default start stood before it looked at the
  path), the same for every path, so the paths go ahead, behind and to the sides of the body.

End error: the distance from the object centre's x, y at frame 119 to the path's end, metres; a direction's error
is the mean over the seeds. Straight-ahead error: the -y path, which both starts begin from the same pose (the
body facing along it). Goals, per model, default start: every direction's error within 1.5x of the straight-ahead
error and within 0.5 m; the fixed-start ratios are reported too (what the training data teaches a model about
paths that are not ahead of the body). The first ``--model`` is the baseline; all models run in one invocation.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import time
import warnings
from pathlib import Path

import numpy as np

from _common import goal
from _results import Record

DIRECTIONS = tuple(range(0, 360, 45))  # degrees from +x
NAMES = {0: "+x", 45: "+x+y", 90: "+y", 135: "-x+y", 180: "-x", 225: "-x-y", 270: "-y", 315: "+x-y"}
#: seen from the fixed start (facing -y, its left is +x): where each path goes relative to the body
RELATIVE = {0: "left", 45: "back-left", 90: "behind", 135: "back-right", 180: "right", 225: "ahead-right",
            270: "ahead", 315: "ahead-left"}
STRAIGHT_AHEAD = 270
WAYPOINT_FRAMES = (29, 59, 89)
END_FRAME = 119
GOAL_RATIO, GOAL_ERROR = 1.5, 0.5


def path_of(degrees: float, length: float) -> list[tuple[int, float, float]]:
    """Waypoints ``(frame, x, y)`` of a straight path of ``length`` metres from the origin towards ``degrees``."""
    d = np.array([math.cos(math.radians(degrees)), math.sin(math.radians(degrees))])
    frames = (*WAYPOINT_FRAMES, END_FRAME)
    return [(f, *(float(v) for v in length * (k + 1) / len(frames) * d)) for k, f in enumerate(frames)]


def fixed_start(obj) -> tuple[float, float, float]:
    """On the object's +y side facing -y, START_DISTANCE beyond its footprint (the object at the origin, yaw 0)."""
    from mamihoi.pipeline.start import START_DISTANCE

    return 0.0, float(obj.vertices[:, 1].max() - obj.vertices[:, 1].mean() + START_DISTANCE), -90.0


def _pose(start: dict) -> str:
    return f"({start['x']:.3f}, {start['y']:.3f}, {start['yaw']:.1f})"


def checkpoint_info(path: Path) -> dict:
    """Path, size, SHA-256 prefix and optimizer steps of a checkpoint."""
    import torch

    payload = torch.load(path, map_location="cpu", weights_only=False)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return {"checkpoint": str(path), "bytes": path.stat().st_size, "sha256": digest,
            "global_step": int(payload.get("global_step", -1)),
            "data_root": str(payload.get("datamodule_hyper_parameters", {}).get("root"))}


def run_model(checkpoint: Path, args) -> dict:
    """End positions and errors of every (start, direction, seed): ``{start: {direction: [errors]}}`` plus raw."""
    from mamihoi.pipeline import HOIPipeline

    pipe = HOIPipeline.from_checkpoint(checkpoint, device=args.device, cache_dir=args.cache_dir)
    obj = pipe.load_object(args.object)
    starts = {"default": None, "fixed": fixed_start(obj)}
    errors: dict[str, dict[int, list[float]]] = {name: {} for name in starts}
    raw = []
    for name, start in starts.items():
        for degrees in DIRECTIONS:
            path = path_of(degrees, args.length)
            result = pipe(args.prompt, obj, waypoints=path, start=start, seed=list(args.seeds), sampler="dpmpp",
                          steps=args.steps, num_frames=END_FRAME + 1)
            target = np.array(path[-1][1:])
            for i, seed in enumerate(args.seeds):
                end = result.arrays[i]["obj_com"][END_FRAME, :2]
                error = float(np.linalg.norm(end - target))
                errors[name].setdefault(degrees, []).append(error)
                raw.append({"start": name, "direction": degrees, "seed": seed, "end_xy": end.tolist(),
                            "error_m": error, "start_used": result.inputs[i]["start"]})
    return {"errors": errors, "raw": raw}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", action="append", required=True, metavar="LABEL=PATH",
                        help="a checkpoint and its label (repeat; the first is the baseline)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=20, help="DPM-Solver++ steps (default 20)")
    parser.add_argument("--length", type=float, default=1.0, help="path length, metres (default 1)")
    parser.add_argument("--object", default="largebox", help="library object or mesh file (default largebox)")
    parser.add_argument("--prompt", default="Carry the large box and put it down.")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cache_dir", type=Path, default=None, help="object cache (default ~/.cache/mamihoi)")
    args = parser.parse_args()
    models = {}
    for item in args.model:
        label, sep, path = item.partition("=")
        if not sep or not label or not Path(path).is_file():
            parser.error(f"--model {item!r}: expected LABEL=PATH of an existing checkpoint file")
        models[label] = Path(path).resolve()
    args.models = models
    return args


def main() -> int:
    args = parse_args()
    warnings.filterwarnings("ignore", message=".*NO pretrained weights.*")
    record = Record("directions")
    results, seconds = {}, {}
    for label, checkpoint in args.models.items():
        start = time.perf_counter()
        results[label] = run_model(checkpoint, args)
        seconds[label] = time.perf_counter() - start
        print(f"[directions] {label}: {seconds[label]:.0f} s", flush=True)

    def mean(label: str, start: str, degrees: int) -> float:
        return float(np.mean(results[label]["errors"][start][degrees]))

    columns = ["direction", "relative_to_fixed_start"]
    rows = [{"direction": f"{NAMES[d]} ({d} deg)", "relative_to_fixed_start": RELATIVE[d]} for d in DIRECTIONS]
    for label in args.models:
        for start in ("default", "fixed"):
            column = f"{label}, {start} start (m)"
            columns.append(column)
            for row, d in zip(rows, DIRECTIONS):
                row[column] = mean(label, start, d)
    record.table(f"End error per direction (metres, mean over seeds {', '.join(map(str, args.seeds))}; "
                 f"{args.length:g} m paths, object {args.object}, DPM-Solver++ {args.steps} steps)", rows, columns)
    summary, goals = [], {}
    for label in args.models:
        ahead = mean(label, "fixed", STRAIGHT_AHEAD)
        for start in ("default", "fixed"):
            values = [mean(label, start, d) for d in DIRECTIONS]
            worst = int(DIRECTIONS[int(np.argmax(values))])
            summary.append({"model": label, "start": start, "straight_ahead_m": ahead,
                            "mean_m": float(np.mean(values)), "worst_m": max(values),
                            "worst_direction": NAMES[worst], "worst_ratio": max(values) / ahead})
        default = [mean(label, "default", d) for d in DIRECTIONS]
        goals[f"{label}: default start, worst direction / straight ahead"] = goal(
            max(default) / ahead, "<=", GOAL_RATIO, f"straight ahead {ahead:.3f} m")
        goals[f"{label}: default start, worst direction error (m)"] = goal(max(default), "<=", GOAL_ERROR)
    record.table("Summary: straight-ahead error (the -y path from the fixed start), mean and worst direction",
                 summary, ["model", "start", "straight_ahead_m", "mean_m", "worst_m", "worst_direction",
                           "worst_ratio"])
    record.goals = goals
    for label, checkpoint in args.models.items():
        info = checkpoint_info(checkpoint)
        record.note(f"Model {label!r}: {info['checkpoint']} (sha256 {info['sha256']}..., {info['global_step']} "
                    f"optimizer steps, trained on {info['data_root']}); sampled in {seconds[label]:.0f} s.")
    first = next(iter(results.values()))["raw"]
    used = {r["start"]: r["start_used"] for r in first if r["direction"] == STRAIGHT_AHEAD}
    record.note(f"Prompt {args.prompt!r}; waypoints at frames {', '.join(map(str, WAYPOINT_FRAMES))} and the end at "
                f"frame {END_FRAME}. Starts of the -y path (x, y m, heading deg): default "
                f"{_pose(used['default'])}, fixed {_pose(used['fixed'])}.")
    record.measurements = {label: {"checkpoint": checkpoint_info(path), "raw": results[label]["raw"]}
                           for label, path in args.models.items()}
    record.write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
