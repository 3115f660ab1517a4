"""The ablation study of the paper's Tables 3 and 8 on the synthetic benchmark, with seeds and intervals.

    make study         # = .venv/bin/python benchmarks/study_ablation.py --docs docs/benchmarks-ablation.md
                       #   (4 variants x 3 seeds: about an hour on a quiet 2-core CPU)
    .venv/bin/python benchmarks/study_ablation.py --seeds 0 1 --steps 300 --folder /tmp/study   # a smaller one
    .venv/bin/python benchmarks/study_ablation.py --report-only          # re-aggregate what is there

Variants (configs/base.yaml + configs/demo.yaml sizes + the variant's overlay, so a variant IS its overlay):
``chois`` (the baseline: no adapters), ``mamihoi_no_kha``, ``mamihoi_no_gapa``, ``mamihoi`` (full), and on
request (``--variants ... mamihoi_dense``) ``mamihoi_dense``, GAPA over the 1024 dense BPS tokens: at these sizes
it trained 120 steps in 590 s where the single-token model trains 1200 in about 240 s, so three seeds of it
take about five hours on 2 cores and it is not in the default set.

Every run trains exactly ``--steps`` optimizer steps (equal
budgets) from the seed ``--seed_everything <seed>`` on one synthetic dataset (``--sequences`` sequences of data
seed 0, generated once into ``--work``), then is scored on every test window by the module's test sampler
(DPM-Solver++ 20 steps, EMA weights), ``--sample-seeds`` times with different sampling noise (their mean is the
run's value), with the paper's metric columns and, through a text-motion evaluator trained once on the same
training windows (``configs/evaluator.yaml`` at the sizes below), FID, R-precision, MM-Dist and Diversity.

Resumable: each run writes ``<folder>/<variant>-seed<k>.json`` (a :class:`_results.Record`: command, revision,
versions, load, times) when it finishes; a rerun skips every run whose file exists and the evaluator and data
when they exist. ``<folder>/study.json`` and ``study.md`` aggregate all runs found: per variant mean +- std
over seeds with a bootstrap interval of the mean, the paired differences against the baseline (same seed), and
``study.png`` (one panel per column).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from _results import REPO, RESULTS_DIR, Record

VARIANTS: dict[str, str] = {
    "chois": "CHOIS baseline (no adapters)",
    "mamihoi_no_kha": "MaMi-HOI w/o KHA",
    "mamihoi_no_gapa": "MaMi-HOI w/o GAPA",
    "mamihoi": "MaMi-HOI (full)",
    "mamihoi_dense": "MaMi-HOI, dense GAPA",
}
BASELINE = "chois"
FULL = "mamihoi"  # the ablations are also compared with it (paper Table 3)
DEFAULT_VARIANTS = ("chois", "mamihoi_no_kha", "mamihoi_no_gapa", "mamihoi")  # dense GAPA is opt-in (cost)
PERCEPTUAL = ("FID", "R_prec_top1", "R_prec_top2", "R_prec_top3", "MM_Dist", "Diversity")
DEFAULT_FOLDER = RESULTS_DIR / "study-ablation"
BOOTSTRAP_RESAMPLES = 10_000


def config_path(name: str) -> Path:
    from mamihoi.config_files import config_path as shipped

    return shipped(name)


def prepare_data(work: Path, sequences: int) -> Path:
    """The study's dataset (data seed 0), generated once: ``work/data`` with a marker naming its settings."""
    from mamihoi.synthetic import generate_dataset

    root, marker = work / "data", work / "data.json"
    settings = {"sequences": sequences, "seed": 0}
    if marker.is_file() and json.loads(marker.read_text()) == settings:
        return root
    start = time.perf_counter()
    summary = generate_dataset(root, num_sequences=sequences, seed=0, overwrite=True)
    marker.write_text(json.dumps(settings))
    print(f"[study] data: {summary.num_train} train / {summary.num_test} test sequences "
          f"({time.perf_counter() - start:.0f} s)", flush=True)
    return root


def train_evaluator(work: Path, folder: Path, data_root: Path, args: argparse.Namespace) -> Path:
    """The text-motion evaluator of the study, trained once; its own test scores go to ``evaluator.json``."""
    from mamihoi.lightning.cli import cli_main

    checkpoint = work / "evaluator" / "checkpoints" / "last.ckpt"
    if checkpoint.is_file() and (folder / "evaluator.json").is_file():
        return checkpoint
    record = Record("evaluator", folder=folder)
    width = str(args.evaluator_width)
    cli = cli_main(["--config", str(config_path("evaluator")), "--data.root", str(data_root),
                    "--trainer.default_root_dir", str(work / "evaluator"), "--trainer.max_steps",
                    str(args.evaluator_steps), "--trainer.max_epochs", "-1", "--trainer.accelerator", "cpu",
                    "--trainer.devices", "1", "--trainer.enable_progress_bar", "false",
                    "--trainer.check_val_every_n_epoch", "1000", "--data.num_workers", "0",
                    "--data.val_split", "none", "--model.init_args.motion_hidden", width,
                    "--model.init_args.movement_hidden", width, "--model.init_args.movement_latent", width,
                    "--model.init_args.text_hidden", width, "--model.init_args.coemb_dim", width,
                    "--model.init_args.lr", "0.001", "--seed_everything", "0"], run=False)
    start = time.perf_counter()
    cli.trainer.fit(cli.model, cli.datamodule)
    train_s = time.perf_counter() - start
    scores = {k.split("/", 1)[1]: float(v) for k, v in cli.trainer.test(cli.model, cli.datamodule,
                                                                          verbose=False)[0].items()}
    record.table("Evaluator on the ground-truth test windows (pools of 32: 1 matched + 31)", [scores],
                 sorted(scores))
    record.note(f"{args.evaluator_steps} steps, width {width}, lr 1e-3, {train_s:.0f} s.")
    record.measurements = {"scores": scores, "steps": args.evaluator_steps, "width": args.evaluator_width,
                           "train_s": train_s, "checkpoint": str(checkpoint)}
    record.write()
    return checkpoint


