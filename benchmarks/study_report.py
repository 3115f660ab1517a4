"""Aggregate the run records of ``study_ablation.py``: mean +- std, bootstrap intervals, paired differences, a plot.

    .venv/bin/python benchmarks/study_report.py benchmarks/results/study-ablation [--docs docs/benchmarks-ablation.md]

Reads every ``<variant>-seed<k>.json`` of the folder, writes ``study.json`` (a :class:`_results.Record` holding the
aggregated tables), ``study.md`` (the tables in Markdown) and ``study.png``. Intervals are percentile bootstrap
intervals (95 %) of the mean over seeds; with n seeds there are only n^n resamples, so at n = 3 they are coarse
(they cannot be wider than the range of the seeds): read them together with the std and the per-seed values.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from mamihoi._io import atomic_write
from _results import REPO, Record

RUN_NAME = re.compile(r"^(?P<variant>.+)-seed(?P<seed>\d+)$")
CONFIDENCE = 0.95
Z_ALPHA, Z_POWER = 1.96, 0.84  # two-sided 5 % level, 80 % power
SEEDS_NEEDED_COLUMNS = ("Te_cm", "Txy_cm", "CF1", "Phand_cm", "FS_cm", "MPJPE_cm", "FID", "R_prec_top3")
NAN = float("nan")


def bootstrap_interval(values: np.ndarray, resamples: int, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval (``CONFIDENCE``) of the mean of ``values`` [n]; (nan, nan) when n < 2."""
    values = np.asarray(values, dtype=np.float64)
    if values.size < 2:
        return NAN, NAN
    draws = np.random.default_rng(seed).integers(0, values.size, size=(resamples, values.size))
    means = values[draws].mean(axis=1)
    tail = (1.0 - CONFIDENCE) / 2.0 * 100.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(low), float(high)


def load_runs(folder: Path) -> dict[str, dict[int, dict[str, float]]]:
    """``{variant: {seed: {column: value}}}`` from the run records of ``folder``."""
    runs: dict[str, dict[int, dict[str, float]]] = {}
    for path in sorted(folder.glob("*-seed*.json")):
        match = RUN_NAME.match(path.stem)
        if match is None:
            continue
        record = json.loads(path.read_text())
        runs.setdefault(match["variant"], {})[int(match["seed"])] = record["measurements"]["metrics"]
    return runs


def columns_of(runs: dict[str, dict[int, dict[str, float]]]) -> list[str]:
    """The metric columns in the paper's order, then the perceptual ones, then anything else all runs have."""
    from mamihoi.metrics import COLUMNS

    common = set.intersection(*(set(m) for seeds in runs.values() for m in seeds.values()))
    perceptual = ["FID", "R_prec_top1", "R_prec_top2", "R_prec_top3", "MM_Dist", "Diversity"]
    ordered = [c for c in (*COLUMNS, *perceptual) if c in common]
    return ordered + sorted(c for c in common - set(ordered) if not c.startswith("GT_"))


def directions(columns: list[str]) -> dict[str, bool | None]:
    """True = higher is better, False = lower is better, None = neither (from the metric classes)."""
    from mamihoi.lightning.legend import column_info

    info = column_info()
    return {c: info[c].higher_is_better if c in info else None for c in columns}


def aggregate(runs: dict[str, dict[int, dict[str, float]]], baseline: str, resamples: int
              ) -> tuple[list[dict], list[dict], list[str]]:
    """(per-variant rows, paired-difference rows, columns). Differences use the seeds both variants have."""
    columns = columns_of(runs)
    summary, paired = [], []
    for variant, seeds in runs.items():
        order = sorted(seeds)
        for column in columns:
            values = np.array([seeds[s][column] for s in order])
            low, high = bootstrap_interval(values, resamples)
            summary.append({"variant": variant, "column": column, "seeds": len(order), "mean": values.mean(),
                            "std": values.std(ddof=1) if len(order) > 1 else NAN, "ci_low": low,
                            "ci_high": high, "values": [float(v) for v in values]})
        if variant == baseline or baseline not in runs:
            continue
        shared = sorted(set(seeds) & set(runs[baseline]))
        for column in columns:
            diffs = np.array([seeds[s][column] - runs[baseline][s][column] for s in shared])
            if diffs.size == 0:
                continue
            low, high = bootstrap_interval(diffs, resamples)
            paired.append({"variant": variant, "column": column, "pairs": len(shared), "mean_diff": diffs.mean(),
                           "std_diff": diffs.std(ddof=1) if diffs.size > 1 else NAN, "ci_low": low,
                           "ci_high": high, "excludes_0": bool(low > 0 or high < 0)})
    return summary, paired, columns


