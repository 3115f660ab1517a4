"""Training throughput of the demo config: Lightning ``Trainer.fit`` vs a bare PyTorch loop, same everything.

    .venv/bin/python benchmarks/bench_training.py [--steps 40] [--warmup 5] [--repeats 5] [--data-root DIR]

Model, data and optimiser come from ``configs/demo.yaml`` through the CLI (``cli_main(..., run=False)``): the
small MaMi-HOI, ``HOIDataModule`` (batch 16), Adam (lr 5e-4). Data: the demo's dataset (``outputs/demo/data``)
when it exists, else a small synthetic set generated into a temporary folder.

- Lightning: ``Trainer.fit(module, datamodule)`` with ``max_steps`` steps on the demo's trainer settings
  (CPU, 1 device, no validation) with the logger, checkpointing, progress bar, model summary and the EMA
  callback disabled (the bare loop has none of them; the module's own ``self.log`` calls stay).
- Bare: the same module's objective (``module.objective(denoiser, batch, denormalise=...)``) with
  ``zero_grad / backward / step`` of an Adam built the same way, over the same ``train_dataloader``.

Both start from the same initial weights (a copy taken before any training), after one untimed short run of
each. Steady state: from the end of step ``--warmup`` to the end of the last step (a callback records the times
in Lightning). ``--repeats`` interleaved rounds, each one Lightning run and one bare run in a random order
(``_common.interleaved``). A run's sample is its median steady-state step time; Lightning overhead = the median
over rounds of (Lightning / bare of the same round) - 1, goal <= 5 %.
"""

from __future__ import annotations

import argparse
import copy
import functools
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import lightning as L
import torch

from _common import compare, goal, interleaved, timing_columns
from _results import Record

REPO = Path(__file__).resolve().parents[1]
GOAL_OVERHEAD = 0.05


class StepClock(L.Callback):
    """Wall time at the end of every training batch (after the optimiser step)."""

    def __init__(self) -> None:
        self.ends: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.ends.append(time.perf_counter())


def build(data_root: Path):
    """Module and datamodule of the demo config (the trainer the CLI builds is not used)."""
    from mamihoi.lightning.cli import cli_main

    cli = cli_main(["--config", str(REPO / "configs" / "base.yaml"), "--config", str(REPO / "configs" / "demo.yaml"),
                    "--data.root", str(data_root),
                    "--trainer.default_root_dir", str(data_root / "bench_training_run"),
                    "--trainer.logger", "false"], run=False)
    cli.datamodule.prepare_data()
    cli.datamodule.setup("fit")
    cli.model.set_normalisation(cli.datamodule.representation.stats)  # what fit's setup does (for the bare loop)
    return cli.model, cli.datamodule


def lightning_run(module, datamodule, steps: int, warmup: int) -> dict[str, float]:
    clock = StepClock()
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=steps, limit_val_batches=0, num_sanity_val_steps=0,
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, callbacks=[clock], deterministic=False)
    start = time.perf_counter()
    trainer.fit(module, datamodule)
    total = time.perf_counter() - start
    if len(clock.ends) != steps:
        raise RuntimeError(f"Lightning ran {len(clock.ends)} steps, expected {steps} (too few training windows?)")
    return {"steps_per_s": (steps - warmup) / (clock.ends[-1] - clock.ends[warmup - 1]), "fit_total_s": total,
            "step_s": [b - a for a, b in zip(clock.ends[warmup - 1:], clock.ends[warmup:])]}


def bare_run(module, datamodule, steps: int, warmup: int) -> dict[str, float]:
    denoiser, objective = module.denoiser, module.objective
    denormalise = module.representation.denormalise
    optimiser = module.configure_optimizers()  # the same Adam settings Lightning gets
    if isinstance(optimiser, dict):
        optimiser = optimiser["optimizer"]
    module.train()
    ends, done = [], 0
    start = time.perf_counter()
    while done < steps:
        for batch in datamodule.train_dataloader():
            optimiser.zero_grad(set_to_none=True)
            loss = objective(denoiser, batch, denormalise=denormalise).total
            loss.backward()
            optimiser.step()
            ends.append(time.perf_counter())
            done += 1
            if done == steps:
                break
    total = time.perf_counter() - start
    return {"steps_per_s": (steps - warmup) / (ends[-1] - ends[warmup - 1]), "fit_total_s": total,
            "step_s": [b - a for a, b in zip(ends[warmup - 1:], ends[warmup:])]}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--data-root", type=Path, default=None,
                        help="default: outputs/demo/data if present, else a temporary synthetic set")
    parser.add_argument("--sequences", type=int, default=24, help="synthetic sequences when generating data")
    args = parser.parse_args()
    if not 1 <= args.warmup < args.steps:
        parser.error(f"--warmup must be in [1, --steps), got {args.warmup} with --steps {args.steps}")
    return args


