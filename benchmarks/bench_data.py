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
Median of ``--repeats`` builds. The phase breakdown comes from the data module's own log lines.

Reference: the BPS as the released pipelines compute it, one window at a time: pose the object's surface sample
(the same dense sample) at the window's first frame, build a fresh k-d tree, query the 1024 basis points.
Run on ``--reference-windows`` windows and extrapolated linearly to every training window (its cost is per
window); its offsets are checked against the cached ones on those windows. Goal: ours about a minute in total
(median <= 66 s; the strict <= 60 s is reported too).

Settings compared in the same run: a full build with ``--compare-samples`` surface samples (the earlier default,
10000), and ours BPS-only with scipy's default k-d tree leaf size (16; exact either way). Accuracy of a sample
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
import sys
import tempfile
import time
from pathlib import Path

import joblib
import numpy as np
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table, peak_rss_mb, write_results  # noqa: E402

from mamihoi.data.bps import SURFACE_SAMPLES, RestFrameBPS, basis_points  # noqa: E402
from mamihoi.data.datamodule import HOIDataModule  # noqa: E402
from mamihoi.data.dataset import build_split  # noqa: E402
from mamihoi.data.fullbody import (  # noqa: E402
    CONTACT_DIR, MESH_DIR, SDF_DIR, TEST_FILE, TEXT_DIR, TRAIN_FILE, parse_seq_name, read_fullbody,
)
from mamihoi.data.objects import ObjectLibrary  # noqa: E402
from mamihoi.synthetic import generate_dataset  # noqa: E402
from mamihoi.synthetic.writer import write_annotations, write_split  # noqa: E402
from mamihoi.data.windows import WindowConfig, window_starts  # noqa: E402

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
CACHED_BPS = {"bps_frame": "first", "bps_target": "surface"}


def build_once(root: Path, cache_dir: Path, workers: int, samples: int = SURFACE_SAMPLES,
               settings: dict | None = None) -> tuple[float, list[str]]:
    """One ``prepare_data`` on a fresh cache folder: seconds and the module's log lines."""
    shutil.rmtree(cache_dir, ignore_errors=True)
    handler = PhaseLog()
    log = logging.getLogger("mamihoi.data")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        data = HOIDataModule(root, cache_dir=cache_dir, bps_workers=workers, bps_surface_samples=samples,
                             **(CACHED_BPS if settings is None else settings))
        start = time.perf_counter()
        data.prepare_data()
        return time.perf_counter() - start, handler.lines
    finally:
        log.removeHandler(handler)


def reference_bps(root: Path, cache_dir: Path, count: int, workers: int, seed: int, compare_samples: int,
                  truth_samples: int) -> dict:
    """Per-window BPS on ``count`` random training windows: seconds per window, the offset check, the cost of
    scipy's default leaf size and the accuracy of the default and compared surface sample sizes."""
    data = HOIDataModule(root, cache_dir=cache_dir, bps_workers=workers, **CACHED_BPS)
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
    start = time.perf_counter()
    for i in range(len(rows)):  # the reference's loop over windows
        o, s, r = int(obj[i]), float(scale[i]), rot[i].numpy()
        mean = library.rest_means[o].double().numpy()
        posed = s * (surfaces[o] - mean) @ r.T + centre[i].numpy()  # the object at the window's first frame
        query = basis + centre[i].numpy()
        _, idx = cKDTree(posed).query(query, workers=workers)
        offsets[i] = posed[idx] - query
    seconds = time.perf_counter() - start

    def ours_on_rows(**settings) -> tuple[torch.Tensor, float]:
        """Ours on the same windows: one rest-frame tree per object, one batched query."""
        start = time.perf_counter()
        out = torch.empty(len(rows), len(basis), 3)
        for o in torch.unique(obj).tolist():
            sel = torch.nonzero(obj == o).flatten()
            translation = centre[sel] - scale[sel, None] * (rot[sel] @ library.rest_means[o].double())
            out[sel] = RestFrameBPS(library.meshes[o], workers=workers, **settings).posed(
                basis, rot[sel], translation, centre[sel], scale[sel])
        return out, time.perf_counter() - start

    ours, ours_seconds = ours_on_rows()
    scipy_leaf, scipy_leaf_seconds = ours_on_rows(leafsize=16)
    compared, _ = ours_on_rows(surface_samples=compare_samples)
    truth, _ = ours_on_rows(surface_samples=truth_samples)
    truth_distance = truth.double().norm(dim=-1)

    def excess_mm(offsets: torch.Tensor) -> dict:
        excess = 1e3 * (offsets.double().norm(dim=-1) - truth_distance).flatten().numpy()
        return {"mean_mm": float(excess.mean()), "p99_mm": float(np.percentile(excess, 99)),
                "max_mm": float(excess.max())}

    cached = split.bps[rows].double().numpy()
    # Ties between equidistant surface points may pick different points: compare the distances.
    distance_error = np.abs(np.linalg.norm(offsets, axis=-1) - np.linalg.norm(cached, axis=-1)).max()
    same_as_cache = float((ours.double().numpy() - cached).__abs__().max())
    return {"windows": len(rows), "seconds": seconds, "s_per_window": seconds / len(rows),
            "ours_seconds": ours_seconds, "ours_s_per_window": ours_seconds / len(rows),
            "scipy_leafsize_s_per_window": scipy_leaf_seconds / len(rows),
            "scipy_leafsize_same_result": bool(torch.equal(scipy_leaf, ours)),
            "accuracy": {SURFACE_SAMPLES: excess_mm(ours), compare_samples: excess_mm(compared)},
            "ours_max_abs_diff_vs_cache_m": same_as_cache,
            "max_distance_error_m": float(distance_error), "train_windows": len(split)}