def _cell(mean: float, std: float) -> str:
    return f"{mean:.4g}" if np.isnan(std) else f"{mean:.4g} ± {std:.2g}"


def markdown(summary: list[dict], paired: list[dict], columns: list[str], better: dict[str, bool | None],
             names: dict[str, str], baseline: str, *, summary_tables: bool = True) -> str:
    """The study as Markdown tables, one row per metric column and one column per variant: mean ± std, the
    bootstrap interval of the mean (unless ``summary_tables`` is False), and the paired differences against
    ``baseline``."""
    arrow = {True: "↑", False: "↓", None: ""}
    variants = list(dict.fromkeys(row["variant"] for row in summary))
    others = [v for v in variants if v != baseline]
    by_key = {(r["variant"], r["column"]): r for r in summary}
    by_diff = {(r["variant"], r["column"]): r for r in paired}

    def table(heads: list[str], cell) -> list[str]:
        return (["| column | | " + " | ".join(names.get(h, h) for h in heads) + " |", "|" + "---|" * (len(heads) + 2)]
                + [f"| {c} | {arrow[better[c]]} | " + " | ".join(cell(h, c) for h in heads) + " |" for c in columns])

    def diff_cell(v: str, c: str) -> str:
        r = by_diff.get((v, c))
        if r is None:
            return ""
        sign = "" if better[c] is None or r["mean_diff"] == 0 else (
            " (+)" if (r["mean_diff"] > 0) == bool(better[c]) else " (−)")
        text = f"{_cell(r['mean_diff'], r['std_diff'])} [{r['ci_low']:.3g}, {r['ci_high']:.3g}]{sign}"
        return f"**{text}**" if r["excludes_0"] else text

    seeds = ", ".join(f"{names.get(v, v)} {by_key[v, columns[0]]['seeds']}" for v in variants)
    lines = ["## Mean ± std over seeds", "", f"Seeds: {seeds}. ↑ higher is better, ↓ lower is better.", "",
             *table(variants, lambda v, c: _cell(by_key[v, c]["mean"], by_key[v, c]["std"])), "",
             f"## {CONFIDENCE:.0%} bootstrap intervals of the mean", "",
             *table(variants, lambda v, c: f"{by_key[v, c]['ci_low']:.4g} – {by_key[v, c]['ci_high']:.4g}"), ""
             ] if summary_tables else []
    if others and paired:
        lines += [f"## Paired differences against {names.get(baseline, baseline)} (same seed; variant minus it)",
                  "", "Mean difference ± std over seeds [bootstrap interval]; **bold** where the interval excludes "
                  "0; (+) a difference in the better direction, (−) in the worse.", "", *table(others, diff_cell)]
    return "\n".join(lines) + "\n"


