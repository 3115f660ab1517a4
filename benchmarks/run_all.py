"""Run every benchmark, each in its own subprocess, and collect the tables and the goals.

    make bench                                   # = .venv/bin/python benchmarks/run_all.py
    .venv/bin/python benchmarks/run_all.py --quick        # smallest settings (a smoke run, minutes)
    .venv/bin/python benchmarks/run_all.py --full         # larger sweeps and more repetitions
    .venv/bin/python benchmarks/run_all.py --only gapa data --run-demo

Each script runs in a fresh process (their memory measurements and thread settings cannot interfere), prints
its markdown tables and writes ``benchmarks/results/<name>.json``. This collects the tables into
``benchmarks/results/summary.md`` and the goals (met / missed, with the measured value) into
``benchmarks/results/summary.json``, with the machine, its load average before and after, and the wall times.
The sampler benchmark needs the demo's checkpoint: it is skipped with a message when ``make demo`` has not been
run, unless ``--run-demo`` (which runs the demo first, ~5 minutes). Benchmarks are not tests: nothing here
fails on a missed goal; a crashed benchmark is reported and the others still run (exit code 1 at the end).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS_DIR, machine, markdown_table  # noqa: E402

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
METRICS_SPEEDUP_GOAL = 20.0  # the target speed-up of the vectorised HOIMetrics over a per-frame loop
SKIPPED = 3  # exit code of a benchmark that cannot run here (bench_samplers without a demo checkpoint)
#: the checkpoint `make demo` writes (and replaces on every run): the one the sampler benchmark samples from
DEMO_CHECKPOINT = REPO / "outputs" / "demo" / "run" / "checkpoints" / "last.ckpt"

#: name -> (script, default args, --quick args, --full args); the result JSON is results/<name>.json
BENCHMARKS: dict[str, tuple[str, list[str], list[str], list[str]]] = {
    "cost": ("bench_cost.py", [], ["--repeats", "2"], ["--repeats", "10"]),
    "metrics": ("bench_metrics.py", [], ["--sequences", "100", "--loop-sequences", "3", "--repeats", "1"],
                ["--loop-sequences", "50", "--repeats", "5"]),
    "gapa": ("bench_gapa.py", ["--compile", "--compile-min-tokens", "256"],
             ["--tokens", "1", "64", "256", "--repeats", "2", "--no-memory"],
             ["--compile", "--full", "--repeats", "7"]),
    "data": ("bench_data.py", ["--repeats", "3"],
             ["--train-windows", "3000", "--pool", "10", "--reference-windows", "50", "--repeats", "1",
              "--compare-samples", "0"],
             ["--repeats", "3", "--reference-windows", "1000"]),
    "samplers": ("bench_samplers.py", ["--ckpt", str(DEMO_CHECKPOINT)],
                 ["--ckpt", str(DEMO_CHECKPOINT), "--batch-size", "8", "--max-batches", "1", "--repeats", "1",
                  "--no-noise-floor"], ["--ckpt", str(DEMO_CHECKPOINT), "--full"]),
    "training": ("bench_training.py", [], ["--steps", "10", "--warmup", "2", "--repeats", "1"],
                 ["--steps", "100", "--repeats", "5"]),
}


def table_part(stdout: str) -> str:
    """The report part of a benchmark's output: from its first heading or table on, minus the 'wrote' lines,
    with its headings one level down (they sit under the benchmark's own heading)."""
    lines = stdout.splitlines()
    first = next((i for i, line in enumerate(lines) if line.startswith(("## ", "|"))), len(lines))
    kept = []
    for line in lines[first:]:
        if line.startswith("wrote "):
            continue
        kept.append("#" + line if line.startswith("## ") else line)
    return "\n".join(kept).strip()


def run_one(name: str, args: list[str], log_dir: Path) -> dict:
    script = HERE / BENCHMARKS[name][0]
    command = [sys.executable, str(script), *args]
    shown = " ".join([".venv/bin/python", f"benchmarks/{script.name}", *args])
    print(f"\n=== {name}: {shown}", flush=True)
    start = time.perf_counter()
    started_at = time.time()
    stderr_path = log_dir / f"{name}.stderr.log"
    with open(stderr_path, "w") as stderr:
        process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=stderr, text=True, bufsize=1)
        out_lines = []
        for line in process.stdout:  # echo live, keep for the summary
            print(line, end="", flush=True)
            out_lines.append(line)
        code = process.wait()
    wall = time.perf_counter() - start
    entry = {"command": shown, "wall_s": wall, "returncode": code, "stderr_log": str(stderr_path.relative_to(REPO))}
    stdout = "".join(out_lines)
    if code == SKIPPED:
        entry.update(status="skipped", reason=stdout.strip().splitlines()[-1] if stdout.strip() else "")
        return entry
    if code != 0:
        tail = stderr_path.read_text().strip().splitlines()[-15:]
        print("\n".join(tail), file=sys.stderr)
        entry.update(status="failed", error_tail=tail)
        return entry
    result = RESULTS_DIR / f"{name}.json"
    goals = {}
    if result.is_file() and result.stat().st_mtime >= started_at - 1:
        payload = json.loads(result.read_text())
        goals = payload.get("goals", {})
        if not goals:  # bench_metrics writes speed-ups only: its goal is a >= 20x speed-up over the per-frame loop
            goals = {key: {"value": value, "goal": f">= {METRICS_SPEEDUP_GOAL}", "met": value >= METRICS_SPEEDUP_GOAL}
                     for key, value in payload.items() if key.startswith("speedup") and isinstance(value, (int, float))}
    else:
        entry["warning"] = f"{result.name} was not (re)written by this run"
    entry.update(status="ok", goals=goals, report=table_part(stdout))
    return entry


