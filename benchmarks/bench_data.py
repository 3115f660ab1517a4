"""Window + BPS cache build at the size of FullBodyManipulation train vs per-window BPS recomputation.

    .venv/bin/python benchmarks/bench_data.py [--train-windows 28900] [--pool 40] [--repeats 2]

Data ("fast raw records", not 3000 freshly synthesised sequences, which would take ~25 min here): a pool of
``--pool`` sequences from the synthetic generator (``mamihoi.synthetic.generate_dataset``, real on-disk
format, its objects, meshes and SDF grids) is expanded into a folder of ~``--train-windows`` training windows:
copy i of a pool sequence is cropped to a random sub-range (start 0-29 frames, end trimmed 0-29 frames), so
window starts and lengths vary, and written with the synthetic writer under a new ``seq_name`` with its own
sentence file and contact labels. Test: ~10 % as many sequences, built the same way.

Ours ("the real code path"): ``HOIDataModule(root).prepare_data()`` on a fresh cache folder: read and validate
the pickles, load objects, build the windows of each split (FK over all frames at once, canonical transforms,
BPS from one rest-frame k-d tree per object and one batched query), the min-max statistics and the text
embeddings (a random CLIP tower: no weights are available offline), all written as keyed cache files.
The phase breakdown comes from the data module's own log lines.

Reference: the BPS as the released pipelines compute it, one window at a time: pose the object's surface sample
(the same dense sample) at the window's first frame, build a fresh k-d tree, query the 1024 basis points.
Run on ``--reference-windows`` windows and extrapolated linearly to every training window (its cost is per
window); its offsets are checked against the cached ones on those windows. Goal: ours about a minute in total
(median <= 66 s; the strict <= 60 s is reported too).

Settings compared in the same run, interleaved (``--repeats`` rounds, random order per round): the builds of ours,
of the paper settings and with ``--compare-samples`` surface samples (the earlier default, 10000); on the reference
windows, the reference loop, ours BPS-only and ours with scipy's default k-d tree leaf size (16; exact either way);
per primitive shape, three BPS settings. Speed-ups of the BPS-only rows are medians of per-round ratios; those of
the builds divide the reference's median extrapolated total by the build's median (different work, not paired). Accuracy of a sample
size: on the same windows, how much farther the nearest sample point is than the nearest point of a
``--truth-samples`` surface sample (a stand-in for the exact surface), in millimetres.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import logging
import pstats
import re
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import joblib
import numpy as np
import torch
from scipy.spatial import cKDTree

from _common import compare, goal, interleaved, peak_rss_mb, timing_columns
from _results import Record

from mamihoi.data.bps import SURFACE_SAMPLES, RestFrameBPS, basis_points
from mamihoi.data.datamodule import HOIDataModule
from mamihoi.data.dataset import build_split
from mamihoi.data.fullbody import (
    CONTACT_DIR, MESH_DIR, SDF_DIR, TEST_FILE, TEXT_DIR, TRAIN_FILE, parse_seq_name, read_fullbody,
)
from mamihoi.data.objects import ObjectLibrary
from mamihoi.synthetic import generate_dataset
from mamihoi.synthetic.writer import write_annotations, write_split
from mamihoi.data.windows import WindowConfig, window_starts

GOAL_S = 60.0  # the target: the paper-settings data build in "about a minute"
ABOUT = 1.1  # "about": within 10 %; the strict 60 s is reported beside it
FULLBODY_TRAIN_WINDOWS = 28900
TIME_KEYS = ("trans", "root_orient", "pose_body", "obj_trans", "obj_rot", "obj_scale")


def load_pool(root: Path) -> dict[str, list[dict]]:
    """Records of the pool, with their ``text`` and ``contacts`` attached, by split."""
    out = {}
    for split, name in (("train", TRAIN_FILE), ("test", TEST_FILE)):
        records = list(joblib.load(root / name).values())
        for record in records:
            seq = record["seq_name"]
            record["text"] = json.loads((root / TEXT_DIR / f"{seq}.json").read_text())[seq]
            record["contacts"] = np.load(root / CONTACT_DIR / f"{seq}.npy")
        out[split] = records
    return out


def expand(pool: list[dict], target_windows: int, config: WindowConfig, rng: np.random.Generator,
           first_index: int, *, train: bool) -> list[dict]:
    """Cropped copies of pool records until ``target_windows`` windows (train) or sequences (test) exist."""
    out, windows = [], 0
    while windows < target_windows:
        base = pool[len(out) % len(pool)]
        frames = len(base["trans"])
        start = int(rng.integers(0, 30))
        stop = frames - int(rng.integers(0, 30))
        subject, object_name, _ = parse_seq_name(base["seq_name"])
        record = {k: (v[start:stop] if k in TIME_KEYS or k == "contacts" else v) for k, v in base.items()}
        record["seq_name"] = f"sub{subject}_{object_name}_{first_index + len(out)}"
        out.append(record)
        windows += len(window_starts([stop - start], config, train=True)[0]) if train else 1
    return out


def write_dataset(root: Path, splits: dict[str, list[dict]]) -> None:
    for split, records in splits.items():
        for record in records:
            write_annotations(root, record["seq_name"], record["text"], record["contacts"])
        write_split(root, split, [{k: v for k, v in r.items() if k not in ("text", "contacts")} for r in records])


class PhaseLog(logging.Handler):
    """Collects the data module's "... in X s" log lines as the phase breakdown."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


