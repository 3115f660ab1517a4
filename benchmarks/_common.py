"""Shared benchmark helpers: repeated timing with median and spread, peak RSS, markdown tables, JSON output.

Every benchmark reports ratios against a baseline measured in the same run, because these machines are noisy.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def timeit(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1) -> dict[str, float]:
    """Run `fn` `warmup` times untimed, then `repeats` times; seconds as median, min, max and IQR-style spread."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    samples.sort()
    return {
        "median_s": statistics.median(samples),
        "min_s": samples[0],
        "max_s": samples[-1],
        "spread": (samples[-1] - samples[0]) / statistics.median(samples) if samples[0] > 0 else 0.0,
        "repeats": repeats,
    }


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def interleaved_timeit(
    fns: dict[str, Callable[[], Any]], *, repeats: int = 5, warmup: int = 1
) -> dict[str, dict[str, float]]:
    """Like :func:`timeit` for several functions measured round-robin (a, b, c, a, b, c, ...), so that drifts of a
    shared, noisy machine hit every candidate alike; returns :func:`timeit`'s statistics per name."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - start)
    out = {}
    for name, values in samples.items():
        values.sort()
        median = statistics.median(values)
        out[name] = {"median_s": median, "min_s": values[0], "max_s": values[-1],
                     "spread": (values[-1] - values[0]) / median if values[0] > 0 else 0.0, "repeats": repeats}
    return out


def hwm_rss_mb() -> float:
    """Peak resident set size of this process's own address space (``VmHWM``), MiB.

    Unlike ``ru_maxrss`` (:func:`peak_rss_mb`), it is not inherited across fork/exec: a child started by a big
    parent reports the parent's RSS at spawn time as its ``ru_maxrss``, which hides the child's own growth.
    Falls back to :func:`peak_rss_mb` where ``/proc`` is missing.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return peak_rss_mb()


def _proc_status_mb(field: str) -> float | None:
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def peak_growth_mb(fn: Callable[[], Any]) -> float:
    """Peak RSS growth (MiB) while `fn` runs: the kernel's high-water mark is reset first.

    Writing 5 to /proc/self/clear_refs resets VmHWM to the current RSS (Linux >= 4.0), so an earlier transient
    peak (imports, a previous case) cannot hide this one. Without /proc it falls back to ru_maxrss deltas.
    """
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")
        start = _proc_status_mb("VmRSS")
    except OSError:
        start = None
    if start is None:
        before = peak_rss_mb()
        fn()
        return peak_rss_mb() - before
    fn()
    return (_proc_status_mb("VmHWM") or start) - start


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    """This CPU's fp32 matmul rate (GFLOP/s) on large square matrices, measured now."""
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    timing = timeit(lambda: torch.matmul(a, b), repeats=repeats, warmup=2)
    return 2.0 * size**3 / timing["median_s"] / 1e9


def machine() -> dict[str, Any]:
    """A short description of the machine the numbers come from."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows of dicts as a markdown table with the given column order; floats to 4 significant digits."""

    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(c, "")) for c in columns) + " |" for row in rows]
    return "\n".join(lines)


def write_results(name: str, payload: dict[str, Any]) -> Path:
    """Write `payload` (plus the machine description) to benchmarks/results/<name>.json atomically."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"machine": machine(), **payload}, indent=2, default=float))
    os.replace(tmp, path)
    return path
