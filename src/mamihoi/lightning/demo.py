"""The offline demo (``make demo``, ``mamihoi demo``, ``python -m mamihoi.lightning.demo``).

On a laptop CPU, with no download: write a synthetic dataset in the real FullBodyManipulation format, train the
small MaMi-HOI of ``configs/demo.yaml`` for a few minutes, then score three rows on the test windows with the
paper's metrics: the ground truth itself, the untrained initialisation and the trained model (EMA weights),
sampled with DPM-Solver++ (20 steps). Writes to ``--output`` (default ``outputs/demo``):

- ``metrics.md`` / ``metrics.json``: the table (paper columns and units), step count and wall times;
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

__all__ = ["main", "run_demo", "find_demo_config"]

#: columns the trained model must improve on over the untrained one (lower, lower, higher is better)
IMPROVEMENT = {"Txy_cm": "lower", "Te_cm": "lower", "CF1": "higher"}


def find_demo_config() -> Path:
    """``configs/demo.yaml`` of the working directory, else of the source checkout this package runs from."""
    candidates = [Path.cwd() / "configs" / "demo.yaml", Path(__file__).resolve().parents[3] / "configs" / "demo.yaml"]
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"demo: configs/demo.yaml not found (looked in {', '.join(map(str, candidates))}); "
                            "run from the repository root or pass --config")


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

    (output / "metrics.json").write_text(json.dumps(report, indent=2))
    rows = report["rows"]
    times = report["seconds"]
    lines = [
        "# mamihoi demo: metrics on the synthetic test windows",
        "",
        f"{report['test_windows']} test windows (120 frames), sampled with {report['sampler']}; "
        f"model: {report['parameters']:,} parameters, trained {report['train_steps']} steps "
        f"({times['train']:.0f} s) on {report['train_windows']} training windows. Contact metrics use the "
        f"{report['metric_protocol']} protocol. Positions, heights, sliding and penetration in cm.",
        "",
        metrics_markdown(rows, list(COLUMNS)),
        "Wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()) + ".",
        "",
        "Trained vs untrained: " + ", ".join(
            f"{k} {rows['trained'][k]:.3f} vs {rows['untrained'][k]:.3f}" for k in IMPROVEMENT) + ".",
    ]
    (output / "metrics.md").write_text("\n".join(lines) + "\n")


def run_demo(output: Path, *, config: Path, sequences: int = 80, train_minutes: float = 4.0, previews: int = 4,
             seed: int = 0) -> dict:
    """Run every stage; returns the report written to ``output/metrics.json``."""
    start = time.perf_counter()
    seconds: dict[str, float] = {}
    output.mkdir(parents=True, exist_ok=True)
    data_root = output / "data"

    def lap(name: str, since: float) -> float:
        now = time.perf_counter()
        seconds[name] = now - since
        print(f"[demo] {name}: {seconds[name]:.1f} s", flush=True)
        return now

    t = time.perf_counter()
    if not (data_root / "train_diffusion_manip_seq_joints24.p").is_file():
        from mamihoi.data.synthetic import generate_dataset

        summary = generate_dataset(data_root, num_sequences=sequences, seed=seed, overwrite=True)
        print(f"[demo] wrote {summary.num_train} training and {summary.num_test} test sequences to {data_root}")
    t = lap("data", t)

    from mamihoi.lightning.callbacks import HOIPredictionWriter
    from mamihoi.lightning.cli import cli_main

    minutes = int(train_minutes)
    max_time = f"00:00:{minutes:02d}:{round((train_minutes - minutes) * 60):02d}"
    cli = cli_main(["--config", str(config), "--data.root", str(data_root), "--seed_everything", str(seed),
                    "--trainer.default_root_dir", str(output / "run"), "--trainer.logger.init_args.save_dir",
                    str(output / "run"), "--trainer.max_time", max_time], run=False)
    module, datamodule, trainer = cli.model, cli.datamodule, cli.trainer
    datamodule.prepare_data()
    datamodule.setup("fit")
    t = lap("caches", t)

    rows = {"ground truth": _ground_truth_metrics(module, datamodule)}
    rows["untrained"] = _evaluate(trainer, module, datamodule)
    t = lap("untrained test", t)

    for stale in sorted((output / "run" / "checkpoints").glob("*.ckpt")):
        stale.unlink()  # the demo trains from scratch: run/checkpoints/last.ckpt is always this run's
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
        "parameters": sum(p.numel() for p in module.denoiser.parameters()),
        "train_windows": len(datamodule.datasets["train"]), "test_windows": len(datamodule.datasets["test"]),
        "sampler": f"{options['sampler']} ({options['steps']} steps)",
        "metric_protocol": module.hparams.metric_protocol, "config": str(config),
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
    parser.add_argument("--train-minutes", type=float, default=4.0, help="training time budget, minutes")
    parser.add_argument("--previews", type=int, default=4, help="GIF previews to render")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    warnings.filterwarnings("ignore", message=".*NO pretrained weights.*")  # the demo is offline by design
    logging.getLogger("root").setLevel(logging.ERROR)
    report = run_demo(args.output, config=args.config or find_demo_config(), sequences=args.sequences,
                      train_minutes=args.train_minutes, previews=args.previews, seed=args.seed)
    print((args.output / "metrics.md").read_text())
    if not all(report["improved"].values()):
        print(f"[demo] the trained model did not beat the untrained one on {report['improved']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
