"""Samplers on the demo-trained model: seconds per 120-frame sequence at batch 32 and the metrics each achieves.

    make demo        # trains the model this benchmark samples from (outputs/demo/run/checkpoints/last.ckpt)
    .venv/bin/python benchmarks/bench_samplers.py --ckpt outputs/demo/run/checkpoints/last.ckpt [--repeats 3]
        [--max-batches N] [--full]

Samplers: ancestral DDPM with 1000 steps (the paper's protocol, the baseline), DDIM with 50 steps, DPM-Solver++
(2M) with 10 and 20 steps, all through ``HOIDiffusionModule.sample`` (EMA weights from the checkpoint, the
module's guidance settings, the same seeds for every sampler: batch b always starts from the same noise).
Data: the demo's whole synthetic test split (one window per test sequence), cycled to ``--samples`` samples (64)
in batches of 32, so each window is sampled several times (each batch has its own seed). Metrics (Txy, Te, CF1,
FS, Phand and the rest of ``HOIMetrics``, the module's protocol) over every sample; a second DDPM-1000 run with
another seed gives the seed-to-seed noise floor of each metric (and a second DDPM timing). Times: median of
``--repeats`` runs for the few-step solvers, of every DDPM-1000 run for DDPM. Goal: a 10-20 step solver within
5 % of DDPM-1000 on Txy, Te, CF1, FS and Phand. The checkpoint is always given (no search for the newest file,
which could be anyone's short run); exit code 3 when that file does not exist.
"""

from __future__ import annotations

import argparse
import inspect
import math
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table, write_results  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOAL_METRICS = ("Txy_cm", "Te_cm", "CF1", "FS_cm", "Phand_cm")
GOAL_TOLERANCE = 0.05
FAST_SOLVERS = ("dpmpp-10", "dpmpp-20")  # the 10-20 step solvers the goal is about
NO_CHECKPOINT = 3


#: where `make demo` writes its checkpoint (it replaces it on every run)
DEMO_CHECKPOINT = REPO / "outputs" / "demo" / "run" / "checkpoints" / "last.ckpt"


def load(checkpoint: Path):
    """The trained module (EMA weights: the averaging callback saves them as the state dict) and its data."""
    from mamihoi.data.datamodule import HOIDataModule
    from mamihoi.lightning import HOIDiffusionModule

    module = HOIDiffusionModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    saved = torch.load(checkpoint, map_location="cpu", weights_only=False)
    accepted = inspect.signature(HOIDataModule).parameters
    settings = {k: v for k, v in (saved.get("datamodule_hyper_parameters") or {}).items() if k in accepted}
    if not settings:
        raise RuntimeError(f"{checkpoint} holds no datamodule settings; it was not written by `make demo`")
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
    """Sample every batch once: (seconds, metric values)."""
    from mamihoi.diffusion import DiffusionSampler

    config = DiffusionSampler(sampler=sampler, steps=steps, num_train_timesteps=module.objective.num_train_timesteps)
    metrics = module.make_metrics()
    module.hparams.sample_seed = seed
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


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt", "--checkpoint", dest="checkpoint", type=Path, required=True,
                        help=f"checkpoint to sample from (the demo's: {DEMO_CHECKPOINT.relative_to(REPO)})")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--samples", type=int, default=64,
                        help="samples drawn (test windows cycled, each batch its own seed); at least the test split")
    parser.add_argument("--max-batches", type=int, default=None, help="cap the batches (a subset; default: none)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of each few-step solver")
    parser.add_argument("--ddpm-repeats", type=int, default=1, help="timed runs of DDPM-1000")
    parser.add_argument("--no-noise-floor", action="store_true", help="skip the second-seed DDPM-1000 run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--full", action="store_true", help="128 samples, 2 DDPM-1000 repeats")
    args = parser.parse_args()
    if args.full:
        args.ddpm_repeats, args.samples = max(args.ddpm_repeats, 2), max(args.samples, 128)
    return args