# The cache build studied here computes every training window's BPS (frame 0, surface target). The paper settings
# (random reference frame, vertex target: the data module's defaults) leave the training BPS to the batches
# (timed by benchmarks/bench_batch_bps.py); their build is the "paper settings" row.
CACHED_BPS = {"frame": "first", "target": "surface"}  # BPSOptions fields


def build_once(root: Path, cache_dir: Path, workers: int, samples: int = SURFACE_SAMPLES,
               settings: dict | None = None) -> tuple[float, list[str]]:
    """One ``prepare_data`` on a fresh cache folder: seconds and the module's log lines."""
    shutil.rmtree(cache_dir, ignore_errors=True)
    handler = PhaseLog()
    log = logging.getLogger("mamihoi.data")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        data = HOIDataModule(root, cache_dir=cache_dir, bps={"workers": workers, "surface_samples": samples,
                                                             **(CACHED_BPS if settings is None else settings)})
        start = time.perf_counter()
        data.prepare_data()
        return time.perf_counter() - start, handler.lines
    finally:
        log.removeHandler(handler)


def reference_bps(root: Path, cache_dir: Path, count: int, workers: int, seed: int, compare_samples: int,
                  truth_samples: int, repeats: int) -> dict:
    """Per-window BPS on ``count`` random training windows, interleaved with ours on the same windows (``stats``
    per config, seconds for all windows), the offset check, scipy's default leaf size and the accuracy of the
    default and compared surface sample sizes."""
    data = HOIDataModule(root, cache_dir=cache_dir, bps={"workers": workers, **CACHED_BPS})
    data.setup("fit")
    split = data.datasets["train"].split
    library = data.object_library
    rows = torch.from_numpy(np.random.default_rng(seed).choice(len(split), size=min(count, len(split)),
                                                               replace=False))
    basis = basis_points().double().numpy()
    seq = split.windows.seq_index[rows]
    obj, scale = split.object_index[seq], split.object_scale[seq].double()
    rot, centre = split.obj_rot_ref[rows].double(), split.bps_centre[rows].double()
    surfaces = {int(o): RestFrameBPS(library.meshes[int(o)]).points for o in torch.unique(obj)}  # sampled once
    offsets = np.empty((len(rows), len(basis), 3))

    def reference_loop() -> None:
        for i in range(len(rows)):  # the reference's loop over windows
            o, s, r = int(obj[i]), float(scale[i]), rot[i].numpy()
            mean = library.rest_means[o].double().numpy()
            posed = s * (surfaces[o] - mean) @ r.T + centre[i].numpy()  # the object at the window's first frame
            query = basis + centre[i].numpy()
            _, idx = cKDTree(posed).query(query, workers=workers)
            offsets[i] = posed[idx] - query

    def ours_on_rows(**settings) -> torch.Tensor:
        """Ours on the same windows: one rest-frame tree per object, one batched query."""
        out = torch.empty(len(rows), len(basis), 3)
        for o in torch.unique(obj).tolist():
            sel = torch.nonzero(obj == o).flatten()
            translation = centre[sel] - scale[sel, None] * (rot[sel] @ library.rest_means[o].double())
            out[sel] = RestFrameBPS(library.meshes[o], workers=workers, **settings).posed(
                basis, rot[sel], translation, centre[sel], scale[sel])
        return out

    results: dict[str, torch.Tensor] = {}
    fns = {"reference": reference_loop, "ours": lambda: results.__setitem__("ours", ours_on_rows()),
           "ours, leaf 16": lambda: results.__setitem__("leaf", ours_on_rows(leafsize=16))}
    stats = compare(interleaved(fns, repeats=repeats, warmup=1, seed=seed), baseline="reference")
    ours, scipy_leaf = results["ours"], results["leaf"]
    compared = ours_on_rows(surface_samples=compare_samples)
    truth = ours_on_rows(surface_samples=truth_samples)
    truth_distance = truth.double().norm(dim=-1)

    def excess_mm(offsets: torch.Tensor) -> dict:
        excess = 1e3 * (offsets.double().norm(dim=-1) - truth_distance).flatten().numpy()
        return {"mean_mm": float(excess.mean()), "p99_mm": float(np.percentile(excess, 99)),
                "max_mm": float(excess.max())}

    cached = split.bps[rows].double().numpy()
    # Ties between equidistant surface points may pick different points: compare the distances.
    distance_error = np.abs(np.linalg.norm(offsets, axis=-1) - np.linalg.norm(cached, axis=-1)).max()
    same_as_cache = float((ours.double().numpy() - cached).__abs__().max())
    return {"windows": len(rows), "stats": stats, "s_per_window": stats["reference"]["median"] / len(rows),
            "scipy_leafsize_same_result": bool(torch.equal(scipy_leaf, ours)),
            "accuracy": {SURFACE_SAMPLES: excess_mm(ours), compare_samples: excess_mm(compared)},
            "ours_max_abs_diff_vs_cache_m": same_as_cache,
            "max_distance_error_m": float(distance_error), "train_windows": len(split)}


