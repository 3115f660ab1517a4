"""GAPA in dense mode: forward + backward time and peak memory against a naive GAPA and plain SDPA attention.

    .venv/bin/python benchmarks/bench_gapa.py [--tokens 1 64 256 1024] [--repeats 5] [--compile] [--full]

Shapes: B=8 motion sequences of T=120 frames, dim 512, K geometry tokens of 256 features, 4 heads of 64.
Three implementations share one set of weights (one ``mamihoi.adapters.GAPA``):

- ``gapa``: the library module (psi factored as W1 P_i - W1 P_j, W2 after the weighted sum, chunked over T and
  activation-checkpointed, so no [B, heads, T, K, d] tensor exists);
- ``naive``: Eq. 4-5 written literally here: delta [B, heads, T, K, 3] -> psi [B, heads, T, K, d_head] ->
  sum_j a_ij (V_j + psi_ij). Skipped (with a note) when its estimated memory exceeds ``--naive-max-gb``; where it
  runs, its output is checked against the library's;
- ``sdpa``: the same LayerNorm and q/k/v/out projections with ``F.scaled_dot_product_attention`` and a residual:
  the cost of plain cross-attention of the same shapes.

``--compile`` adds ``gapa+compile`` (``torch.compile`` of the module, inductor on the CPU). Times: ``--repeats``
interleaved rounds of one fwd+bwd pass of every implementation (random order per round), median, IQR and range;
the ratio to ``sdpa`` is the median of the per-round ratios; peak memory is the peak RSS
growth of one fwd+bwd pass in a fresh subprocess per case. Goal: gapa within 3x of sdpa at K = 1024; when it is
missed, a torch.profiler table of gapa at the largest K is printed, with the FLOPs and bytes of the psi term.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time

import torch
import torch.nn.functional as F
from torch import Tensor

from _common import compare, goal, interleaved, peak_growth_mb, timing_columns
from _results import Record

from mamihoi.adapters import GAPA

GOAL_RATIO = 3.0
IMPLEMENTATIONS = ("sdpa", "gapa", "naive")


def build(args: argparse.Namespace, tokens: int, seed: int = 0) -> tuple[GAPA, Tensor, Tensor, Tensor]:
    """A GAPA with a random (non-zero) output layer, and inputs: motion, geometry, output cotangent."""
    torch.manual_seed(seed)
    gapa = GAPA(args.dim, args.geometry_dim, heads=args.heads, dim_head=args.dim_head)
    torch.nn.init.normal_(gapa.to_out.weight, std=0.02)  # the zero init would make the benchmark degenerate
    gen = torch.Generator().manual_seed(seed)
    motion = torch.randn(args.batch, args.frames, args.dim, generator=gen).requires_grad_(True)
    geometry = torch.randn(args.batch, tokens, args.geometry_dim, generator=gen).requires_grad_(True)
    cotangent = torch.randn(args.batch, args.frames, args.dim, generator=gen)
    return gapa, motion, geometry, cotangent


def _projections(gapa: GAPA, motion: Tensor, geometry: Tensor) -> tuple[Tensor, ...]:
    b, t, _ = motion.shape
    k_tokens = geometry.shape[1]
    h, dh, c = gapa.heads, gapa.dim_head, gapa.coord_dim
    normed = gapa.motion_norm(motion)
    q = gapa.to_q(normed).view(b, t, h, dh).transpose(1, 2)
    k = gapa.to_k(geometry).view(b, k_tokens, h, dh).transpose(1, 2)
    v = gapa.to_v(geometry).view(b, k_tokens, h, dh).transpose(1, 2)
    p_mot = gapa.phi_motion(normed).view(b, t, h, c).transpose(1, 2)
    p_obj = gapa.phi_object(geometry).view(b, k_tokens, h, c).transpose(1, 2)
    return q, k, v, p_mot, p_obj


def naive_gapa(gapa: GAPA, motion: Tensor, geometry: Tensor) -> Tensor:
    """Eq. 4-5 literally, materialising delta [B,h,T,K,3], psi's hidden [B,h,T,K,H] and psi [B,h,T,K,dh]."""
    q, k, v, p_mot, p_obj = _projections(gapa, motion, geometry)
    delta = p_mot.unsqueeze(-2) - p_obj.unsqueeze(-3)  # [B, h, T, K, c]
    logits = q @ k.transpose(-1, -2) / math.sqrt(gapa.dim_head) - gapa.gamma * delta.square().sum(-1)
    attention = logits.softmax(dim=-1)  # [B, h, T, K]
    psi = gapa.psi_out(torch.relu(gapa.psi_in(delta)))  # [B, h, T, K, dh]
    context = (attention.unsqueeze(-1) * (v.unsqueeze(-3) + psi)).sum(-2)  # [B, h, T, dh]
    b, t, _ = motion.shape
    return motion + gapa.to_out(context.transpose(1, 2).reshape(b, t, -1))


