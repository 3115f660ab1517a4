"""Cost of the adapters' input checks (finite hint / geometry) in a sampling loop, checks on against off.

    .venv/bin/python benchmarks/bench_adapter_checks.py [--steps 20] [--repeats 5] [--device cpu|cuda]

A sequence-first ``nn.TransformerEncoder`` denoiser with a time token (MDM style; the paper's sizes by default:
dim 512, 4 layers, 4 heads, T = 120 frames, batch 1) with a KHA and a dense GAPA (``--tokens`` geometry tokens)
attached by hooks. One "step" is one denoiser call under ``torch.no_grad()``, as in a sampler. Each check is
``bool(torch.isfinite(x).all())``: a host sync per adapter call (two per step here), which is why they are off
by default; ``with debug_checks():`` turns them on. The two modes are timed interleaved in one process
(``--repeats`` rounds of one loop of ``--steps`` steps each, random order per round); the cost of the checks is
the median of the per-round ratios on / off. Writes a run record (``_results.Record``).
"""

from __future__ import annotations

import argparse
import math

import torch
from torch import Tensor, nn

from _common import compare, interleaved, timing_columns
from _results import Record

from mamihoi.adapters import GAPA, KHA, debug_checks


class Denoiser(nn.Module):
    """x [B, T, feat], t [B] -> [B, T, feat]; tokens [1 + T, B, dim] through an nn.TransformerEncoder."""

    def __init__(self, feat: int, dim: int, heads: int, layers: int) -> None:
        super().__init__()
        self.dim = dim
        self.inp = nn.Linear(feat, dim)
        self.time = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=2 * dim, dropout=0.1)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(dim, feat)

    def forward(self, x: Tensor, t: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=x.device) / half)
        angles = t.float()[:, None] * freqs[None]
        time_token = self.time(torch.cat([angles.sin(), angles.cos()], dim=-1))[None]
        tokens = self.encoder(torch.cat([time_token, self.inp(x).transpose(0, 1)], dim=0))
        return self.out(tokens[1:]).transpose(0, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dim", type=int, default=512)
    parser.add_argument("--layers", type=int, default=4)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--tokens", type=int, default=64, help="GAPA geometry tokens")
    args = parser.parse_args()
    record = Record("adapter_checks")
    device = torch.device(args.device)
    torch.manual_seed(0)
    feat, hint_dim, geometry_dim = 12, 24, 256
    model = Denoiser(feat, args.dim, 4, args.layers)
    kha = KHA.from_blocks(model.encoder.layers, hint_dim=hint_dim)
    gapa = GAPA(args.dim, geometry_dim, heads=4, dim_head=64)
    kha.attach(model.encoder.layers, layout="tbd", prefix_tokens=1)
    gapa.attach(model.encoder.layers, layout="tbd", prefix_tokens=1)
    model.to(device).eval()  # the adapters are registered in the model: they follow
    x = torch.randn(args.batch, args.frames, feat, device=device)
    hint = torch.randn(args.batch, args.frames, hint_dim, device=device)
    geometry = torch.randn(args.batch, args.tokens, geometry_dim, device=device)

    def sample() -> None:
        state = x
        with torch.no_grad(), kha.condition(hint), gapa.condition(geometry):
            for step in range(args.steps):
                t = torch.full((args.batch,), args.steps - step, device=device)
                state = model(state, t)
        if device.type == "cuda":
            torch.cuda.synchronize()

    def checks_on() -> None:
        with debug_checks():
            sample()

    off = "checks off (default)"
    stats = compare(interleaved({"checks on": checks_on, off: sample}, repeats=args.repeats), baseline=off)
    rows = [{"mode": name, **timing_columns(s, "s", 1.0), "steps_per_s": args.steps / s["median"]}
            for name, s in stats.items()]
    record.table(f"Sampling loop with the adapters' input checks on vs off (device {device}, dim {args.dim}, "
                 f"{args.layers} layers, T={args.frames}, B={args.batch}, K={args.tokens}; {args.steps} steps per "
                 f"loop, {args.repeats} interleaved rounds)", rows,
                 ["mode", "median_s", "IQR_s", "range_s", "rounds", "ratio", "ratio_IQR", "steps_per_s"])
    record.note(f"cost of the checks: {100 * (stats['checks on']['ratio']['median'] - 1):+.1f} % loop time "
                "(median of the per-round ratios).")
    record.measurements = {"config": vars(args), "stats": stats}
    record.write()


if __name__ == "__main__":
    main()
