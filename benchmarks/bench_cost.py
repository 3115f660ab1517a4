"""Paper Table 7 on this CPU: parameters, peak memory, per-step latency and FLOP ratios of each configuration.

    .venv/bin/python benchmarks/bench_cost.py [--repeats 5] [--frames 120]

Per configuration (baseline, +GAPA, +KHA, full, dense GAPA at the paper's sizes): parameters; peak memory of one
denoising step at batch 1 (a fresh subprocess each, peak RSS minus the RSS before the model was built); latency of
one denoising step (eval, no grad) at batch 1 and 32 with its ratio to the baseline, next to the ratio of FLOP
counts (torch.utils.flop_counter). Then the achieved GFLOP/s of a training step (forward, backward, Adam) against
this CPU's fp32 matmul rate. Every comparison is interleaved (``_common.interleaved``): the five configurations
in random order per round at each batch size, and the matmul with both training steps; ratios are medians of the
per-round ratios. Goals: full/baseline latency ratio within a factor 1.1 of the FLOP ratio, either way (a time
ratio far below the FLOP ratio is noise, not a win); training step at >= 50 % of the matmul rate. A
torch.profiler table is printed where a goal is missed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import torch
from torch.utils.flop_counter import FlopCounterMode

from _common import compare, goal, interleaved, matmul_fn, peak_growth_mb, timing_columns
from _results import Record

from mamihoi.models import MaMiHOI

VARIANTS = {"baseline": "CHOIS (baseline)", "no_kha": "+ GAPA", "no_gapa": "+ KHA", "full": "MaMi-HOI",
            "dense": "MaMi-HOI, dense GAPA"}


def make_inputs(model: MaMiHOI, batch: int, frames: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, dict]:
    gen = torch.Generator().manual_seed(seed)
    dim = model.feature_dim
    conditions = {
        "waypoints": torch.randn(batch, frames, dim, generator=gen),
        "waypoint_mask": torch.rand(batch, frames, dim, generator=gen) < 0.05,
        "bps": torch.randn(batch, model.bps_points, 3, generator=gen) * 0.2,
        "bps_centre": torch.randn(batch, 3, generator=gen),
        "text_embedding": torch.randn(batch, model.text_dim, generator=gen),
        "mask": torch.ones(batch, frames, dtype=torch.bool),
    }
    x_t = torch.randn(batch, frames, dim, generator=gen)
    timesteps = torch.randint(0, 1000, (batch,), generator=gen)
    return x_t, timesteps, conditions


def flops_of(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def step_fn(model: MaMiHOI, batch: int, frames: int):
    x_t, t, conditions = make_inputs(model, batch, frames)

    def run() -> None:
        with torch.no_grad():
            model(x_t, t, conditions)

    return run


def train_step_fn(model: MaMiHOI, batch: int, frames: int):
    x_t, t, conditions = make_inputs(model, batch, frames)
    target = torch.randn_like(x_t)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=2e-4)

    def run() -> None:
        optimiser.zero_grad(set_to_none=True)
        loss = (model(x_t, t, conditions) - target).abs().mean()
        loss.backward()
        optimiser.step()

    return run


def measure_memory(variant: str, frames: int) -> float:
    """Child-process entry: peak RSS growth (MiB) from building the model and running one step at batch 1."""

    def build_and_step() -> None:
        model = MaMiHOI.paper(variant).eval()
        step_fn(model, 1, frames)()

    return peak_growth_mb(build_and_step)


def profile_table(fn, rows: int = 12) -> str:
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        fn()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 32], help="batch sizes of the step latency")
    parser.add_argument("--train-batch", type=int, default=32, help="batch size of the training step")
    parser.add_argument("--no-memory", action="store_true", help="skip the per-configuration memory subprocesses")
    parser.add_argument("--no-profile", action="store_true", help="no profiler tables where a goal is missed")
    parser.add_argument("--measure-memory", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.manual_seed(0)
    if args.measure_memory:
        print(json.dumps({"peak_mb": measure_memory(args.measure_memory, args.frames)}))
        return
    record = Record("cost")

    models, sizes = {}, []
    for variant, label in VARIANTS.items():
        models[variant] = MaMiHOI.paper(variant).eval()
        sizes.append({"label": label, "params_M": models[variant].parameter_counts()["total"] / 1e6})
        if not args.no_memory:
            child = subprocess.run([sys.executable, __file__, "--measure-memory", variant, "--frames",
                                    str(args.frames)], capture_output=True, text=True, check=True)
            sizes[-1]["peak_mem_MB"] = json.loads(child.stdout.strip().splitlines()[-1])["peak_mb"]
    record.table(f"Parameters and peak memory of one denoising step at batch 1 ({args.frames} frames)", sizes,
                 ["label", "params_M", "peak_mem_MB"])

    goals, profiles = {}, {}
    for batch in args.batches:
        fns = {variant: step_fn(model, batch, args.frames) for variant, model in models.items()}
        flops = {variant: flops_of(fn) for variant, fn in fns.items()}
        stats = compare(interleaved(fns, repeats=args.repeats, warmup=1), baseline="baseline")
        rows = [{"label": VARIANTS[v], **timing_columns(stats[v]), "flop_ratio": flops[v] / flops["baseline"]}
                for v in VARIANTS]
        record.table(f"One denoising step at batch {batch} (eval, no grad; {args.repeats} interleaved rounds)",
                     rows, ["label", "median_ms", "IQR_ms", "range_ms", "rounds", "ratio", "ratio_IQR", "flop_ratio"])
        record.measurements[f"step_b{batch}"] = {"flops": flops, "stats": stats}
        excess = stats["full"]["ratio"]["median"] / (flops["full"] / flops["baseline"])
        goals[f"latency_vs_flops_b{batch}"] = goal(excess, "within", 1.1, "full/baseline time ratio / FLOP ratio")
        if not goals[f"latency_vs_flops_b{batch}"]["met"] and not args.no_profile:
            profiles[f"step_full_b{batch}"] = profile_table(fns["full"])
    del models

    matmul, matmul_flops = matmul_fn()
    train_fns = {variant: train_step_fn(MaMiHOI.paper(variant).train(), args.train_batch, args.frames)
                 for variant in ("baseline", "full")}
    train_flops = {variant: flops_of(fn) for variant, fn in train_fns.items()}
    stats = compare(interleaved({"matmul": matmul, **train_fns}, repeats=max(3, args.repeats), warmup=1),
                    baseline="matmul")
    matmul_rate = matmul_flops / stats["matmul"]["median"] / 1e9
    training = []
    for variant, fn in train_fns.items():
        # per round: (train FLOP/s) / (matmul FLOP/s) = (matmul s / train s) * train FLOPs / matmul FLOPs
        share = train_flops[variant] / matmul_flops
        fraction = {k: ([v * share for v in x] if isinstance(x, list) else x * share)
                    for k, x in stats[variant]["speedup"].items() if k in ("median", "IQR", "range")}
        training.append({"variant": variant, **timing_columns(stats[variant], "s", 1.0),
                         "GFLOP_per_step": train_flops[variant] / 1e9,
                         "GFLOP_s": train_flops[variant] / stats[variant]["median"] / 1e9,
                         "fraction_of_matmul": fraction["median"], "fraction_IQR": fraction["IQR"]})
        goals[f"train_{variant}_matmul_fraction"] = goal(fraction["median"], ">=", 0.5)
        if not goals[f"train_{variant}_matmul_fraction"]["met"] and not args.no_profile:
            profiles[f"train_{variant}"] = profile_table(fn)
    record.table(f"Training step at batch {args.train_batch} (forward, backward, Adam) vs a 2048^2 fp32 matmul interleaved with it "
                 f"({matmul_rate:.1f} GFLOP/s median)", training,
                 ["variant", "median_s", "IQR_s", "range_s", "rounds", "GFLOP_per_step", "GFLOP_s",
                  "fraction_of_matmul", "fraction_IQR"])
    record.measurements["training"] = {"flops": train_flops, "matmul_flops": matmul_flops, "stats": stats}
    for name, table in profiles.items():
        record.note(f"Profile {name} (goal missed):\n\n```text\n{table}\n```")
    record.goals = goals
    record.measurements["config"] = vars(args)
    record.write()


if __name__ == "__main__":
    main()
