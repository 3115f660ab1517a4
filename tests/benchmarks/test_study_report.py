"""The ablation study's aggregation (benchmarks/study_report.py): bootstrap intervals against their exact values,
paired differences against a hand computation, and a round trip from run records to the tables and the page."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.benchmarks._loader import load_benchmark_module

for _name in ("_common", "_results", "render"):  # what study_report and Record.write import, in order
    load_benchmark_module(_name)
study_report = load_benchmark_module("study_report")
Record = load_benchmark_module("_results").Record


def test_bootstrap_interval_of_two_values_is_their_range():
    """Resampling 2 values gives the mean a (1/4), (a+b)/2 (1/2) or b (1/4): the 2.5th and 97.5th percentiles
    are a and b exactly."""
    assert study_report.bootstrap_interval(np.array([3.0, 5.0]), 4000) == (3.0, 5.0)


def test_bootstrap_interval_of_three_values_is_their_range_and_of_constants_a_point():
    """n = 3: P(all three draws are the minimum) = 1/27 > 2.5 %, so the interval is [min, max]."""
    assert study_report.bootstrap_interval(np.array([2.0, -1.0, 7.0]), 10_000) == (-1.0, 7.0)
    assert study_report.bootstrap_interval(np.array([4.0, 4.0, 4.0, 4.0]), 1000) == (4.0, 4.0)
    low, high = study_report.bootstrap_interval(np.array([1.0]), 100)
    assert np.isnan(low) and np.isnan(high)


def test_bootstrap_interval_narrows_like_the_standard_error():
    """For many seeds the 95 % interval is close to mean +- 1.96 sd / sqrt(n)."""
    values = np.random.default_rng(1).normal(10.0, 2.0, size=400)
    low, high = study_report.bootstrap_interval(values, 20_000)
    half = 1.96 * values.std(ddof=1) / np.sqrt(values.size)
    assert (high - low) / 2 == pytest.approx(half, rel=0.1)
    assert (low + high) / 2 == pytest.approx(values.mean(), abs=0.05)


RUNS = {  # variant -> seed -> metrics; "Te_cm" lower is better, "CF1" higher is better
    "chois": {0: {"Te_cm": 10.0, "CF1": 0.50}, 1: {"Te_cm": 12.0, "CF1": 0.40}, 2: {"Te_cm": 11.0, "CF1": 0.45}},
    "mamihoi": {0: {"Te_cm": 8.0, "CF1": 0.52}, 1: {"Te_cm": 11.0, "CF1": 0.38}},
}


def test_paired_differences_use_the_shared_seeds():
    summary, paired, columns = study_report.aggregate(RUNS, "chois", 2000)
    assert columns == ["Te_cm", "CF1"]
    te = next(r for r in paired if r["variant"] == "mamihoi" and r["column"] == "Te_cm")
    assert te["pairs"] == 2  # seed 2 of the baseline has no partner
    assert te["mean_diff"] == pytest.approx(((8 - 10) + (11 - 12)) / 2)
    assert te["std_diff"] == pytest.approx(np.std([-2.0, -1.0], ddof=1))
    assert (te["ci_low"], te["ci_high"]) == (-2.0, -1.0) and te["excludes_0"]
    cf1 = next(r for r in paired if r["variant"] == "mamihoi" and r["column"] == "CF1")
    assert cf1["mean_diff"] == pytest.approx((0.02 - 0.02) / 2) and not cf1["excludes_0"]
    base = next(r for r in summary if r["variant"] == "chois" and r["column"] == "Te_cm")
    assert (base["mean"], base["std"], base["values"]) == (11.0, 1.0, [10.0, 12.0, 11.0])


def test_seeds_needed_is_the_normal_approximation():
    """n = ((1.96 + 0.84) sd / |d|)^2: d = sd gives 7.84 -> 8; d = 2 sd gives 1.96 -> at least 2."""
    assert study_report.seeds_needed(1.0, 1.0) == 8
    assert study_report.seeds_needed(-0.5, 0.5) == 8
    assert study_report.seeds_needed(2.0, 1.0) == 2
    assert study_report.seeds_needed(0.0, 1.0) == "-" and study_report.seeds_needed(1.0, float("nan")) == "-"


def _write_runs(folder: Path) -> None:
    for variant, seeds in RUNS.items():
        for seed, metrics in seeds.items():
            record = Record(f"{variant}-seed{seed}", folder=folder)
            record.measurements = {"variant": variant, "seed": seed, "steps": 7, "parameters": 1000 + len(variant),
                                   "train_s": 1.0, "metrics": metrics, "sample_seeds": [0], "sequences": 10,
                                   "train_windows": 20, "test_windows": 4}
            record.write()


def test_report_round_trip_from_records_to_page(tmp_path: Path):
    folder, page = tmp_path / "study", tmp_path / "docs" / "ablation.md"
    _write_runs(folder)
    assert study_report.load_runs(folder) == RUNS
    study_report.write_report(folder, baseline="chois", names={"chois": "Base", "mamihoi": "Full"}, resamples=500,
                              docs=page, full="mamihoi")
    text = page.read_text()
    assert "| Te_cm | ↓ | 11 ± 1 | 9.5 ± 2.1 |" in text  # mean ± std of each variant, rows are columns
    assert "**-1.5 ± 0.71 [-2, -1] (+)**" in text  # lower Te is better: a bold (+) difference
    assert "- Full: better on Te_cm; worse on none." in text
    assert "| variant | Te_cm | CF1 |" in text and "| Full | 2 | " in text  # seeds needed for Te: 1.74 -> 2
    against_full = text.split("# Against Full", 1)[1]  # the baseline against the full model: the sign flips
    assert "**1.5 ± 0.71 [1, 2] (−)**" in against_full and "- Base: better on none; worse on Te_cm." in against_full
    assert (page.parent / "assets" / "study-ablation.png").read_bytes()[:4] == b"\x89PNG"
    record = json.loads((folder / "study.json").read_text())
    assert record["measurements"]["runs"]["mamihoi"]["1"]["Te_cm"] == 11.0