def main() -> int:
    args = parse_args()
    checkpoint = args.checkpoint
    if not checkpoint.is_file():
        print(f"bench_samplers: no checkpoint at {checkpoint}. Run `make demo` first: it trains the small model "
              f"this benchmark samples from ({DEMO_CHECKPOINT.relative_to(REPO)}).")
        return NO_CHECKPOINT
    module, data = load(checkpoint)
    batches = batches_of(data, args.batch_size, args.samples, args.max_batches)
    samples = sum(int(b["motion"].shape[0]) for b in batches)
    print(f"checkpoint {checkpoint.relative_to(REPO) if checkpoint.is_relative_to(REPO) else checkpoint}: "
          f"{sum(p.numel() for p in module.denoiser.parameters()):,} parameters; {len(data.datasets['test'])} "
          f"test windows -> {len(batches)} batch(es) of {args.batch_size} ({samples} samples)", flush=True)

    configs = [("ddpm-1000", "ddpm", 1000, args.ddpm_repeats), ("ddim-50", "ddim", 50, args.repeats),
               ("dpmpp-10", "dpmpp", 10, args.repeats), ("dpmpp-20", "dpmpp", 20, args.repeats)]
    rows, values, ddpm_times = [], {}, []
    for name, sampler, steps, repeats in configs:
        times = []
        for _ in range(max(1, repeats)):
            seconds, metrics = run_sampler(module, data, batches, sampler, steps, seed=args.seed)
            times.append(seconds / samples)
        values[name] = metrics
        ddpm_times += times if sampler == "ddpm" else []
        median = statistics.median(times)
        rows.append({"sampler": name, "steps": steps, "s_per_seq": median, "repeats": len(times),
                     "spread": (max(times) - min(times)) / median, **{k: metrics[k] for k in GOAL_METRICS}})
        print(f"{name}: {median:.3f} s/sequence", flush=True)
    if not args.no_noise_floor:
        seconds, values["ddpm-1000 seed+1"] = run_sampler(module, data, batches, "ddpm", 1000, seed=args.seed + 1)
        rows.append({"sampler": "ddpm-1000 seed+1", "steps": 1000, "s_per_seq": seconds / samples, "repeats": 1,
                     "spread": 0.0, **{k: values["ddpm-1000 seed+1"][k] for k in GOAL_METRICS}})
        ddpm_times.append(seconds / samples)  # the same sampler: one more timing of DDPM-1000
        median = statistics.median(ddpm_times)
        rows[0].update(s_per_seq=median, repeats=len(ddpm_times), spread=(max(ddpm_times) - min(ddpm_times)) / median)

    base = rows[0]
    ratio_rows, deviation = [], {}
    for row in rows:
        entry = {"sampler": row["sampler"], "time": row["s_per_seq"] / base["s_per_seq"]}
        entry.update({k: ratio(row[k], base[k]) for k in GOAL_METRICS})
        entry["max_dev"] = max(abs(entry[k] - 1.0) for k in GOAL_METRICS)
        entry["worst"] = max(GOAL_METRICS, key=lambda k: abs(entry[k] - 1.0)) if entry["max_dev"] > 0 else ""
        # one-sided: how much worse than DDPM-1000 on the worst metric (CF1 higher is better, the rest lower)
        entry["worse_by"] = max(0.0, *(1.0 - entry[k] if k == "CF1" else entry[k] - 1.0 for k in GOAL_METRICS))
        deviation[row["sampler"]] = entry["max_dev"]
        ratio_rows.append(entry)
    best = min(FAST_SOLVERS, key=lambda name: deviation[name])
    goals = {"fast_solver_within_5pct_of_ddpm1000": {
        "value": deviation[best], "goal": f"<= {GOAL_TOLERANCE} (best of {', '.join(FAST_SOLVERS)}: {best})",
        "met": deviation[best] <= GOAL_TOLERANCE}}

    print(f"\n## Samplers on the demo model ({samples} samples of 120 frames, batch {args.batch_size}, CPU)\n")
    print(markdown_table(rows, ["sampler", "steps", "s_per_seq", "spread", "repeats", *GOAL_METRICS]))
    print("\n## Ratios to DDPM-1000 (time and each metric; max_dev = largest |ratio - 1| over the metrics; "
          "worse_by = largest worsening, CF1 higher is better, the others lower)\n")
    print(markdown_table(ratio_rows, ["sampler", "time", *GOAL_METRICS, "max_dev", "worst", "worse_by"]))
    if "ddpm-1000 seed+1" in deviation:
        print(f"\nnoise floor: DDPM-1000 with another seed differs from itself by up to "
              f"{100 * deviation['ddpm-1000 seed+1']:.1f} % on these metrics with {samples} samples.")
    print("\n## Goals\n")
    print(markdown_table([{"name": k, **v} for k, v in goals.items()], ["name", "value", "goal", "met"]))
    path = write_results("samplers", {
        "checkpoint": str(checkpoint), "samples": samples, "test_windows": len(data.datasets["test"]),
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "rows": rows, "ratios": ratio_rows, "metrics": values, "goals": goals})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
