"""Paper Table 7 on this CPU: parameters, peak memory, per-step latency and FLOP ratios of each configuration.

    .venv/bin/python benchmarks/bench_cost.py [--repeats 5] [--frames 120]

Per configuration (baseline, +GAPA, +KHA, full, dense GAPA at the paper's sizes): parameters; peak memory of one
denoising step at batch 1 (a fresh subprocess each, peak RSS minus the RSS before the model was built); latency of
one denoising step (eval, no grad) at batch 1 and 32 with its ratio to the baseline, next to the ratio of FLOP
counts (torch.utils.flop_counter). Then the achieved GFLOP/s of a training step (forward, backward, Adam) against
this CPU's fp32 matmul rate measured in the same run. Goals: full/baseline latency within 1.1x of the FLOP ratio;
training step at >= 50 % of the matmul rate. A torch.profiler table is printed where a goal is missed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table, matmul_gflops, peak_growth_mb, timeit, write_results  # noqa: E402

from mamihoi.models import MaMiHOI  # noqa: E402

VARIANTS = {"baseline": "CHOIS (baseline)", "no_kha": "+ GAPA", "no_gapa": "+ KHA", "full": "MaMi-HOI",
            "dense": "MaMi-HOI, dense GAPA"}


def make_inputs(model: MaMiHOI, batch: int, frames: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, dict]:
    gen = torch.Generator().manual_seed(seed)
    dim = model.feature_dim
    conditions = {
        "cond": torch.randn(batch, frames, dim, generator=gen),
        "cond_mask": torch.rand(batch, frames, dim, generator=gen) < 0.05,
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
    x_t, t, cond = make_inputs(model, batch, frames)

    def run() -> None:
        with torch.no_grad():
            model(x_t, t, cond)

    return run


def train_step_fn(model: MaMiHOI, batch: int, frames: int):
    x_t, t, cond = make_inputs(model, batch, frames)
    target = torch.randn_like(x_t)
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=2e-4)

    def run() -> None:
        optimiser.zero_grad(set_to_none=True)
        loss = (model(x_t, t, cond) - target).abs().mean()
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
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--measure-memory", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.manual_seed(0)
    if args.measure_memory:
        print(json.dumps({"peak_mb": measure_memory(args.measure_memory, args.frames)}))
        return

    rows, profiles = [], {}
    for variant, label in VARIANTS.items():
        model = MaMiHOI.paper(variant).eval()
        counts = model.parameter_counts()
        child = subprocess.run([sys.executable, __file__, "--measure-memory", variant, "--frames", str(args.frames)],
                               capture_output=True, text=True, check=True)
        row = {"variant": variant, "label": label, "params_M": counts["total"] / 1e6,
               "peak_mem_MB": json.loads(child.stdout.strip().splitlines()[-1])["peak_mb"]}
        for batch in (1, 32):
            fn = step_fn(model, batch, args.frames)
            row[f"flops_b{batch}"] = flops_of(fn)
            row[f"latency_b{batch}"] = timeit(fn, repeats=args.repeats)
        rows.append(row)
        print(f"measured {variant}", flush=True)

    base = rows[0]
    for row in rows:
        for batch in (1, 32):
            row[f"ms_b{batch}"] = row[f"latency_b{batch}"]["median_s"] * 1e3
            row[f"spread_b{batch}"] = row[f"latency_b{batch}"]["spread"]
            row[f"time_ratio_b{batch}"] = row[f"latency_b{batch}"]["median_s"] / base[f"latency_b{batch}"]["median_s"]
            row[f"flop_ratio_b{batch}"] = row[f"flops_b{batch}"] / base[f"flops_b{batch}"]

    matmul = matmul_gflops()
    training = []
    for variant in ("baseline", "full"):
        model = MaMiHOI.paper(variant).train()
        fn = train_step_fn(model, 32, args.frames)
        flops = flops_of(fn)
        timing = timeit(fn, repeats=max(3, args.repeats // 2))
        gflops = flops / timing["median_s"] / 1e9
        training.append({"variant": variant, "step_s": timing["median_s"], "spread": timing["spread"],
                         "GFLOP_per_step": flops / 1e9, "GFLOP_s": gflops, "fraction_of_matmul": gflops / matmul})
        if gflops / matmul < 0.5:
            profiles[f"train_{variant}"] = profile_table(fn)

    full = next(row for row in rows if row["variant"] == "full")
    goals = {}
    for batch in (1, 32):
        excess = full[f"time_ratio_b{batch}"] / full[f"flop_ratio_b{batch}"]
        goals[f"latency_vs_flops_b{batch}"] = {"value": excess, "goal": "<= 1.1", "met": excess <= 1.1}
        if excess > 1.1:
            profiles[f"step_full_b{batch}"] = profile_table(step_fn(MaMiHOI.paper("full").eval(), batch, args.frames))
    for entry in training:
        goals[f"train_{entry['variant']}_matmul_fraction"] = {"value": entry["fraction_of_matmul"], "goal": ">= 0.5",
                                                             "met": entry["fraction_of_matmul"] >= 0.5}

    columns = ["label", "params_M", "peak_mem_MB", "ms_b1", "spread_b1", "time_ratio_b1", "flop_ratio_b1",
               "ms_b32", "spread_b32", "time_ratio_b32", "flop_ratio_b32"]
    print(f"\n## Cost per configuration ({args.frames} frames, one denoising step, median of {args.repeats})\n")
    print(markdown_table(rows, columns))
    print(f"\n## Training step at batch 32 vs fp32 matmul rate ({matmul:.1f} GFLOP/s measured now)\n")
    print(markdown_table(training, ["variant", "step_s", "spread", "GFLOP_per_step", "GFLOP_s", "fraction_of_matmul"]))
    print("\n## Goals\n")
    print(markdown_table([{"name": k, **v} for k, v in goals.items()], ["name", "value", "goal", "met"]))
    for name, table in profiles.items():
        print(f"\n## Profile: {name} (goal missed)\n\n```text\n{table}\n```")
    for row in rows:
        row.pop("latency_b1"), row.pop("latency_b32")
    path = write_results("cost", {"frames": args.frames, "repeats": args.repeats, "matmul_GFLOP_s": matmul,
                                  "configurations": rows, "training": training, "goals": goals, "profiles": profiles})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