def merged_with_earlier(results: dict) -> dict:
    """``--only``: this run's entries over those of the previous summary.json, in the usual order."""
    path = RESULTS_DIR / "summary.json"
    earlier = json.loads(path.read_text()).get("benchmarks", {}) if path.is_file() else {}
    merged = {**{n: e for n, e in earlier.items() if "report" in e or e.get("status") != "ok"}, **results}
    return {name: merged[name] for name in BENCHMARKS if name in merged}


def run_demo() -> int:
    print("\n=== demo (for the sampler benchmark): .venv/bin/python -m mamihoi demo", flush=True)
    return subprocess.run([sys.executable, "-m", "mamihoi", "demo"], cwd=REPO).returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="smallest settings (smoke run)")
    size.add_argument("--full", action="store_true", help="larger sweeps and more repetitions")
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=None, help="run only these")
    parser.add_argument("--run-demo", action="store_true", help="run `mamihoi demo` first if its checkpoint is missing")
    args = parser.parse_args()
    mode = "quick" if args.quick else "full" if args.full else "default"
    names = args.only or list(BENCHMARKS)
    log_dir = RESULTS_DIR / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    load_before = os.getloadavg()
    if "samplers" in names and args.run_demo and not DEMO_CHECKPOINT.is_file():
        run_demo()
    results = {}
    for name in names:
        _, default, quick, full = BENCHMARKS[name]
        results[name] = run_one(name, quick if args.quick else full if args.full else default, log_dir)
        results[name].update(mode=mode, finished_at=time.strftime("%Y-%m-%d %H:%M:%S"),
                             load_average_after=os.getloadavg())
    total = time.perf_counter() - start
    load_after = os.getloadavg()
    results = merged_with_earlier(results) if args.only else results

    goal_rows = []
    for name, entry in results.items():
        for goal, value in entry.get("goals", {}).items():
            goal_rows.append({"benchmark": name, "name": goal, "value": value.get("value"), "goal": value.get("goal"),
                              "met": value.get("met")})
        if entry["status"] != "ok":
            goal_rows.append({"benchmark": name, "name": "(not run)", "value": "", "goal": "",
                              "met": f"{entry['status']}: {entry.get('reason', '')}".strip(": ")})
    status_rows = [{"benchmark": n, "status": e["status"], "wall_s": e["wall_s"], "finished": e.get("finished_at"),
                    "mode": e.get("mode"), "command": e["command"]} for n, e in results.items()]
    scope = (f"This invocation (`--only {' '.join(names)}`) took {total:.0f} s; the other rows come from the "
             "earlier run recorded in summary.json (see `finished`)." if args.only else
             f"Total wall time {total:.0f} s ({total / 60:.1f} min).")
    header = [
        "# mamihoi benchmarks", "",
        f"Mode `{mode}`. {scope} Machine: {machine()}. "
        f"Load average (1/5/15 min) before {tuple(round(x, 2) for x in load_before)}, after "
        f"{tuple(round(x, 2) for x in load_after)}.", "",
        "## Runs", "", markdown_table(status_rows, ["benchmark", "status", "wall_s", "finished", "mode", "command"]),
        "",
        "## Goals", "", markdown_table(goal_rows, ["benchmark", "name", "value", "goal", "met"]), "",
    ]
    sections = [f"## {name}\n\n`{entry['command']}` ({entry['wall_s']:.0f} s)\n\n{entry.get('report', '')}"
                if entry["status"] == "ok" else f"## {name}\n\n{entry['status']}: {entry.get('reason', '')}"
                for name, entry in results.items()]
    summary_md = RESULTS_DIR / "summary.md"
    summary_md.write_text("\n".join(header) + "\n" + "\n\n".join(sections) + "\n")
    summary = {"mode": mode, "total_wall_s": total, "machine": machine(), "load_average_before": load_before,
               "load_average_after": load_after,
               "only": names if args.only else None, "benchmarks": results,
               "goals": {f"{row['benchmark']}.{row['name']}": {k: row[k] for k in ("value", "goal", "met")}
                         for row in goal_rows if row["name"] != "(not run)"}}
    (RESULTS_DIR / "summary.json").write_text(json.dumps(summary, indent=2, default=float))

    print("\n" + "\n".join(header[4:]))
    print(f"wrote {summary_md.relative_to(REPO)} and results/summary.json; total wall time {total:.0f} s "
          f"({total / 60:.1f} min)")
    return 1 if any(e["status"] == "failed" for e in results.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
