"""One run record per benchmark invocation: ``benchmarks/results/<UTC timestamp>-<short rev>/<name>.json``.

Results are only ever written here, by the scripts, never merged across runs. A record holds the benchmark's
name, its exact command line, the git revision (and whether the tree had uncommitted changes outside
``benchmarks/results/``), the python / torch / lightning / numpy versions, the CPU model and count, the 1/5/15-min
load average at start and end, start and finish UTC times from the clock, its tables, notes, goals and the raw
measurements. ``run_all.py`` puts every benchmark of one invocation into one folder (``MAMIHOI_BENCH_RUN``);
a script run alone makes its own. Each write also renders the folder's ``summary.md`` (``render.py``).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from mamihoi._io import atomic_write

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RESULTS_DIR = HERE / "results"
RUN_ENV = "MAMIHOI_BENCH_RUN"  # folder shared by the benchmarks of one run_all.py invocation
LATEST = "latest"  # text file in RESULTS_DIR naming the newest run_all.py folder
PACKAGES = ("torch", "lightning", "numpy", "scipy", "mamihoi")


def utc_now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def git_state(repo: Path = REPO) -> dict[str, Any]:
    """``{"revision", "short", "dirty"}``; ``"unknown"`` outside a git checkout."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                              check=True).stdout.strip()

    try:
        revision = git("rev-parse", "HEAD")
        status = git("status", "--porcelain", "--", ".", ":(exclude)benchmarks/results")
    except (OSError, subprocess.CalledProcessError):
        return {"revision": "unknown", "short": "norev", "dirty": None}
    return {"revision": revision, "short": revision[:7], "dirty": bool(status)}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def environment() -> dict[str, Any]:
    """Versions and machine (what the numbers depend on besides the code)."""
    versions = {"python": platform.python_version()}
    for package in PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    import torch

    return {"versions": versions, "machine": {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
                                              "torch_threads": torch.get_num_threads(),
                                              "platform": platform.platform()}}


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def new_run_folder(root: Path = RESULTS_DIR, git: dict | None = None) -> Path:
    """A fresh ``<root>/<YYYYmmddTHHMMSSZ>-<short rev>/`` (a suffix when that second is taken)."""
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = f"{stamp}-{(git or git_state())['short']}"
    for attempt in range(100):
        folder = root / (base if attempt == 0 else f"{base}-{attempt}")
        try:
            folder.mkdir(parents=True)
            return folder
        except FileExistsError:
            continue
    raise RuntimeError(f"could not create a run folder under {root} ({base}-*)")


def run_folder() -> Path:
    """The folder of this run: ``$MAMIHOI_BENCH_RUN`` (set by run_all.py) or a new one."""
    shared = os.environ.get(RUN_ENV)
    if shared:
        folder = Path(shared)
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    return new_run_folder()


def command_line(argv: list[str] | None = None) -> str:
    """The command as it was run: this interpreter and script path relative to the repository."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]).resolve() if argv else Path("?")
    shown = str(script.relative_to(REPO)) if script.is_relative_to(REPO) else str(script)
    python = Path(sys.executable)
    python_shown = str(python.relative_to(REPO)) if python.is_relative_to(REPO) else python.name
    return shlex.join([python_shown, shown, *argv[1:]])


class Record:
    """The record of one benchmark invocation; created when it starts, written once by :meth:`write`.

    Add ``table(...)``, ``note(...)`` and ``goals[name] = _common.goal(...)`` and raw numbers in ``measurements``.
    """

    def __init__(self, name: str, argv: list[str] | None = None, folder: Path | None = None) -> None:
        self.name, self.folder = name, folder
        self.command = command_line(argv)
        self.started_utc, self.load_start, self.clock = utc_now(), load_average(), time.perf_counter()
        self.tables: list[dict[str, Any]] = []
        self.notes: list[str] = []
        self.goals: dict[str, dict[str, Any]] = {}
        self.measurements: dict[str, Any] = {}

    def table(self, title: str, rows: list[dict[str, Any]], columns: list[str]) -> None:
        self.tables.append({"title": title, "columns": list(columns), "rows": rows})

    def note(self, text: str) -> None:
        self.notes.append(text)

    def payload(self) -> dict[str, Any]:
        git = git_state()
        return {"name": self.name, "command": self.command, "git": git, **environment(),
                "load_average": {"start": self.load_start, "end": load_average()},
                "started_utc": self.started_utc, "finished_utc": utc_now(),
                "wall_s": time.perf_counter() - self.clock, "tables": self.tables,
                "notes": self.notes, "goals": self.goals, "measurements": self.measurements}

    def write(self) -> Path:
        """Write ``<folder>/<name>.json``, re-render the folder's summary.md, print this record's section."""
        from render import render_record, render_run

        folder = self.folder or run_folder()
        payload = self.payload()
        path = atomic_write(folder / f"{self.name}.json", json.dumps(payload, indent=1, default=str) + "\n")
        atomic_write(folder / "summary.md", render_run(folder))
        print(render_record(payload))
        print(f"\nwrote {path}")
        return path


def load_run(folder: Path) -> tuple[dict[str, Any] | None, dict[str, dict[str, Any]]]:
    """``(run.json or None, {benchmark name: record})`` of a run folder."""
    if not folder.is_dir():
        raise FileNotFoundError(f"no run folder {folder}: give a folder under {RESULTS_DIR} (see its '{LATEST}')")
    run_path = folder / "run.json"
    run = json.loads(run_path.read_text()) if run_path.is_file() else None
    records = {}
    for path in sorted(folder.glob("*.json")):
        if path.name != "run.json":
            record = json.loads(path.read_text())
            records[record["name"]] = record
    if run is not None:  # the run's order
        order = list(run.get("benchmarks", {}))
        records = dict(sorted(records.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else 99))
    return run, records