def plot(runs: dict[str, dict[int, dict[str, float]]], summary: list[dict], columns: list[str],
         better: dict[str, bool | None], path: Path) -> None:
    """One panel per column: every seed's value (dots) and the mean with its bootstrap interval (bar)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = list(runs)
    cols = 4
    rows = -(-len(columns) // cols)
    figure, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    by_key = {(r["variant"], r["column"]): r for r in summary}
    x = np.arange(len(variants))
    for ax, column in zip(axes.flat, columns):
        for i, v in enumerate(variants):
            values = [runs[v][s][column] for s in sorted(runs[v])]
            ax.scatter(np.full(len(values), i) + np.linspace(-0.12, 0.12, len(values)), values, s=12,
                       color="0.55", zorder=2)
            r = by_key[v, column]
            low, high = r["ci_low"], r["ci_high"]
            if not np.isnan(low):
                ax.errorbar(i, r["mean"], yerr=[[r["mean"] - low], [high - r["mean"]]], fmt="o", color="C0",
                            capsize=3, zorder=3)
        arrow = {True: " (higher better)", False: " (lower better)", None: ""}[better[column]]
        ax.set_title(column + arrow, fontsize=9)
        ax.set_xticks(x, [v.replace("mamihoi_", "").replace("mamihoi", "full") for v in variants], fontsize=7)
        ax.tick_params(axis="y", labelsize=7)
    for ax in list(axes.flat)[len(columns):]:
        ax.axis("off")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda handle: figure.savefig(handle, dpi=110, format="png"))
    plt.close(figure)


def setup_text(folder: Path, runs: dict[str, dict[int, dict[str, float]]], names: dict[str, str]) -> str:
    """What was run: steps, sizes, data and times per variant, and the evaluator's own scores."""
    lines = ["## Setup", ""]
    details = {}
    for path in sorted(folder.glob("*-seed*.json")):
        match = RUN_NAME.match(path.stem)
        if match is not None:
            record = json.loads(path.read_text())
            details.setdefault(match["variant"], []).append((record["measurements"], record))
    rows = []
    for variant in runs:
        measured = [m for m, _ in details[variant]]
        first, record = details[variant][0]
        rows.append(f"| {names.get(variant, variant)} | {first['parameters']:,} | {first['steps']} | "
                    f"{len(measured)} ({', '.join(str(m['seed']) for m in measured)}) | "
                    f"{np.mean([m['train_s'] for m in measured]):.0f} | {record['git']['short']} |")
    first = details[next(iter(runs))][0][0]
    lines += [f"Synthetic benchmark: {first['sequences']} sequences (data seed 0), {first['train_windows']} "
              f"training windows, {first['test_windows']} test windows of 120 frames. Each run: "
              f"`--seed_everything <seed>`, exactly the steps below, configs/base.yaml + configs/demo.yaml + the "
              f"variant's overlay; scored with DPM-Solver++ (20 steps, EMA weights), the mean over sampling seeds "
              f"{first['sample_seeds']}; contact metrics with the reference protocol.", "",
              "| variant | parameters | steps | seeds | mean train wall s (a shared machine: not a timing) | revision |", "|---|---|---|---|---|---|",
              *rows, ""]
    evaluator = folder / "evaluator.json"
    if evaluator.is_file():
        record = json.loads(evaluator.read_text())
        scores, m = record["measurements"]["scores"], record["measurements"]
        shown = ", ".join(f"{k} {scores[k]:.3f}" for k in sorted(scores) if k.startswith(("R_prec", "MM_", "Div")))
        lines += [f"Evaluator (FID, R-precision, MM-Dist, Diversity): trained {m['steps']} steps at width "
                  f"{m['width']} on the training windows ({m['train_s']:.0f} s); on the ground-truth test windows: "
                  f"{shown}.", ""]
    return "\n".join(lines)