def main() -> None:
    args = parse_args()
    record = Record("training")
    warnings.filterwarnings("ignore", message=".*NO pretrained weights.*")
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")
    demo_data = REPO / "outputs" / "demo" / "data"
    temporary = None
    if args.data_root is not None:
        data_root, source = args.data_root, str(args.data_root)
    elif (demo_data / "train_diffusion_manip_seq_joints24.p").is_file():
        data_root, source = demo_data, "outputs/demo/data (the demo's dataset)"
    else:
        from mamihoi.synthetic import generate_dataset

        temporary = tempfile.TemporaryDirectory(prefix="mamihoi_bench_training_")
        data_root = Path(temporary.name) / "data"
        generate_dataset(data_root, num_sequences=args.sequences, seed=0)
        source = f"{args.sequences} synthetic sequences in a temporary folder"
    try:
        L.seed_everything(0, verbose=False)
        module, datamodule = build(data_root)
        initial = copy.deepcopy(module.state_dict())
        windows = len(datamodule.datasets["train"])
        print(f"data: {source}, {windows} training windows, batch {datamodule.batch_size}; model "
              f"{sum(p.numel() for p in module.denoiser.parameters()):,} parameters", flush=True)
        results: dict[str, list[dict]] = {"lightning": [], "bare": []}
        for run in (lightning_run, bare_run):  # untimed, short warm-up of both code paths
            module.load_state_dict(initial)
            run(module, datamodule, args.warmup + 2, args.warmup)

        def timed(name: str, run) -> float:
            module.load_state_dict(initial)
            results[name].append(run(module, datamodule, args.steps, args.warmup))
            print(f"round {len(results[name])} {name}: {results[name][-1]['steps_per_s']:.2f} steps/s", flush=True)
            return statistics.median(results[name][-1]["step_s"])

        samples = interleaved({"lightning": functools.partial(timed, "lightning", lightning_run),
                               "bare": functools.partial(timed, "bare", bare_run)},
                              repeats=args.repeats, warmup=0, measure=lambda median_step, _: median_step)
    finally:
        if temporary is not None:
            temporary.cleanup()

    stats = compare(samples, baseline="bare")
    rows = [{"loop": name, **timing_columns(stats[name]),
             "steps_per_s": statistics.median(r["steps_per_s"] for r in results[name]),
             "fit_total_s": statistics.median(r["fit_total_s"] for r in results[name])} for name in samples]
    overhead = stats["lightning"]["ratio"]["median"] - 1.0
    record.table(f"Training, demo config: median steady-state step time per run ({args.steps} steps, after "
                 f"{args.warmup}; {args.repeats} interleaved rounds, ratio to bare per round)", rows,
                 ["loop", "median_ms", "IQR_ms", "range_ms", "rounds", "ratio", "ratio_IQR", "steps_per_s",
                  "fit_total_s"])
    record.note(f"data: {source}, {windows} training windows. Lightning overhead in the steady state: "
                f"{100 * overhead:+.1f} % (median of the per-round ratios of the median step times). fit_total_s "
                "includes Lightning's start-up (setup, dataloader, optimiser). Disabled: logger, checkpointing, "
                "progress bar, model summary, EMA.")
    record.goals = {"lightning_overhead": goal(overhead, "<=", GOAL_OVERHEAD)}
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    record.measurements = {"config": config, "data": source, "train_windows": windows, "runs": results,
                           "stats": stats}
    record.write()


if __name__ == "__main__":
    main()
