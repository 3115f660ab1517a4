"""The offline demo (``make demo``, ``mamihoi demo``, ``python -m mamihoi.lightning.demo``).

On a laptop CPU, with no download: write a synthetic dataset in the real FullBodyManipulation format, train the
small MaMi-HOI of the shipped ``demo.yaml`` for a fixed number of steps (``--steps``, default 1200; how long that
takes depends on the free CPU cores, see ``docs/quickstart.md``; progress, the measured step rate and the time left
are printed at 2 % and every 10 %), then score three rows on the test
windows with the paper's metrics: the ground truth itself, the untrained initialisation and the trained model
(EMA weights), sampled with DPM-Solver++ (20 steps). Writes to ``--output`` (default ``outputs/demo``):

- ``metrics.md`` / ``metrics.json``: the table (paper columns and units), steps trained (and requested) and wall
  times;
- ``samples/{seq}.npz`` for every test window and ``samples/{seq}.gif`` previews (sample beside ground truth);
- ``data/`` (the dataset and its caches) and ``run/``: ``run/checkpoints/last.ckpt`` (replaced by every demo run)
  and ``run/logs/version_N/`` (Lightning's CSV logs).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from mamihoi._io import atomic_write

__all__ = ["main", "run_demo", "find_demo_config", "remaining_seconds", "DEFAULT_STEPS"]

#: training steps of the demo (the shipped demo.yaml); their time is the machine's: docs/quickstart.md
DEFAULT_STEPS = 1200

#: columns the trained model must improve on over the untrained one (lower, lower, higher is better)
IMPROVEMENT = {"Txy_cm": "lower", "Te_cm": "lower", "CF1": "higher"}


def find_demo_config() -> Path:
    """The ``demo.yaml`` shipped inside the package (``mamihoi/configs/demo.yaml``), wheel or source checkout."""
    from mamihoi.config_files import config_path

    return config_path("demo")


def remaining_seconds(marks: Sequence[tuple[int, float]], total: int) -> tuple[float, float]:
    """``(steps per second, seconds left)`` of a run of ``total`` steps from its progress marks.

    ``marks``: ``(step, seconds since the start)`` pairs in order, the first one ``(0, 0.0)``. The rate is the one
    measured between the last two marks (the last 10 % in the demo), not the average since the start: when
    the machine's load changes mid-run (other jobs on a shared CPU), the estimate follows the speed of now.
    """
    if len(marks) < 2:
        raise ValueError(f"remaining_seconds: need at least two (step, seconds) marks, got {len(marks)}")
    (step0, time0), (step1, time1) = marks[-2], marks[-1]
    rate = (step1 - step0) / max(time1 - time0, 1e-9)
    return rate, max(total - step1, 0) / max(rate, 1e-9)


def _progress_callback(total: int, every: float = 0.1, first: float = 0.02):
    """A Lightning callback printing ``[demo] train: step 120/1200 (10 %), 1 min 2 s elapsed, 1.9 steps/s, about
    9 min 16 s of training left`` once the ``first`` fraction of ``total`` optimizer steps is done, then each time
    another ``every`` fraction is (and at the last step); the rate and the time left are measured over the steps
    since the previous line (:func:`remaining_seconds`), so they follow the machine's load as it changes."""
    from lightning.pytorch.callbacks import Callback

    class TrainProgress(Callback):
        def __init__(self) -> None:
            marks = {max(1, round(total * every * k)) for k in range(1, 11)} | {max(1, round(total * first)), total}
            self.total, self.marks = total, sorted(marks)
            self.start, self.history = 0.0, [(0, 0.0)]

        def on_train_start(self, trainer, pl_module) -> None:
            self.start, self.marks_left = time.perf_counter(), [m for m in self.marks if m > trainer.global_step]
            self.history = [(trainer.global_step, 0.0)]

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            done = trainer.global_step
            if not self.marks_left or done < self.marks_left[0]:
                return
            while self.marks_left and self.marks_left[0] <= done:
                self.marks_left.pop(0)
            elapsed = time.perf_counter() - self.start
            self.history.append((done, elapsed))
            rate, left = remaining_seconds(self.history, self.total)
            print(f"[demo] train: step {done}/{self.total} ({100 * done / self.total:.0f} %), "
                  f"{_clock(elapsed)} elapsed, {_rate(rate)} steps/s, about {_clock(left)} of training left",
                  flush=True)

    return TrainProgress()