def sdpa_attention(gapa: GAPA, motion: Tensor, geometry: Tensor) -> Tensor:
    """Plain cross-attention with GAPA's LayerNorm and q/k/v/out projections (no distance term, no psi)."""
    q, k, v, _, _ = _projections(gapa, motion, geometry)
    context = F.scaled_dot_product_attention(q, k, v)
    b, t, _ = motion.shape
    return motion + gapa.to_out(context.transpose(1, 2).reshape(b, t, -1))


def forward_fn(name: str, gapa: GAPA):
    if name == "gapa":
        return gapa
    if name == "gapa+compile":
        return torch.compile(gapa)
    if name == "naive":
        return lambda m, g: naive_gapa(gapa, m, g)
    if name == "sdpa":
        return lambda m, g: sdpa_attention(gapa, m, g)
    raise ValueError(f"unknown implementation {name!r}")


def step_fn(name: str, gapa: GAPA, motion: Tensor, geometry: Tensor, cotangent: Tensor, forward=None):
    forward = forward_fn(name, gapa) if forward is None else forward

    def run() -> None:
        gapa.zero_grad(set_to_none=True)
        motion.grad = geometry.grad = None
        forward(motion, geometry).backward(cotangent)

    return run


def naive_bytes(args: argparse.Namespace, tokens: int) -> float:
    """Estimated live bytes of the naive fwd+bwd: delta, psi hidden (pre/post ReLU), psi, V+psi and grads."""
    rows = args.batch * args.heads * args.frames * tokens
    return 4.0 * rows * (args.coord_dim + 2 * args.psi_hidden + 3 * args.dim_head) * 1.5


def psi_cost(args: argparse.Namespace, tokens: int) -> dict[str, float]:
    """Analytic work of the psi term vs the attention matmuls, forward and backward (see the README)."""
    rows = args.batch * args.heads * args.frames * tokens
    hidden = rows * args.psi_hidden  # elements of the [B, h, T, K, H] intermediate
    # Passes over the fp32 [B, h, T, K, H] intermediate in eager mode: forward = subtract (write), ReLU in place
    # (read + write), weighted sum (read) = 4; backward = the checkpointed recompute (4) + grad of the hidden
    # (write), ReLU backward (2 reads + write), the neg of SubBackward (read + write), the sums over K and over T
    # (2 reads), grad of the weights (read) = 9 more.
    passes = 4 + 4 + 9
    return {
        "psi_elements": hidden,
        # flops per element: fwd 3 (sub, relu, mul-add), recompute 3, bwd ~6 (relu mask, 3 products, 2 sums)
        "psi_GFLOP_fwd_bwd": 12 * hidden / 1e9,
        "psi_passes": passes,
        "psi_GB_moved_fwd_bwd": 4.0 * hidden * passes / 1e9,
        "attention_GFLOP_fwd_bwd": 3 * 4 * rows * args.dim_head / 1e9,  # QK^T and AV, fwd + 2x bwd
    }


