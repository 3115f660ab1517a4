"""Samplers on a trained demo model: seconds per 120-frame sequence and the metrics each achieves, interleaved.

    .venv/bin/python benchmarks/bench_samplers.py                                  # trains its own model first
    .venv/bin/python benchmarks/bench_samplers.py --ckpt_path outputs/demo/run/checkpoints/last.ckpt [--repeats 2]

Model: the checkpoint given by ``--ckpt_path``, or else (never "the newest last.ckpt" of some folder) a model
trained here: ``--sequences`` synthetic sequences and the shipped ``demo.yaml`` through the CLI for exactly
``--train-steps`` optimizer steps, in a temporary folder. The record says which (path, steps, seconds).

Samplers: ancestral DDPM with ``--ddpm-steps`` (1000: the paper's protocol, the baseline), DDIM with 50 steps,
DPM-Solver++ (2M) with 10 and 20 steps, all through ``HOIDiffusionModule.sample`` (EMA weights, the module's
guidance settings). Data: the test split (one window per test sequence), cycled to ``--samples`` samples in
batches of ``--batch-size``. ``--repeats`` interleaved rounds: each round samples every sampler once, in a random
order, all with the seed ``--seed + round`` (batch b of a round starts from the same noise for every sampler), so
time and metric ratios to DDPM are paired per round (medians over rounds). Two rounds or more also give the
seed-to-seed noise floor of DDPM itself (round r vs round r + 1). Goal: a 10-20 step solver within 5 % of DDPM on
Txy, Te, CF1, FS and Phand.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import torch

from _common import compare, goal, interleaved, timing_columns
from _results import REPO, Record

GOAL_METRICS = ("Txy_cm", "Te_cm", "CF1", "FS_cm", "Phand_cm")
GOAL_TOLERANCE = 0.05
FAST_SOLVERS = ("dpmpp-10", "dpmpp-20")  # the 10-20 step solvers the goal is about


def train_model(folder: Path, steps: int, sequences: int, seed: int) -> tuple[Path, dict]:
    """The demo config trained for exactly `steps` steps on `sequences` synthetic sequences in `folder`."""
    from mamihoi.synthetic import generate_dataset
    from mamihoi.lightning.cli import cli_main
    from mamihoi.lightning.demo import find_demo_config

    start = time.perf_counter()
    config = find_demo_config()
    generate_dataset(folder / "data", num_sequences=sequences, seed=seed, overwrite=True)
    cli = cli_main(["--config", str(config.parent / "base.yaml"), "--config", str(config),
                    "--data.root", str(folder / "data"), "--seed_everything", str(seed),
                    "--trainer.default_root_dir", str(folder / "run"), "--trainer.logger.init_args.save_dir",
                    str(folder / "run"), "--trainer.max_steps", str(steps), "--trainer.enable_progress_bar",
                    "false"], run=False)
    cli.trainer.fit(cli.model, cli.datamodule)
    checkpoint = folder / "run" / "checkpoints" / "last.ckpt"
    if int(cli.trainer.global_step) != steps or not checkpoint.is_file():
        raise RuntimeError(f"training stopped at step {cli.trainer.global_step} of {steps} ({checkpoint})")
    return checkpoint, {"source": "trained here", "config": str(config), "train_steps": steps,
                        "sequences": sequences, "seed": seed, "train_s": time.perf_counter() - start}


def load(checkpoint: Path):
    """The trained module (EMA weights: the averaging callback saves them as the state dict) and its data."""
    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.data.options import upgrade_settings
    from mamihoi.lightning import HOIDiffusionModule

    module = HOIDiffusionModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    settings = upgrade_settings(saved.get("datamodule_hyper_parameters") or {})  # flat (earlier) or grouped
    if "root" not in settings:
        raise RuntimeError(f"{checkpoint} holds no datamodule settings; train it with the mamihoi CLI or demo")
    root = Path(settings["root"])
    settings["root"] = root if root.is_absolute() else REPO / root
    data = HOIDataModule(**settings)
    data.setup("test")
    data.representation.set_stats(module.normalisation)  # the model's statistics (from its checkpoint)
    return module, data


def batches_of(data, batch_size: int, samples: int, max_batches: int | None) -> list[dict]:
    """The test windows cycled to ``max(samples, test windows)`` samples, rounded up to whole batches."""
    dataset = data.datasets["test"]
    count = math.ceil(max(samples, len(dataset)) / batch_size) * batch_size
    indices = [i % len(dataset) for i in range(count)]
    out = [dataset.__getitems__(indices[i:i + batch_size]) for i in range(0, count, batch_size)]
    return out[:max_batches] if max_batches else out


def run_sampler(module, data, batches: list[dict], sampler: str, steps: int, *, seed: int) -> tuple[float, dict]:
    """Sample every batch once: (seconds spent sampling, metric values)."""
    from mamihoi.diffusion import DiffusionSampler

    config = DiffusionSampler(sampler=sampler, steps=steps, num_train_timesteps=module.objective.num_train_timesteps)
    metrics = module.make_metrics()
    module.sample_seed = seed
    seconds = 0.0
    for index, batch in enumerate(batches):
        start = time.perf_counter()
        x0 = module.sample(batch, config, batch_idx=index, stage="test", guided=True)
        seconds += time.perf_counter() - start
        prediction = module.representation.decode(x0, batch)
        target = module.representation.decode(batch["motion"], batch)
        metrics.update(prediction, target, objects=data.object_library)
    return seconds, {k: float(v) for k, v in metrics.compute().items()}


def ratio(value: float, base: float) -> float:
    if abs(base) < 1e-12:
        return 1.0 if abs(value) < 1e-12 else math.inf
    return value / base


def deviation_row(name: str, pairs: list[tuple[dict, dict]]) -> dict:
    """Median over `pairs` of value / baseline value per goal metric, the largest |ratio - 1| (``max_dev``), the
    metric it comes from and the largest worsening (``worse_by``: CF1 higher is better, the others lower)."""
    row = {"sampler": name, **{k: statistics.median(ratio(v[k], b[k]) for v, b in pairs) for k in GOAL_METRICS}}
    row["max_dev"] = max(abs(row[k] - 1.0) for k in GOAL_METRICS)
    row["worst"] = max(GOAL_METRICS, key=lambda k: abs(row[k] - 1.0)) if row["max_dev"] > 0 else ""
    row["worse_by"] = max(0.0, *(1.0 - row[k] if k == "CF1" else row[k] - 1.0 for k in GOAL_METRICS))
    return row


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt_path", "--ckpt", "--checkpoint", dest="checkpoint", type=Path, default=None,
                        help="checkpoint to sample from (default: train the demo config for --train-steps here)")
    parser.add_argument("--train-steps", type=int, default=600, help="steps of the model trained without --ckpt_path")
    parser.add_argument("--sequences", type=int, default=80, help="synthetic sequences of that model's data")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--samples", type=int, default=64,
                        help="samples per sampler and round (test windows cycled); at least the test split")
    parser.add_argument("--max-batches", type=int, default=None, help="cap the batches (a subset; default: none)")
    parser.add_argument("--repeats", type=int, default=2, help="interleaved rounds (>= 2 gives the noise floor)")
    parser.add_argument("--ddpm-steps", type=int, default=1000, help="steps of the DDPM baseline (paper: 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--full", action="store_true", help="128 samples, 3 rounds")
    args = parser.parse_args()
    if args.full:
        args.repeats, args.samples = max(args.repeats, 3), max(args.samples, 128)
    if args.checkpoint is not None and not args.checkpoint.is_file():
        parser.error(f"--ckpt_path {args.checkpoint}: no such file (omit it to train a model here)")
    if args.train_steps < 1 or args.repeats < 1:
        parser.error("--train-steps and --repeats must be >= 1")
    return args


def main() -> int:
    args = parse_args()
    record = Record("samplers")
    with tempfile.TemporaryDirectory(prefix="mamihoi_bench_samplers_") as work:
        if args.checkpoint is None:
            checkpoint, model_info = train_model(Path(work), args.train_steps, args.sequences, args.seed)
        else:
            checkpoint, model_info = args.checkpoint.resolve(), {"source": "--ckpt_path"}
        model_info["checkpoint"] = str(checkpoint)
        module, data = load(checkpoint)
        batches = batches_of(data, args.batch_size, args.samples, args.max_batches)
        samples = sum(int(b["motion"].shape[0]) for b in batches)
        parameters = sum(p.numel() for p in module.denoiser.parameters())
        print(f"model ({model_info['source']}): {parameters:,} parameters; {len(data.datasets['test'])} test windows "
              f"-> {len(batches)} batch(es) of {args.batch_size} ({samples} samples)", flush=True)

        baseline = f"ddpm-{args.ddpm_steps}"
        configs = {baseline: ("ddpm", args.ddpm_steps), "ddim-50": ("ddim", 50), "dpmpp-10": ("dpmpp", 10),
                   "dpmpp-20": ("dpmpp", 20)}
        metrics: dict[str, list[dict]] = {name: [] for name in configs}

        def timed(name: str) -> float:
            sampler, steps = configs[name]
            seconds, values = run_sampler(module, data, batches, sampler, steps, seed=args.seed + len(metrics[name]))
            metrics[name].append(values)
            print(f"round {len(metrics[name])} {name}: {seconds / samples:.3f} s/sequence", flush=True)
            return seconds / samples

        run_sampler(module, data, batches[:1], "dpmpp", 2, seed=args.seed)  # warm-up (first-call costs)
        fns = {name: (lambda name=name: timed(name)) for name in configs}
        stats = compare(interleaved(fns, repeats=args.repeats, warmup=0, seed=args.seed,
                                    measure=lambda s_per_seq, _: s_per_seq), baseline=baseline)

    rows = [{"sampler": name, "steps": configs[name][1], **timing_columns(stats[name], "s_per_seq", 1.0),
             **{k: statistics.median(m[k] for m in metrics[name]) for k in GOAL_METRICS}} for name in configs]
    deviations = [deviation_row(name, list(zip(metrics[name], metrics[baseline]))) for name in configs]
    if args.repeats >= 2:  # DDPM against itself with the next round's seed
        deviations.append(deviation_row(f"{baseline}, seed r+1 vs r", list(zip(metrics[baseline][1:],
                                                                                metrics[baseline][:-1]))))
    by_name = {row["sampler"]: row for row in deviations}
    best = min(FAST_SOLVERS, key=lambda name: by_name[name]["max_dev"])
    record.table(f"Samplers ({samples} samples of 120 frames per round, batch {args.batch_size}, CPU; "
                 f"{args.repeats} interleaved rounds; metrics are medians over rounds)", rows,
                 ["sampler", "steps", "median_s_per_seq", "IQR_s_per_seq", "range_s_per_seq", "rounds", "ratio",
                  "ratio_IQR", *GOAL_METRICS])
    record.table(f"Metric ratios to {baseline} (median over rounds of the same-seed ratio; max_dev = largest "
                 "|ratio - 1|; worse_by = largest worsening, CF1 higher is better, the others lower)", deviations,
                 ["sampler", *GOAL_METRICS, "max_dev", "worst", "worse_by"])
    source = ("--ckpt_path " + str(checkpoint) if model_info["source"] == "--ckpt_path" else
              f"the demo config trained here for {args.train_steps} steps on {args.sequences} synthetic sequences "
              f"({model_info['train_s']:.0f} s)")
    record.note(f"Model: {source}; {parameters:,} parameters.")
    record.goals = {f"fast_solver_within_5pct_of_{baseline}": goal(
        by_name[best]["max_dev"], "<=", GOAL_TOLERANCE, f"best of {', '.join(FAST_SOLVERS)}: {best}")}
    record.measurements = {"model": model_info, "samples": samples, "test_windows": len(data.datasets["test"]),
                           "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                           "times": stats, "metrics_per_round": metrics}
    record.write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