def _rate(steps_per_second: float) -> str:
    return f"{steps_per_second:.1f}" if steps_per_second >= 1 else f"{steps_per_second:.2f}"


def _clock(seconds: float) -> str:
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest:02d} s" if minutes else f"{rest} s"


def _evaluate(trainer, module, datamodule) -> dict[str, float]:
    results = trainer.test(module, datamodule, verbose=False)[0]
    return {key.split("/", 1)[1]: float(value) for key, value in results.items() if key.startswith("test/")}


def _ground_truth_metrics(module, datamodule) -> dict[str, float]:
    import torch

    metrics = module.make_metrics()
    representation = datamodule.representation
    with torch.no_grad():
        for batch in datamodule.test_dataloader():
            target = representation.decode(batch["motion"], batch)
            metrics.update(target, target, objects=datamodule.object_library)
    return {key: float(value) for key, value in metrics.compute().items()}


def _write_report(output: Path, report: dict) -> None:
    from mamihoi.lightning.callbacks import metrics_markdown
    from mamihoi.metrics import COLUMNS

    atomic_write(output / "metrics.json", json.dumps(report, indent=2))
    rows = report["rows"]
    times = report["seconds"]
    lines = [
        "# mamihoi demo: metrics on the synthetic test windows",
        "",
        f"{report['test_windows']} test windows (120 frames), sampled with {report['sampler']}; "
        f"model: {report['parameters']:,} parameters, trained {report['train_steps']} steps {_stop_note(report)}"
        f"(seed {report['seed']}, {times['train']:.0f} s) on {report['train_windows']} training windows. "
        f"Contact metrics use the {report['metric_protocol']} protocol. "
        "Positions, heights, sliding and penetration in cm.",
        "",
        metrics_markdown(rows, list(COLUMNS)),
        "Wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()) + ".",
        "",
        "Trained vs untrained: " + ", ".join(
            f"{k} {rows['trained'][k]:.3f} vs {rows['untrained'][k]:.3f}" for k in IMPROVEMENT) + ".",
    ]
    atomic_write(output / "metrics.md", "\n".join(lines) + "\n")


def _stop_note(report: dict) -> str:
    if report["train_steps"] >= report["requested_steps"]:
        return ""
    return f"of {report['requested_steps']} requested, stopped by the {report['max_minutes']}-minute cap "