def measure_memory(args: argparse.Namespace, name: str, tokens: int) -> float:
    """Child-process entry: peak RSS growth (MiB) of one fwd+bwd pass (model and inputs built before)."""
    gapa, motion, geometry, cotangent = build(args, tokens)
    run = step_fn(name, gapa, motion, geometry, cotangent)
    if name == "gapa+compile":
        run()  # compilation is not part of the pass
    return peak_growth_mb(run)


def child_memory(args: argparse.Namespace, name: str, tokens: int) -> float | str:
    command = [sys.executable, __file__, "--measure-memory", name, "--tokens", str(tokens),
               "--batch", str(args.batch), "--frames", str(args.frames), "--dim", str(args.dim),
               "--geometry-dim", str(args.geometry_dim), "--heads", str(args.heads), "--dim-head", str(args.dim_head)]
    child = subprocess.run(command, capture_output=True, text=True)
    if child.returncode != 0:
        return f"failed: {child.stderr.strip().splitlines()[-1] if child.stderr.strip() else child.returncode}"
    return json.loads(child.stdout.strip().splitlines()[-1])["peak_mb"]


def profile_table(run, rows: int = 14) -> str:
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        run()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def compiled_error(compiled, gapa: GAPA, motion: Tensor, geometry: Tensor) -> float:
    """Largest |compiled - eager| on the outputs (grad mode on, so the compiled training graph is reused)."""
    return float((compiled(motion, geometry) - gapa(motion, geometry)).detach().abs().max())