def paper_build(root: Path, cache_dir: Path, workers: int) -> dict:
    """Paper settings (the defaults: random reference frame, vertex targets): cache build seconds. The training BPS
    then moves into the batches; ``benchmarks/bench_batch_bps.py`` times that."""
    seconds, _ = build_once(root, cache_dir, workers, settings={})
    return {"build_s": seconds}


def shape_costs(windows: int, poses: int, workers: int, seed: int) -> list[dict]:
    """Seconds of the BPS of ``windows`` poses of a box, a cylinder and a sphere (``poses`` timed and scaled;
    median of 3)."""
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
        row = {"shape": name}
        for label, settings in (("exact", {}), ("eps=0.05", {"eps": 0.05}),
                                ("10000 samples, leaf 16", {"surface_samples": 10000, "leafsize": 16})):
            bps = RestFrameBPS(mesh, workers=workers, **settings)
            samples = []
            for _ in range(3):
                start = time.perf_counter()
                bps.posed(basis, rot, torch.zeros(poses, 3, dtype=torch.float64), centre)
                samples.append((time.perf_counter() - start) / poses * windows)
            row[f"{label} s"] = statistics.median(samples)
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
    parser.add_argument("--repeats", type=int, default=2)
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

        samples, logs = [], []
        for repeat in range(args.repeats):
            seconds, lines = build_once(root, work / "cache", args.workers)
            samples.append(seconds)
            logs.append(lines)
            print(f"build {repeat + 1}/{args.repeats}: {seconds:.1f} s", flush=True)
        ours = statistics.median(samples)
        reference = reference_bps(root, work / "cache", args.reference_windows, args.workers, args.seed,
                                  args.compare_samples or SURFACE_SAMPLES, args.truth_samples)
        experiment = None
        if args.compare_samples:
            seconds, _ = build_once(root, work / "cache", args.workers, args.compare_samples)
            experiment = {"surface_samples": args.compare_samples, "seconds": seconds}
            print(f"build with {args.compare_samples} surface samples: {seconds:.1f} s", flush=True)
        windows = reference["train_windows"]
        paper = paper_build(root, work / "cache_paper", args.workers)
        print(f"paper settings: build {paper['build_s']:.1f} s (batch cost: benchmarks/bench_batch_bps.py)",
              flush=True)
        shapes = shape_costs(windows, args.shape_poses, args.workers, args.seed)
        reference_total = reference["s_per_window"] * windows
        phases = [line for line in logs[-1] if re.search(r"in \d+(\.\d+)? s", line)]

        rows = [
            {"pipeline": "paper settings (random-frame BPS per batch, vertex targets): prepare_data",
             "train_windows": windows, "seconds": paper["build_s"], "spread": "",
             "ms_per_window": 1e3 * paper["build_s"] / windows, "speed_up": reference_total / paper["build_s"]},
            {"pipeline": "ours: HOIDataModule.prepare_data (all caches)", "train_windows": windows,
             "seconds": ours, "spread": (max(samples) - min(samples)) / ours, "ms_per_window": 1e3 * ours / windows,
             "speed_up": reference_total / ours},
            {"pipeline": f"ours, BPS only ({reference['windows']} windows, extrapolated)", "train_windows": windows,
             "seconds": reference["ours_s_per_window"] * windows, "spread": "",
             "ms_per_window": 1e3 * reference["ours_s_per_window"],
             "speed_up": reference["s_per_window"] / reference["ours_s_per_window"]},
            {"pipeline": "ours, BPS only, scipy's leaf size 16 (same windows, same result: "
                         f"{reference['scipy_leafsize_same_result']})", "train_windows": windows,
             "seconds": reference["scipy_leafsize_s_per_window"] * windows, "spread": "",
             "ms_per_window": 1e3 * reference["scipy_leafsize_s_per_window"],
             "speed_up": reference["s_per_window"] / reference["scipy_leafsize_s_per_window"]},
            {"pipeline": f"reference BPS, tree per window ({reference['windows']} windows, extrapolated)",
             "train_windows": windows, "seconds": reference_total, "spread": "",
             "ms_per_window": 1e3 * reference["s_per_window"], "speed_up": 1.0},
        ]
        if experiment is not None:
            rows.insert(1, {"pipeline": f"ours with {experiment['surface_samples']} surface samples (all caches)",
                            "train_windows": windows, "seconds": experiment["seconds"], "spread": "",
                            "ms_per_window": 1e3 * experiment["seconds"] / windows,
                            "speed_up": reference_total / experiment["seconds"]})
        goals = {"data_cache_build_s (about a minute)": {"value": ours, "goal": f"<= {GOAL_S * ABOUT:.0f}",
                                                         "met": ours <= GOAL_S * ABOUT},
                 "data_cache_build_s (strict)": {"value": ours, "goal": f"<= {GOAL_S:.0f}", "met": ours <= GOAL_S}}
        profile = profile_build(root, work / "cache", args.profile_fraction, args.workers) \
            if ours > GOAL_S and args.profile_fraction > 0 else ""
        print(f"\n## Data: window + BPS cache build, {windows} training windows (median of {args.repeats})\n")
        print(markdown_table(rows, ["pipeline", "train_windows", "seconds", "spread", "ms_per_window", "speed_up"]))
        print("\nphases of ours (the data module's log):\n" + "\n".join(f"- {line}" for line in phases))
        print(f"\nchecks on {reference['windows']} windows: ours recomputed = cached BPS to "
              f"{reference['ours_max_abs_diff_vs_cache_m']:.1e} m; "
              f"reference: largest |distance difference| to the cached "
              f"BPS {reference['max_distance_error_m']:.1e} m; reference total is {reference['s_per_window'] * 1e3:.1f}"
              f" ms/window x {windows} windows and covers the BPS only (ours covers every cache); peak RSS "
              f"{peak_rss_mb():.0f} MiB")
        accuracy = [{"surface_samples": k, **v} for k, v in reference["accuracy"].items()]
        print(f"\nBPS accuracy on those windows: nearest-sample distance minus the distance to a "
              f"{args.truth_samples}-sample surface\n")
        print(markdown_table(accuracy, ["surface_samples", "mean_mm", "p99_mm", "max_mm"]))
        print(f"\nBPS of {windows} poses of one primitive ({args.shape_poses} random poses timed and scaled; "
              f"{SURFACE_SAMPLES} surface samples and leaf size 64 unless said)\n")
        print(markdown_table(shapes, list(shapes[0])))
        print("\n## Goals\n")
        print(markdown_table([{"name": k, **v} for k, v in goals.items()], ["name", "value", "goal", "met"]))
        if profile:
            print(f"\n## Profile: build_split on {args.profile_fraction:.0%} of the training sequences (strict goal "
                  f"missed)"
                  f"\n\n```text\n{profile}\n```")
        path = write_results("data", {
            "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "dataset": {"train_sequences": len(train), "test_sequences": len(test), "frames": frames,
                        "train_windows": windows, "pool_seconds": pool_s, "write_seconds": write_s},
            "ours": {"samples_s": samples, "median_s": ours, "phases": phases},
            "reference": {**reference, "extrapolated_s": reference_total}, "rows": rows, "goals": goals,
            "profile": profile, "compared_samples": experiment, "accuracy": accuracy, "paper_settings": paper,
            "shape_costs": shapes,
        })
        print(f"\nwrote {path}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