def run_demo(output: Path, *, config: Path, sequences: int = 80, steps: int = DEFAULT_STEPS,
             max_minutes: float | None = None, previews: int = 4, seed: int = 0, data_root: Path | None = None,
             overrides: Sequence[str] = (), train_minutes: float | None = None) -> dict:
    """Run every stage; returns the report written to ``output/metrics.json``.

    Training runs exactly ``steps`` optimizer steps (``trainer.max_steps``), unless the optional wall-time cap
    ``max_minutes`` stops it first (the report then says so). ``data_root`` reuses an existing dataset instead
    of generating one in ``output/data`` (rewritten on every run, so it always matches this version and ``sequences``); ``overrides`` are extra command-line arguments of the config
    (``["--model.denoiser.init_args.backbone.dim", "64"]``). ``train_minutes`` is the old name of ``max_minutes``.
    """
    if train_minutes is not None and max_minutes is None:
        max_minutes = train_minutes
    if steps < 1:
        raise ValueError(f"demo: steps must be a positive step count, got {steps}")
    if max_minutes is not None and max_minutes <= 0:
        raise ValueError(f"demo: max_minutes must be positive (or None for no cap), got {max_minutes}")
    start = time.perf_counter()
    seconds: dict[str, float] = {}
    output.mkdir(parents=True, exist_ok=True)
    generate = data_root is None
    data_root = output / "data" if data_root is None else Path(data_root)

    def lap(name: str, since: float) -> float:
        now = time.perf_counter()
        seconds[name] = now - since
        print(f"[demo] {name}: {seconds[name]:.1f} s", flush=True)
        return now

    t = time.perf_counter()
    if generate:  # rewritten every run (7 s here): data left by an older version or other settings never linger
        from mamihoi.synthetic import generate_dataset

        summary = generate_dataset(data_root, num_sequences=sequences, seed=seed, overwrite=True)
        print(f"[demo] wrote {summary.num_train} training and {summary.num_test} test sequences to {data_root}")
    t = lap("data", t)

    from mamihoi.config_files import overlay_base
    from mamihoi.lightning.callbacks import HOIPredictionWriter
    from mamihoi.lightning.cli import cli_main

    base = overlay_base(config)  # the shipped demo.yaml is an overlay on base.yaml beside it
    args = [*(["--config", str(Path(config).parent / base)] if base else []), "--config", str(config),
            "--data.root", str(data_root), "--seed_everything", str(seed),
            "--trainer.default_root_dir", str(output / "run"), "--trainer.logger.init_args.save_dir",
            str(output / "run"), "--trainer.max_steps", str(steps),
            "--trainer.enable_progress_bar", "false"]  # the [demo] progress lines replace Lightning's epoch bars
    if max_minutes is not None:
        cap_min, cap_s = divmod(round(max_minutes * 60), 60)
        args += ["--trainer.max_time", f"00:{cap_min // 60:02d}:{cap_min % 60:02d}:{cap_s:02d}"]
    cli = cli_main([*args, *overrides], run=False)
    module, datamodule, trainer = cli.model, cli.datamodule, cli.trainer
    datamodule.prepare_data()
    datamodule.setup("fit")
    t = lap("caches", t)

    rows = {"ground truth": _ground_truth_metrics(module, datamodule)}
    rows["untrained"] = _evaluate(trainer, module, datamodule)
    t = lap("untrained test", t)

    for stale in sorted((output / "run" / "checkpoints").glob("*.ckpt")):
        stale.unlink()  # the demo trains from scratch: run/checkpoints/last.ckpt is always this run's
    trainer.callbacks.append(_progress_callback(steps))
    cap = f", stopping early after {max_minutes:g} minutes" if max_minutes is not None else ""
    print(f"[demo] training {steps} steps{cap}", flush=True)
    trainer.fit(module, datamodule)
    t = lap("train", t)
    rows["trained"] = _evaluate(trainer, module, datamodule)
    t = lap("trained test", t)

    writer = HOIPredictionWriter(str(output / "samples"), preview=True, max_previews=previews)
    trainer.callbacks.append(writer)
    trainer.predict(module, datamodule, return_predictions=False)
    t = lap("samples and previews", t)
    seconds["total"] = time.perf_counter() - start

    options = module.test_sampler.options
    report = {
        "rows": rows, "seconds": seconds, "train_steps": int(trainer.global_step),
        "requested_steps": steps, "max_minutes": max_minutes, "seed": seed,
        "parameters": sum(p.numel() for p in module.denoiser.parameters()),
        "train_windows": len(datamodule.datasets["train"]), "test_windows": len(datamodule.datasets["test"]),
        "sampler": f"{options.sampler} ({options.steps} steps)",
        "metric_protocol": module.options["evaluation"].metric_protocol, "config": str(config),
        "improved": {k: (rows["trained"][k] < rows["untrained"][k]) if way == "lower"
                     else (rows["trained"][k] > rows["untrained"][k]) for k, way in IMPROVEMENT.items()},
        "previews": sorted(str(p) for p in (output / "samples").glob("*.gif")),
    }
    _write_report(output, report)
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mamihoi demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=Path("outputs/demo"), help="output folder")
    parser.add_argument("--config", type=Path, default=None, help="demo config (default configs/demo.yaml)")
    parser.add_argument("--sequences", type=int, default=80, help="synthetic sequences to generate")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                        help=f"training steps (default {DEFAULT_STEPS}; the progress lines measure their rate here)")
    parser.add_argument("--max-minutes", "--train-minutes", type=float, default=None, dest="max_minutes",
                        help="optional wall-time cap on training, minutes (default: none; the step count bounds it)")
    parser.add_argument("--previews", type=int, default=4, help="GIF previews to render")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    warnings.filterwarnings("ignore", message=".*NO pretrained weights.*")  # the demo is offline by design
    warnings.filterwarnings("ignore", message=".*LightningCLI's args parameter.*")  # the demo's own argv
    logging.getLogger("root").setLevel(logging.ERROR)
    report = run_demo(args.output, config=args.config or find_demo_config(), sequences=args.sequences,
                      steps=args.steps, max_minutes=args.max_minutes, previews=args.previews, seed=args.seed)
    print((args.output / "metrics.md").read_text())
    if not all(report["improved"].values()):
        print(f"[demo] the trained model did not beat the untrained one on {report['improved']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
