"""Run every benchmark, each in its own subprocess, into one new results folder, then render it.

    make bench                                            # = .venv/bin/python benchmarks/run_all.py
    .venv/bin/python benchmarks/run_all.py --quick        # tiny sizes: a smoke run of every script (minutes)
    .venv/bin/python benchmarks/run_all.py --full         # larger sweeps and more rounds
    .venv/bin/python benchmarks/run_all.py --only gapa data --ckpt_path path/to/model.ckpt

Each run gets ``benchmarks/results/<UTC timestamp>-<short rev>/``: ``run.json`` (this command, revision,
versions, machine, load, each benchmark's status and wall time), one ``<name>.json`` per benchmark written by the
script itself (``_results.Record``), ``summary.md`` and ``logs/`` (each script's stderr). Runs are never merged:
``--only`` makes a folder with those benchmarks only. ``benchmarks/results/latest`` names the newest folder, and
``benchmarks/render.py`` renders it into ``docs/benchmarks.md`` (not for ``--quick``, whose numbers are a smoke
test). The sampler benchmark trains its own step-bounded demo model unless ``--ckpt_path`` is given. Benchmarks
are not tests: a missed goal is reported, not an error; a crashed benchmark is reported, the others still run,
and the exit code is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from mamihoi._io import atomic_write

from _results import (
    LATEST, REPO, RESULTS_DIR, RUN_ENV, command_line, environment, git_state, load_average, new_run_folder,
    utc_now,
)
from render import DOCS_PAGE, render_run

HERE = Path(__file__).resolve().parent

#: name -> (script, default args, --quick args, --full args); each writes <run folder>/<name>.json
BENCHMARKS: dict[str, tuple[str, list[str], list[str], list[str]]] = {
    "cost": ("bench_cost.py", [], ["--repeats", "2", "--frames", "30", "--batches", "1", "2", "--train-batch", "2",
                                   "--no-memory", "--no-profile"], ["--repeats", "10"]),
    "metrics": ("bench_metrics.py", [], ["--sequences", "40", "--loop-sequences", "2", "--repeats", "2"],
                ["--loop-sequences", "50", "--repeats", "7"]),
    "gapa": ("bench_gapa.py", ["--compile", "--compile-min-tokens", "256"],
             ["--tokens", "1", "64", "--frames", "30", "--repeats", "2", "--no-memory"],
             ["--compile", "--full", "--repeats", "9"]),
    "data": ("bench_data.py", ["--repeats", "2"],
             ["--train-windows", "300", "--pool", "6", "--reference-windows", "20", "--repeats", "2",
              "--compare-samples", "0", "--shape-poses", "10", "--truth-samples", "20000"],
             ["--repeats", "3", "--reference-windows", "1000"]),
    "batch_bps": ("bench_batch_bps.py", [], ["--sequences", "8", "--batch-size", "8", "--repeats", "3"],
                  ["--repeats", "60"]),
    "adapter_checks": ("bench_adapter_checks.py", [], ["--steps", "3", "--repeats", "2", "--dim", "64",
                                                       "--frames", "30"], ["--repeats", "11"]),
    "samplers": ("bench_samplers.py", [], ["--train-steps", "10", "--sequences", "12", "--batch-size", "2",
                                           "--max-batches", "1", "--repeats", "2", "--ddpm-steps", "20"],
                 ["--full"]),
    "long_sequence": ("bench_long_sequence.py", [], ["--train_steps", "10", "--max_sequences", "2",
                                                     "--cost_frames", "240", "--repeats", "2"], ["--repeats", "5"]),
    "meshes": ("bench_meshes.py", [], ["--only", "box 12", "CAD", "empty", "--old-points", "500"],
               ["--repeats", "3", "--backends"]),
    "training": ("bench_training.py", [], ["--steps", "6", "--warmup", "2", "--repeats", "2", "--sequences", "8"],
                 ["--steps", "100", "--repeats", "7"]),
}


def run_one(name: str, args: list[str], folder: Path) -> dict:
    """Run one script with ``$MAMIHOI_BENCH_RUN`` = `folder`, echo its stdout, keep its stderr in logs/."""
    script = HERE / BENCHMARKS[name][0]
    command = [sys.executable, str(script), *args]
    shown = command_line([str(script), *args])
    print(f"\n=== {name}: {shown}", flush=True)
    log = folder / "logs" / f"{name}.stderr.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log, "w") as stderr:
        env = {**os.environ, RUN_ENV: str(folder)}
        code = subprocess.run(command, cwd=REPO, stderr=stderr, env=env).returncode
    entry = {"command": shown, "wall_s": time.perf_counter() - start, "returncode": code,
             "stderr_log": str(log.relative_to(folder))}
    if code != 0:
        tail = log.read_text().strip().splitlines()[-15:]
        print("\n".join(tail), file=sys.stderr)
        entry.update(status="failed", reason=tail[-1] if tail else f"exit code {code}")
    elif not (folder / f"{name}.json").is_file():
        entry.update(status="failed", reason=f"exited 0 but wrote no {name}.json")
    else:
        entry["status"] = "ok"
    return entry


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run of every script")
    size.add_argument("--full", action="store_true", help="larger sweeps and more rounds")
    parser.add_argument("--only", nargs="+", choices=list(BENCHMARKS), default=None, help="run only these")
    parser.add_argument("--ckpt_path", type=Path, default=None,
                        help="checkpoint for the sampler benchmark (default: it trains a step-bounded demo model)")
    parser.add_argument("--no-docs", action="store_true", help="do not render docs/benchmarks.md")
    args = parser.parse_args()
    mode = "quick" if args.quick else "full" if args.full else "default"
    names = args.only or list(BENCHMARKS)
    git = git_state()
    folder = new_run_folder(RESULTS_DIR, git)
    run = {"name": "run_all", "mode": mode, "command": command_line(), "git": git, **environment(),
           "started_utc": utc_now(), "load_average": {"start": load_average()},
           "benchmarks": {name: {"status": "pending"} for name in names}}
    atomic_write(folder / "run.json", json.dumps(run, indent=1, default=str) + "\n")
    print(f"run folder {folder.relative_to(REPO)} (mode {mode})", flush=True)
    start = time.perf_counter()
    for name in names:
        _, default, quick, full = BENCHMARKS[name]
        extra = ["--ckpt_path", str(args.ckpt_path.resolve())] if name == "samplers" and args.ckpt_path else []
        run["benchmarks"][name] = run_one(name, (quick if args.quick else full if args.full else default) + extra,
                                          folder)
        atomic_write(folder / "run.json", json.dumps(run, indent=1, default=str) + "\n")
    run.update(finished_utc=utc_now(), total_wall_s=time.perf_counter() - start)
    run["load_average"]["end"] = load_average()
    atomic_write(folder / "run.json", json.dumps(run, indent=1, default=str) + "\n")
    atomic_write(folder / "summary.md", render_run(folder))
    atomic_write(RESULTS_DIR / LATEST, folder.name + "\n")
    if not (args.quick or args.no_docs):
        atomic_write(DOCS_PAGE, render_run(folder, docs=True))
    print(f"\nrun folder {folder.relative_to(REPO)}: "
          + ", ".join(f"{n} {e['status']} ({e['wall_s']:.0f} s)" for n, e in run["benchmarks"].items())
          + f"; total {run['total_wall_s']:.0f} s")
    failed = [n for n, e in run["benchmarks"].items() if e["status"] != "ok"]
    if failed:
        print(f"failed: {', '.join(failed)} (logs in {folder.relative_to(REPO)}/logs/)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