def reading_text(paired: list[dict], better: dict[str, bool | None], names: dict[str, str], baseline: str) -> str:
    """Per variant, the columns whose paired interval excludes 0, split into better and worse than the baseline."""
    lines = ["## Reading", "", f"Columns whose paired interval against {names.get(baseline, baseline)} excludes 0 "
             "(with 3 seeds or fewer the percentile interval is the range of the seeds' differences, so this says: "
             "every seed moved the same way):", ""]
    for variant in dict.fromkeys(r["variant"] for r in paired):
        rows = [r for r in paired if r["variant"] == variant and r["excludes_0"] and better[r["column"]] is not None]
        good = [r["column"] for r in rows if (r["mean_diff"] > 0) == bool(better[r["column"]])]
        bad = [r["column"] for r in rows if (r["mean_diff"] > 0) != bool(better[r["column"]])]
        lines.append(f"- {names.get(variant, variant)}: better on {', '.join(good) or 'none'}; "
                     f"worse on {', '.join(bad) or 'none'}.")
    shown = [c for c in SEEDS_NEEDED_COLUMNS if any(r["column"] == c for r in paired)]
    if shown:
        lines += ["", "Seeds a paired comparison would need to tell the observed mean difference from 0 (two-sided "
                  "5 % level, 80 % power, normal approximation: n = ((1.96 + 0.84) std / |mean|)^2 from the "
                  "differences above; a guide to the scale needed, not a test):", "",
                  "| variant | " + " | ".join(shown) + " |", "|" + "---|" * (len(shown) + 1)]
        by_diff = {(r["variant"], r["column"]): r for r in paired}
        for variant in dict.fromkeys(r["variant"] for r in paired):
            cells = [str(seeds_needed(by_diff[variant, c]["mean_diff"], by_diff[variant, c]["std_diff"]))
                     if (variant, c) in by_diff else "" for c in shown]
            lines.append(f"| {names.get(variant, variant)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def seeds_needed(mean_diff: float, std_diff: float) -> int | str:
    """Paired samples for 80 % power at the two-sided 5 % level (normal approximation), or "-" if undefined."""
    if not np.isfinite(std_diff) or mean_diff == 0:
        return "-"
    return max(2, int(np.ceil(((Z_ALPHA + Z_POWER) * std_diff / abs(mean_diff)) ** 2)))


def write_report(folder: Path, *, baseline: str, names: dict[str, str], resamples: int = 10_000,
                 docs: Path | None = None, full: str | None = None) -> Path | None:
    """Aggregate the runs of ``folder`` into ``study.json`` / ``study.md`` / ``study.png`` (and the page ``docs``
    with the plot beside it in ``docs/assets/``); None if there are no runs yet. With ``full`` (the full model's
    variant) the paired differences are also given against it (the paper's Table 3 reading: ablation − full)."""
    runs = load_runs(folder)
    if not runs:
        print(f"[study] no run records in {folder} yet")
        return None
    runs = {v: runs[v] for v in [*names, *sorted(set(runs) - set(names))] if v in runs}
    summary, paired, columns = aggregate(runs, baseline, resamples)
    better = directions(columns)
    sections = [setup_text(folder, runs, names), markdown(summary, paired, columns, better, names, baseline),
                reading_text(paired, better, names, baseline)]
    against_full: list[dict] = []
    if full is not None and full in runs and full != baseline:
        against_full = aggregate(runs, full, resamples)[1]
        sections += [f"# Against {names.get(full, full)}\n",
                     markdown(summary, against_full, columns, better, names, full, summary_tables=False),
                     reading_text(against_full, better, names, full)]
    body = "\n".join(sections)
    title = "# Ablation study (synthetic benchmark)\n\n"
    atomic_write(folder / "study.md", title + body)
    plot(runs, summary, columns, better, folder / "study.png")
    if docs is not None:
        figure = docs.parent / "assets" / "study-ablation.png"
        figure.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(figure, (folder / "study.png").read_bytes())
        source = folder.resolve().relative_to(REPO) if folder.resolve().is_relative_to(REPO) else folder
        atomic_write(docs, title + f"Generated by `python benchmarks/study_report.py {source} --docs "
                     f"{docs.resolve().relative_to(REPO) if docs.resolve().is_relative_to(REPO) else docs}` from "
                     f"the run records of `python benchmarks/study_ablation.py`; do not edit.\n\n" + body +
                     "\n![Every seed (grey) and the mean with its bootstrap interval (blue), per column]"
                     "(assets/study-ablation.png)\n")
    record = Record("study", folder=folder)
    record.table("Per variant and column: mean, std over seeds, bootstrap interval, per-seed values", summary,
                 ["variant", "column", "seeds", "mean", "std", "ci_low", "ci_high"])
    record.table(f"Paired differences against {baseline}", paired,
                 ["variant", "column", "pairs", "mean_diff", "std_diff", "ci_low", "ci_high", "excludes_0"])
    if against_full:
        record.table(f"Paired differences against {full}", against_full,
                     ["variant", "column", "pairs", "mean_diff", "std_diff", "ci_low", "ci_high", "excludes_0"])
    record.measurements = {"runs": runs, "baseline": baseline, "full": full, "resamples": resamples,
                           "confidence": CONFIDENCE}
    return record.write()


def main() -> int:
    from study_ablation import BASELINE, BOOTSTRAP_RESAMPLES, FULL, VARIANTS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the study's results folder")
    parser.add_argument("--docs", type=Path, default=None, help="also write this docs page (and its plot)")
    args = parser.parse_args()
    write_report(args.folder, baseline=BASELINE, names=VARIANTS, resamples=BOOTSTRAP_RESAMPLES, docs=args.docs,
                 full=FULL)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