def shape_costs(windows: int, poses: int, workers: int, seed: int) -> list[dict]:
    """Seconds of the BPS of ``windows`` poses of a box, a cylinder and a sphere (``poses`` timed and scaled;
    median and IQR of 3 interleaved rounds)."""
    import trimesh

    from mamihoi.body.rotations import axis_angle_to_matrix

    shapes = {"box 0.6x0.4x0.3 m": trimesh.creation.box(extents=(0.6, 0.4, 0.3)),
              "cylinder r 0.2 m, h 0.6 m": trimesh.creation.cylinder(radius=0.2, height=0.6, sections=64),
              "sphere r 0.25 m": trimesh.creation.icosphere(subdivisions=4, radius=0.25)}
    g = torch.Generator().manual_seed(seed)
    rot = axis_angle_to_matrix(torch.randn(poses, 3, generator=g, dtype=torch.float64))
    basis = basis_points().double()
    rows = []
    for name, mesh in shapes.items():
        centre = rot @ torch.as_tensor(mesh.vertices.mean(0))
        settings = {"exact": {}, "eps=0.05": {"eps": 0.05}, "10000 samples, leaf 16": {"surface_samples": 10000,
                                                                                     "leafsize": 16}}
        fns = {}
        for label, options in settings.items():
            bps = RestFrameBPS(mesh, workers=workers, **options)
            fns[label] = lambda bps=bps: bps.posed(basis, rot, torch.zeros(poses, 3, dtype=torch.float64), centre)
        stats = compare(interleaved(fns, repeats=3, warmup=1, seed=seed), baseline="exact")
        row = {"shape": name}
        for label in settings:  # seconds for `windows` poses, scaled from `poses`
            row[f"{label} s"] = stats[label]["median"] / poses * windows
            row[f"{label} IQR s"] = [v / poses * windows for v in stats[label]["IQR"]]
        rows.append(row)
    return rows