def check_naive(args: argparse.Namespace, tokens: int) -> float:
    """Largest |naive - gapa| on the outputs (the benchmark's naive version must compute the same thing)."""
    gapa, motion, geometry, _ = build(args, tokens)
    with torch.no_grad():
        return float((naive_gapa(gapa, motion, geometry) - gapa(motion, geometry)).abs().max())


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tokens", type=int, nargs="+", default=[1, 64, 256, 1024])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--dim", type=int, default=512)
    parser.add_argument("--geometry-dim", type=int, default=256)
    parser.add_argument("--heads", type=int, default=4)
    parser.add_argument("--dim-head", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--naive-max-gb", type=float, default=4.0, help="skip the naive version above this")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile(GAPA) (inductor)")
    parser.add_argument("--compile-min-tokens", type=int, default=256, help="compile only for K >= this")
    parser.add_argument("--full", action="store_true", help="allow the naive version up to 12 GB")
    parser.add_argument("--no-memory", action="store_true", help="skip the per-case memory subprocesses")
    parser.add_argument("--measure-memory", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.coord_dim, args.psi_hidden = 3, 128  # GAPA's defaults (the paper's 3-D latent space, hidden 128)
    if args.full:
        args.naive_max_gb = max(args.naive_max_gb, 12.0)
    return args


def main() -> None:
    args = parse_args()
    if args.measure_memory:
        print(json.dumps({"peak_mb": measure_memory(args, args.measure_memory, args.tokens[0])}))
        return
    record = Record("gapa")
    names = list(IMPLEMENTATIONS) + (["gapa+compile"] if args.compile else [])
    check_tokens = 64  # small enough for the naive version anywhere
    max_error = check_naive(args, check_tokens)
    print(f"naive vs library GAPA at K={check_tokens}: max |difference| {max_error:.2e}", flush=True)
    if max_error > 1e-4:
        raise RuntimeError(f"the naive GAPA disagrees with the library's ({max_error:.2e}): the benchmark is wrong")

    rows, notes, profiles, compile_info, timing_samples = [], [], {}, {}, {}
    for tokens in args.tokens:
        runs, rows_here = {}, {}
        for name in names:
            row = {"K": tokens, "implementation": name}
            if name == "gapa+compile" and tokens < args.compile_min_tokens:
                continue
            rows_here[name] = row
            if name == "naive" and naive_bytes(args, tokens) > args.naive_max_gb * 2**30:
                row["note"] = f"skipped: ~{naive_bytes(args, tokens) / 2**30:.1f} GB > --naive-max-gb"
                notes.append(f"naive at K={tokens} skipped (estimated {naive_bytes(args, tokens) / 2**30:.1f} GB)")
                continue
            gapa, motion, geometry, cotangent = build(args, tokens)
            forward = forward_fn(name, gapa)
            run = step_fn(name, gapa, motion, geometry, cotangent, forward)
            if name == "gapa+compile":
                start = time.perf_counter()
                try:
                    run()
                except Exception as exc:  # report, do not hide: the compile path is optional
                    row["note"] = f"compile failed: {type(exc).__name__}: {str(exc).splitlines()[0][:120]}"
                    compile_info[str(tokens)] = {"ok": False, "error": row["note"]}
                    continue
                compile_info[str(tokens)] = {"ok": True, "compile_s": time.perf_counter() - start,
                                             "max_abs_diff_vs_eager": compiled_error(forward, gapa, motion, geometry)}
            runs[name] = run
        timings = compare(interleaved(runs, repeats=args.repeats, warmup=1, seed=tokens), baseline="sdpa")
        timing_samples[str(tokens)] = timings
        for name, row in rows_here.items():
            if name in timings:
                row.update(timing_columns(timings[name]))
                if not args.no_memory:
                    row["peak_MB"] = child_memory(args, name, tokens)
                print(f"K={tokens} {name}: {row['median_ms']:.1f} ms (x{row['ratio']:.2f} sdpa)", flush=True)
            rows.append(row)
        del runs

    largest = max(args.tokens)
    at_largest = {r["implementation"]: r for r in rows if r["K"] == largest and "ratio" in r}
    ratio = at_largest["gapa"]["ratio"]
    goals = {f"gapa_vs_sdpa_K{largest}": goal(ratio, "<=", GOAL_RATIO)}
    if "gapa+compile" in at_largest:
        goals[f"gapa_compiled_vs_sdpa_K{largest}"] = goal(at_largest["gapa+compile"]["ratio"], "<=", GOAL_RATIO)
    cost = psi_cost(args, largest)
    if ratio > GOAL_RATIO:
        gapa, motion, geometry, cotangent = build(args, largest)
        profiles[f"gapa_K{largest}"] = profile_table(step_fn("gapa", gapa, motion, geometry, cotangent))

    record.table(f"GAPA dense: forward + backward (B={args.batch}, T={args.frames}, dim={args.dim}, "
                 f"geometry_dim={args.geometry_dim}, {args.heads} heads x {args.dim_head}; {args.repeats} interleaved "
                 "rounds, ratio to sdpa per round)", rows,
                 ["K", "implementation", "median_ms", "IQR_ms", "range_ms", "rounds", "ratio", "ratio_IQR", "peak_MB",
                  "note"])
    record.note(f"naive vs library at K={check_tokens}: max |difference| {max_error:.1e}. " + " ".join(notes))
    record.note(f"psi term at K={largest}: {cost['psi_elements'] / 1e6:.0f} M elements of [B, heads, T, K, 128]; "
                f"~{cost['psi_GFLOP_fwd_bwd']:.1f} GFLOP of elementwise work and, in eager mode, ~{cost['psi_passes']} "
                f"passes over that fp32 tensor = ~{cost['psi_GB_moved_fwd_bwd']:.0f} GB moved (fwd+bwd), vs "
                f"~{cost['attention_GFLOP_fwd_bwd']:.1f} GFLOP of cache-blocked attention matmuls in SDPA.")
    if compile_info:
        record.note(f"torch.compile: {json.dumps(compile_info)}")
    for key, table in profiles.items():
        record.note(f"Profile {key} fwd+bwd (goal missed):\n\n```text\n{table}\n```")
    record.goals = goals
    record.measurements = {"config": {k: v for k, v in vars(args).items() if k != "measure_memory"},
                           "timings": timing_samples, "naive_max_error": max_error, "psi_cost": cost,
                           "compile": compile_info}
    record.write()


if __name__ == "__main__":
    main()
