"""Shared benchmark helpers: interleaved timing, its statistics, peak memory and markdown tables.

Every comparison is measured in one run against its baseline, interleaved: after a warm-up, each round runs every
configuration once, in a random order per round, so that drifts of a shared, noisy machine hit every candidate
alike. Statistics: the median; ``IQR`` = the 25th and 75th percentiles (numpy's linear interpolation); ``range``
= min and max. Ratios to the baseline come from paired rounds: the median of the per-round ratios.
"""

from __future__ import annotations

import random
import resource
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch


def spread(samples: Sequence[float]) -> dict[str, Any]:
    """Median, ``IQR`` [25th, 75th percentile] and ``range`` [min, max] of `samples` (any unit)."""
    if len(samples) == 0:
        raise ValueError("spread: no samples (run at least one round)")
    values = np.asarray(samples, dtype=float)
    q25, median, q75 = np.percentile(values, [25, 50, 75])
    return {"median": float(median), "IQR": [float(q25), float(q75)], "range": [float(values.min()),
            float(values.max())], "n": len(values)}


def interleaved(fns: Mapping[str, Callable[[], Any]], *, repeats: int, warmup: int = 1, seed: int = 0,
                measure: Callable[[Any, float], float] | None = None) -> dict[str, list[float]]:
    """Run every function of `fns` once per round, `repeats` rounds in a random order each (seeded), after
    `warmup` untimed rounds; sample ``r`` of every name comes from round ``r`` (paired).

    A sample is the wall time of the call in seconds, or ``measure(result, seconds)`` when given (a function that
    times itself, e.g. returning its CPU seconds or its median step time).
    """
    if repeats < 1:
        raise ValueError(f"interleaved: repeats must be >= 1, got {repeats}")
    order = list(fns)
    for _ in range(warmup):
        for name in order:
            fns[name]()
    rng = random.Random(seed)
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        rng.shuffle(order)
        for name in order:
            start = time.perf_counter()
            result = fns[name]()
            elapsed = time.perf_counter() - start
            samples[name].append(elapsed if measure is None else float(measure(result, elapsed)))
    return samples


def compare(samples: Mapping[str, Sequence[float]], baseline: str | None = None) -> dict[str, dict[str, Any]]:
    """:func:`spread` of each name's samples, plus (with a `baseline`) the spread of the per-round ratios
    ``sample / baseline sample`` (``ratio``) and ``baseline sample / sample`` (``speedup``), and the samples."""
    out = {}
    for name, values in samples.items():
        entry = {**spread(values), "samples": list(values)}
        if baseline is not None:
            base = samples[baseline]
            if len(base) != len(values):
                raise ValueError(f"compare: {name} has {len(values)} rounds, baseline {baseline} {len(base)}")
            entry["ratio"] = spread([v / b for v, b in zip(values, base)])
            entry["speedup"] = spread([b / v for v, b in zip(values, base)])
        out[name] = entry
    return out


def timing_columns(stats: Mapping[str, Any], unit: str = "ms", scale: float = 1e3) -> dict[str, Any]:
    """Table cells of one :func:`compare` entry: median, IQR and range in `unit` (seconds x `scale`), rounds and,
    where present, the paired ratio to the baseline with its IQR."""
    cells = {f"median_{unit}": stats["median"] * scale, f"IQR_{unit}": [v * scale for v in stats["IQR"]],
             f"range_{unit}": [v * scale for v in stats["range"]], "rounds": stats["n"]}
    if "ratio" in stats:
        cells.update(ratio=stats["ratio"]["median"], ratio_IQR=stats["ratio"]["IQR"])
    return cells


def timeit(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1) -> dict[str, Any]:
    """One function alone (no comparison): :func:`spread` of `repeats` wall times in seconds after `warmup` calls."""
    return compare(interleaved({"fn": fn}, repeats=repeats, warmup=warmup))["fn"]


def goal(value: float, op: str, target: float, note: str = "") -> dict[str, Any]:
    """A goal evaluated from a measured value: ``{"value", "goal", "met"}``; ``op`` is ``<=``, ``>=`` or
    ``within`` (a factor: ``1 / target <= value <= target``)."""
    if op == "within":
        met, text = 1.0 / target <= value <= target, f"within {target:g}x of 1 [{1 / target:.3g}, {target:g}]"
    elif op in ("<=", ">="):
        met, text = (value <= target) if op == "<=" else (value >= target), f"{op} {target:g}"
    else:
        raise ValueError(f"goal: op must be '<=', '>=' or 'within', got {op!r}")
    return {"value": float(value), "goal": text + (f" ({note})" if note else ""), "met": bool(met)}


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _proc_status_mb(field: str) -> float | None:
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def hwm_rss_mb() -> float:
    """Peak resident set size of this process's own address space (``VmHWM``), MiB.

    Unlike ``ru_maxrss`` (:func:`peak_rss_mb`), it is not inherited across fork/exec. Falls back to
    :func:`peak_rss_mb` where ``/proc`` is missing.
    """
    value = _proc_status_mb("VmHWM")
    return peak_rss_mb() if value is None else value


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


def matmul_fn(size: int = 2048) -> tuple[Callable[[], Any], float]:
    """A square fp32 matmul of `size` and its FLOP count (to interleave with the work it is compared to)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return (lambda: torch.matmul(a, b)), 2.0 * size**3


def cell(value: Any) -> str:
    """One markdown cell: floats to 4 significant digits, a pair of numbers (IQR, range) as ``low – high``."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value):
        return f"{cell(float(value[0]))} – {cell(float(value[1]))}"
    return "" if value is None else str(value)


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """Rows of dicts as a markdown table with the given column order (cells by :func:`cell`)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(c)).replace("|", "\\|") for c in columns) + " |" for row in rows]
    return "\n".join(lines)