def profile_build(root: Path, cache_dir: Path, fraction: float, workers: int, rows: int = 14) -> str:
    """cProfile of ``build_split`` (the window + BPS build) on every (1/fraction)-th training sequence."""
    data = read_fullbody(root)
    records = data.splits["train"][:: max(1, round(1 / fraction))]  # spread over the split (all objects)
    library = ObjectLibrary.from_root(root, data.object_names, cache_dir=cache_dir / "sdf")
    profiler = cProfile.Profile()
    profiler.enable()
    build_split(records, library, WindowConfig(), train=True, bps_workers=workers)
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("cumulative").print_stats(rows)
    body = text.getvalue()
    note = "(lock 'acquire' = the main thread waiting for cKDTree.query's worker threads)"
    return f"{len(records)} sequences {note}\n" + body[body.find("ncalls") if "ncalls" in body else 0:].rstrip()


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-windows", type=int, default=FULLBODY_TRAIN_WINDOWS)
    parser.add_argument("--pool", type=int, default=40, help="freshly synthesised sequences to copy from")
    parser.add_argument("--reference-windows", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=2, help="interleaved rounds")
    parser.add_argument("--workers", type=int, default=-1, help="k-d tree query threads (both pipelines)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, default=None, help="write the dataset here and keep it")
    parser.add_argument("--profile-fraction", type=float, default=0.1,
                        help="share of the training sequences profiled when the goal is missed (0: no profile)")
    parser.add_argument("--compare-samples", type=int, default=10000,
                        help="one more full build with this many BPS surface samples (0: skip)")
    parser.add_argument("--shape-poses", type=int, default=200, help="poses timed per primitive shape")
    parser.add_argument("--truth-samples", type=int, default=300000,
                        help="surface samples of the accuracy reference")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    record = Record("data")
    work = Path(tempfile.mkdtemp(prefix="mamihoi_bench_data_"))
    root = args.keep or work / "data"
    try:
        clock = time.perf_counter()
        pool_root = work / "pool"
        generate_dataset(pool_root, num_sequences=args.pool, seed=args.seed)
        pool = load_pool(pool_root)
        pool_s = time.perf_counter() - clock
        clock = time.perf_counter()
        rng = np.random.default_rng(args.seed)
        config = WindowConfig()
        train = expand(pool["train"], args.train_windows, config, rng, 100000, train=True)
        test = expand(pool["test"], max(1, len(train) // 10), config, rng, 900000, train=False)
        root.mkdir(parents=True, exist_ok=True)
        for folder in (MESH_DIR, SDF_DIR):  # the pool's objects: meshes and SDF grids
            shutil.copytree(pool_root / folder, root / folder, dirs_exist_ok=True)
        write_dataset(root, {"train": train, "test": test})
        frames = sum(len(r["trans"]) for r in train + test)
        write_s = time.perf_counter() - clock
        print(f"data: {len(train)} train + {len(test)} test sequences ({frames} frames) from a pool of {args.pool} "
              f"synthetic sequences ({pool_s:.0f} s) expanded and written in {write_s:.0f} s", flush=True)

        logs: dict[str, list[str]] = {}

        def build(label: str, cache: str, **options) -> float:
            seconds, logs[label] = build_once(root, work / cache, args.workers, **options)
            print(f"build {label}: {seconds:.1f} s", flush=True)
            return seconds

        ours_label = "ours: HOIDataModule.prepare_data (all caches)"
        paper_label = "paper settings (random-frame BPS per batch, vertex targets): prepare_data"
        builds = {ours_label: lambda: build(ours_label, "cache"),
                  paper_label: lambda: build(paper_label, "cache_paper", settings={})}
        if args.compare_samples:
            label = f"ours with {args.compare_samples} surface samples (all caches)"
            builds[label] = lambda: build(label, "cache_samples", samples=args.compare_samples)
        # the build's own clock (prepare_data only, not the module's construction)
        build_stats = compare(interleaved(builds, repeats=args.repeats, warmup=0, seed=args.seed,
                                          measure=lambda seconds, _: seconds))
        ours = build_stats[ours_label]["median"]  # its last build's cache in work/cache is read below
        reference = reference_bps(root, work / "cache", args.reference_windows, args.workers, args.seed,
                                  args.compare_samples or SURFACE_SAMPLES, args.truth_samples, args.repeats)
        windows, count = reference["train_windows"], reference["windows"]
        shapes = shape_costs(windows, args.shape_poses, args.workers, args.seed)
        reference_total = reference["s_per_window"] * windows
        phases = [line for line in logs[ours_label] if re.search(r"in \d+(\.\d+)? s", line)]

        rows = [{"pipeline": label, "train_windows": windows, **timing_columns(stats, "s", 1.0),
                 "ms_per_window": 1e3 * stats["median"] / windows, "speed_up": reference_total / stats["median"]}
                for label, stats in build_stats.items()]
        names = {"ours": f"ours, BPS only ({count} windows, extrapolated)",
                 "ours, leaf 16": "ours, BPS only, scipy's leaf size 16 (same windows, same result: "
                                  f"{reference['scipy_leafsize_same_result']})",
                 "reference": f"reference BPS, tree per window ({count} windows, extrapolated)"}
        for key, label in names.items():  # seconds for every training window, from `count` windows
            stats = reference["stats"][key]
            cells = timing_columns({k: stats[k] for k in ("median", "IQR", "range", "n")}, "s", windows / count)
            rows.append({"pipeline": label, "train_windows": windows, **cells,
                         "ms_per_window": 1e3 * stats["median"] / count, "speed_up": stats["speedup"]["median"]})
        record.table(f"Window + BPS cache build, {windows} training windows ({args.repeats} interleaved rounds)", rows,
                     ["pipeline", "train_windows", "median_s", "IQR_s", "range_s", "rounds", "ms_per_window",
                      "speed_up"])
        record.note("phases of ours (the data module's log, last build):\n\n" + "\n".join(f"- {x}" for x in phases))
        record.note(f"checks on {count} windows: ours recomputed = cached BPS to "
                    f"{reference['ours_max_abs_diff_vs_cache_m']:.1e} m; reference: largest |distance difference| to "
                    f"the cached BPS {reference['max_distance_error_m']:.1e} m; the reference covers the BPS only "
                    f"(ours covers every cache); peak RSS {peak_rss_mb():.0f} MiB.")
        accuracy = [{"surface_samples": k, **v} for k, v in reference["accuracy"].items()]
        record.table(f"BPS accuracy on those windows: nearest-sample distance minus the distance to a "
                     f"{args.truth_samples}-sample surface", accuracy, ["surface_samples", "mean_mm", "p99_mm", "max_mm"])
        record.table(f"BPS of {windows} poses of one primitive ({args.shape_poses} random poses timed and scaled; "
                     f"{SURFACE_SAMPLES} surface samples and leaf size 64 unless said)", shapes, list(shapes[0]))
        record.goals = {"data_cache_build_s (about a minute)": goal(ours, "<=", round(GOAL_S * ABOUT)),
                        "data_cache_build_s (strict)": goal(ours, "<=", GOAL_S)}
        if ours > GOAL_S and args.profile_fraction > 0:
            profile = profile_build(root, work / "cache", args.profile_fraction, args.workers)
            record.note(f"Profile: build_split on {args.profile_fraction:.0%} of the training sequences (strict goal "
                        f"missed)\n\n```text\n{profile}\n```")
        record.measurements = {
            "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "dataset": {"train_sequences": len(train), "test_sequences": len(test), "frames": frames,
                        "train_windows": windows, "pool_seconds": pool_s, "write_seconds": write_s},
            "builds": build_stats, "phases": phases, "reference": {**reference, "extrapolated_s": reference_total},
            "accuracy": accuracy, "shape_costs": shapes}
        record.write()
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
