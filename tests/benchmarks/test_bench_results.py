"""Benchmark run records (benchmarks/_results.py), interleaved statistics (benchmarks/_common.py) and the
renderer (benchmarks/render.py): a tiny synthetic measurement goes through the writer and the renderer, and the
page must show exactly the recorded numbers."""

from __future__ import annotations

import datetime as dt
import json
import re
import sys
from pathlib import Path

import pytest

from tests.benchmarks._loader import BENCHMARKS, load_benchmark_module

_common = load_benchmark_module("_common")
_results = load_benchmark_module("_results")
render = load_benchmark_module("render")  # imports _common and _results: loaded above

NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def counter(values: list[float]):
    """A function returning the next of `values` on each call (a stand-in for a timed configuration)."""
    calls = iter(values)
    return lambda: next(calls)


def synthetic_samples() -> dict[str, list[float]]:
    # one warm-up call each, then 4 rounds; "slow" is exactly 2x "base" in every round
    fns = {"base": counter([9.0, 1.0, 2.0, 3.0, 4.0]), "slow": counter([9.0, 2.0, 4.0, 6.0, 8.0])}
    return _common.interleaved(fns, repeats=4, warmup=1, seed=3, measure=lambda value, _: value)


def test_interleaved_pairs_rounds_and_reports_iqr_and_range():
    """Samples are paired by round whatever the random order; IQR = 25th-75th percentile (linear), range =
    min-max, ratio = median of the per-round ratios."""
    stats = _common.compare(synthetic_samples(), baseline="base")
    base, slow = stats["base"], stats["slow"]
    assert base["samples"] == [1.0, 2.0, 3.0, 4.0]
    assert base["median"] == 2.5 and base["IQR"] == [1.75, 3.25] and base["range"] == [1.0, 4.0]
    assert slow["ratio"]["median"] == 2.0 and slow["ratio"]["IQR"] == [2.0, 2.0]
    assert slow["speedup"]["median"] == 0.5 and base["ratio"]["range"] == [1.0, 1.0]


def test_interleaved_randomises_the_order_per_round():
    order: list[str] = []
    fns = {name: (lambda name=name: order.append(name)) for name in "abcd"}
    _common.interleaved(fns, repeats=6, warmup=0, seed=0)
    rounds = [tuple(order[i:i + 4]) for i in range(0, 24, 4)]
    assert all(sorted(r) == list("abcd") for r in rounds)  # every config once per round
    assert len(set(rounds)) > 1  # not the same fixed order every round


def test_goal_within_is_two_sided():
    """A time ratio far below the FLOP ratio (0.56 of it) is not a goal met."""
    assert _common.goal(0.56, "within", 1.1)["met"] is False
    assert _common.goal(1.05, "within", 1.1)["met"] is True
    assert _common.goal(1.2, "<=", 1.1)["met"] is False and _common.goal(30.0, ">=", 20.0)["met"] is True
    with pytest.raises(ValueError, match="op must be"):
        _common.goal(1.0, "<", 2.0)


def parse_table(markdown: str, title: str) -> list[dict[str, str]]:
    """The markdown table under the heading ending in `title`, as dicts of cell text."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("#") and line.endswith(title))
    first = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("|"))
    table = []
    for line in lines[first:]:
        if not line.startswith("|"):
            break
        table.append([c.strip() for c in line.strip("|").split("|")])
    return [dict(zip(table[0], cells)) for cells in table[2:]]


def numbers(text: str) -> list[float]:
    return [float(x) for x in NUMBER.findall(text)]


def test_record_round_trip(tmp_path, capsys):
    """Writer + renderer on a synthetic measurement: the JSON carries the provenance fields, and the rendered
    table and goals show exactly the recorded numbers (to the 4 significant digits of the page)."""
    stats = _common.compare(synthetic_samples(), baseline="base")
    record = _results.Record("synthetic", argv=[str(BENCHMARKS / "bench_synthetic.py"), "--repeats", "4"],
                             folder=tmp_path)
    rows = [{"config": name, **_common.timing_columns(s)} for name, s in stats.items()]
    columns = ["config", "median_ms", "IQR_ms", "range_ms", "rounds", "ratio", "ratio_IQR"]
    record.table("Synthetic timings", rows, columns)
    record.goals = {"slow_vs_base": _common.goal(stats["slow"]["ratio"]["median"], "<=", 1.5),
                    "base_fast": _common.goal(stats["base"]["median"], "<=", 3.0)}
    record.measurements = {"stats": stats}
    path = record.write()

    saved = json.loads(path.read_text())
    assert path == tmp_path / "synthetic.json" and saved["name"] == "synthetic"
    assert saved["command"].endswith("benchmarks/bench_synthetic.py --repeats 4")
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", saved["git"]["revision"]) and saved["git"]["dirty"] in (True, False,
                                                                                                          None)
    assert {"python", "torch", "lightning", "numpy"} <= set(saved["versions"])
    assert saved["machine"]["cpu_count"] >= 1 and saved["machine"]["cpu_model"]
    assert len(saved["load_average"]["start"]) == 3 and len(saved["load_average"]["end"]) == 3
    started, finished = (dt.datetime.fromisoformat(saved[k]) for k in ("started_utc", "finished_utc"))
    assert started.utcoffset() == dt.timedelta(0) and started <= finished
    assert saved["measurements"]["stats"]["base"]["samples"] == [1.0, 2.0, 3.0, 4.0]
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))  # atomic writes leave nothing
    assert "## synthetic" in capsys.readouterr().out  # the script prints its own section

    page = render.render_run(tmp_path, docs=True)
    assert (tmp_path / "summary.md").read_text() == render.render_run(tmp_path)
    assert str(tmp_path) in page and saved["git"]["revision"] in page
    assert "generated by benchmarks/render.py; do not edit" in page
    shown = parse_table(page, "Synthetic timings")
    assert [r["config"] for r in shown] == ["base", "slow"]
    for recorded, cells in zip(saved["tables"][0]["rows"], shown):
        for column in columns[1:]:
            expected = recorded[column] if isinstance(recorded[column], list) else [recorded[column]]
            assert numbers(cells[column]) == pytest.approx(expected, rel=5e-4), column
    assert shown[0]["IQR_ms"] == "1750 – 3250" and shown[0]["range_ms"] == "1000 – 4000"
    goals = {r["goal"]: r for r in parse_table(page, "Goals")}
    assert goals["slow_vs_base"]["result"] == "missed" and numbers(goals["slow_vs_base"]["value"]) == [2.0]
    assert goals["base_fast"]["result"] == "met" and numbers(goals["base_fast"]["value"]) == [2.5]

    output = tmp_path / "page" / "benchmarks.md"
    assert render.main([str(tmp_path), "--output", str(output)]) == 0
    assert output.read_text() == page


def test_run_folders_are_never_reused(tmp_path):
    git = {"short": "abc1234"}
    first, second = _results.new_run_folder(tmp_path, git), _results.new_run_folder(tmp_path, git)
    assert first != second and first.is_dir() and second.is_dir()
    assert re.fullmatch(r"\d{8}T\d{6}Z-abc1234(-\d+)?", first.name)


def test_render_without_records_says_what_to_do(tmp_path):
    with pytest.raises(ValueError, match="no benchmark records: run benchmarks/run_all.py"):
        render.render_run(tmp_path)
    with pytest.raises(FileNotFoundError, match="no run folder"):
        render.render_run(tmp_path / "missing")