def run_variant(variant: str, seed: int, data_root: Path, evaluator: Path, work: Path, folder: Path,
                args: argparse.Namespace) -> None:
    """Train one variant with one seed for exactly ``args.steps`` steps and write its record."""
    from mamihoi.lightning import PerceptualMetrics
    from mamihoi.lightning.cli import cli_main

    name = f"{variant}-seed{seed}"
    record = Record(name, folder=folder)
    run_dir = work / name
    cli = cli_main(["--config", str(config_path("base")), "--config", str(config_path("demo")),
                    "--config", str(config_path(variant)), "--data.root", str(data_root),
                    "--seed_everything", str(seed), "--trainer.default_root_dir", str(run_dir),
                    "--trainer.logger.init_args.save_dir", str(run_dir), "--trainer.max_steps", str(args.steps),
                    "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"],
                   run=False)
    module, datamodule, trainer = cli.model, cli.datamodule, cli.trainer
    for stale in (run_dir / "checkpoints").glob("*.ckpt"):
        stale.unlink()  # an interrupted earlier attempt of this run starts over
    start = time.perf_counter()
    trainer.fit(module, datamodule)
    train_s = time.perf_counter() - start
    if trainer.global_step != args.steps:
        raise RuntimeError(f"{name}: training stopped at step {trainer.global_step} of {args.steps}")
    trainer.callbacks.append(PerceptualMetrics(str(evaluator)))
    passes = []
    start = time.perf_counter()
    for sample_seed in args.sample_seeds:
        module.sample_seed = sample_seed
        values = trainer.test(module, datamodule, verbose=False)[0]
        passes.append({k.split("/", 1)[1]: float(v) for k, v in values.items() if k.startswith("test/")})
    test_s = time.perf_counter() - start
    metrics = {k: float(np.mean([p[k] for p in passes])) for k in passes[0]}
    parameters = sum(p.numel() for p in module.denoiser.parameters())
    record.table(f"{VARIANTS[variant]}, seed {seed}: mean over sampling seeds {list(args.sample_seeds)}",
                 [metrics], list(metrics))
    record.note(f"{parameters:,} parameters, {args.steps} steps in {train_s:.0f} s, "
                f"{len(datamodule.datasets['test'])} test windows, test {test_s:.0f} s.")
    record.measurements = {"variant": variant, "seed": seed, "steps": args.steps, "parameters": parameters,
                           "train_s": train_s, "test_s": test_s, "metrics": metrics, "passes": passes,
                           "sample_seeds": list(args.sample_seeds), "sequences": args.sequences,
                           "test_windows": len(datamodule.datasets["test"]),
                           "train_windows": len(datamodule.datasets["train"]),
                           "checkpoint": str(run_dir / "checkpoints" / "last.ckpt")}
    record.write()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=DEFAULT_FOLDER,
                        help="results folder: one record per run, study.json, summary.md, study.png")
    parser.add_argument("--work", type=Path, default=REPO / "outputs" / "study",
                        help="data, evaluator and checkpoints (large; not results)")
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=1200, help="optimizer steps of every run (equal budgets)")
    parser.add_argument("--sequences", type=int, default=320, help="synthetic sequences (about 20 %% test)")
    parser.add_argument("--sample-seeds", nargs="+", type=int, default=[0, 1],
                        help="sampling seeds per run; the run's value is their mean")
    parser.add_argument("--evaluator-steps", type=int, default=600)
    parser.add_argument("--evaluator-width", type=int, default=128)
    parser.add_argument("--report-only", action="store_true", help="only aggregate the runs in --folder")
    parser.add_argument("--docs", type=Path, default=None,
                        help="also write this docs page from the records (make study: docs/benchmarks-ablation.md)")
    args = parser.parse_args(argv)
    if BASELINE not in args.variants:
        parser.error(f"--variants must include the baseline {BASELINE!r} (differences are taken against it)")
    if args.steps < 1 or args.sequences < 10:
        parser.error("--steps must be >= 1 and --sequences >= 10")
    return args


def main(argv: list[str] | None = None) -> int:
    from study_report import write_report

    args = parse_args(argv)
    args.folder.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        data_root = prepare_data(args.work, args.sequences)
        evaluator = train_evaluator(args.work, args.folder, data_root, args)
        todo = [(v, s) for s in args.seeds for v in args.variants
                if not (args.folder / f"{v}-seed{s}.json").is_file()]
        print(f"[study] {len(todo)} of {len(args.seeds) * len(args.variants)} runs to do", flush=True)
        start = time.perf_counter()
        for index, (variant, seed) in enumerate(todo):
            run_variant(variant, seed, data_root, evaluator, args.work, args.folder, args)
            done = index + 1
            left = (time.perf_counter() - start) / done * (len(todo) - done)
            print(f"[study] {done}/{len(todo)} runs done, about {math.ceil(left / 60)} min left", flush=True)
    write_report(args.folder, baseline=BASELINE, names=VARIANTS, resamples=BOOTSTRAP_RESAMPLES, docs=args.docs,
                 full=FULL)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
