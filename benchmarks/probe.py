"""Feature probe (paper App. E.1, Table 6) of trained checkpoints: how much object geometry each block carries.

    .venv/bin/python benchmarks/probe.py --ckpt_path runs/baseline/last.ckpt --ckpt_path runs/full/last.ckpt \
        --timesteps 50 500 [--max_windows 100] [--root data/] [--group baseline --group full]

For every checkpoint and timestep (mamihoi.lightning.probe.probe_module): the test windows' ground truth noised to
x_t with a seeded generator (the same noise for every checkpoint and timestep), one denoiser call with all the
conditions, each backbone block's output mean-pooled over the valid frames, then per layer

- ``geometry_cos`` / ``text_cos``: the paper's cosine after matched projection and independent LayerNorm, the
  projection fitted on the other folds (our reading of App. E.1), on held-out windows; ``geometry_random_cos``:
  the same with a random projection (the control);
- ``geometry_r2`` / ``text_r2``: held-out R^2 of a ridge read-out (5 folds);
- ``bps_code_trunc_cos`` / ``text_trunc_cos``: the released probe's measure (hidden state truncated to the
  target's width, plain cosine, DON738110198/MaMi-HOI train/trainer_chois.py).

The record holds one table per checkpoint and timestep ("mean +- std"), the paper's Table 6 beside them, the
random-vector calibration of each width, and the raw rows and seconds in ``measurements``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from _results import Record

COLUMNS = ("geometry_cos", "geometry_random_cos", "text_cos", "geometry_r2", "text_r2", "bps_code_trunc_cos",
           "text_trunc_cos")
#: paper Table 6 (FullBodyManipulation test set): layer -> (baseline text, baseline BPS, MaMi-HOI text, MaMi-HOI BPS)
PAPER_TABLE_6 = {
    "Layer_0": ("-0.023 +- 0.047", "-0.013 +- 0.048", "0.001 +- 0.040", "0.045 +- 0.066"),
    "Layer_1": ("-0.011 +- 0.033", "-0.010 +- 0.035", "-0.037 +- 0.046", "0.074 +- 0.079"),
    "Layer_2": ("-0.011 +- 0.033", "0.018 +- 0.040", "-0.067 +- 0.046", "0.086 +- 0.067"),
    "Layer_3": ("-0.048 +- 0.027", "0.004 +- 0.015", "-0.070 +- 0.048", "0.092 +- 0.067"),
}
PAPER_CALIBRATION = "random unit vectors, D = 512: mean 0.00011, std 0.04407 (paper App. E.1)"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt_path", type=Path, action="append", required=True,
                        help="a HOIDiffusionModule checkpoint (repeat the option for several)")
    parser.add_argument("--label", action="append", default=None,
                        help="name of each checkpoint in the tables, in order (default: its parent folder)")
    parser.add_argument("--group", action="append", default=None,
                        help="group of each checkpoint, in order (e.g. baseline x 3 seeds): adds per-group tables, "
                             "mean +- std over the group's checkpoints of each layer's mean")
    parser.add_argument("--timesteps", type=int, nargs="+", default=[50, 500])
    parser.add_argument("--root", type=Path, default=None, help="dataset folder (default: the checkpoint's)")
    parser.add_argument("--split", default="test", choices=("test", "val", "train"))
    parser.add_argument("--max_windows", type=int, default=None, help="first N windows of the split (default all)")
    parser.add_argument("--batch_size", type=int, default=32)
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--ridge", type=float, default=1e-2, help="relative ridge of the read-outs")
    parser.add_argument("--components", type=int, default=None, help="PCA size of the R^2 targets (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    labels = args.label or [path.resolve().parent.name for path in args.ckpt_path]
    if len(labels) != len(args.ckpt_path):
        parser.error(f"--label given {len(labels)} times for {len(args.ckpt_path)} --ckpt_path")
    if args.group is not None and len(args.group) != len(args.ckpt_path):
        parser.error(f"--group given {len(args.group)} times for {len(args.ckpt_path)} --ckpt_path")
    record = Record("probe", argv)  # created first: it notes the start time and load

    from mamihoi.lightning.probe import format_rows, load_checkpoint, probe_module, window_batches

    torch.set_grad_enabled(False)
    results: dict[str, dict] = {}
    for label, path in zip(labels, args.ckpt_path):
        module, data = load_checkpoint(path, root=args.root, stage="fit" if args.split != "test" else "test")
        batches = window_batches(data, batch_size=args.batch_size, max_windows=args.max_windows, split=args.split)
        start = time.perf_counter()
        probed = probe_module(module, batches, timesteps=args.timesteps, seed=args.seed, folds=args.folds,
                              ridge=args.ridge, components=args.components)
        seconds = time.perf_counter() - start
        kha, gapa = (bool(getattr(module.denoiser, name, False)) for name in ("use_kha", "use_gapa"))
        kind = {(True, True): "KHA + GAPA", (True, False): "KHA only", (False, True): "GAPA only",
                (False, False): "no adapters"}[kha, gapa]
        for step, result in probed.items():
            record.table(f"{label} ({kind}, {path}): t = {step}, {result.windows} {args.split} windows",
                         format_rows(result.rows, COLUMNS), ["layer", *COLUMNS])
        calibration = next(iter(probed.values())).calibration
        record.note(f"{label}: random unit-vector calibration in D = {next(iter(probed.values())).hidden[0].shape[1]}"
                    f": mean {calibration.mean:.5f}, std {calibration.std:.5f}; probe took {seconds:.2f} s "
                    f"({len(args.timesteps)} timesteps)")
        results[label] = {"checkpoint": str(path), "seconds": seconds,
                          "variant": {"use_kha": getattr(module.denoiser, "use_kha", None),
                                      "use_gapa": getattr(module.denoiser, "use_gapa", None)},
                          "calibration": vars(calibration),
                          "timesteps": {step: {"windows": r.windows, "rows": r.rows} for step, r in probed.items()}}
        print(f"{label}: {len(probed)} timesteps x {len(batches)} batches probed in {seconds:.2f} s")
    if args.group is not None:
        for group in dict.fromkeys(args.group):
            members = [label for label, g in zip(labels, args.group) if g == group]
            for step in args.timesteps:
                rows = group_rows([results[label]["timesteps"][step]["rows"] for label in members])
                record.table(f"group {group} ({len(members)} checkpoints: {', '.join(members)}): t = {step}, "
                             "mean +- std over the checkpoints of each layer's value", format_rows(rows, COLUMNS),
                             ["layer", *COLUMNS])
    record.table("Paper Table 6 (FullBodyManipulation test set; their projection unspecified)",
                 [{"layer": layer, "baseline_text": v[0], "baseline_bps": v[1], "mamihoi_text": v[2],
                   "mamihoi_bps": v[3]} for layer, v in PAPER_TABLE_6.items()],
                 ["layer", "baseline_text", "baseline_bps", "mamihoi_text", "mamihoi_bps"])
    record.note(PAPER_CALIBRATION)
    record.measurements = {"config": {k: str(v) for k, v in vars(args).items()}, "results": results}
    record.write()
    return results


def group_rows(per_checkpoint: list[list[dict]]) -> list[dict]:
    """Per layer, the mean and the std (over checkpoints; 0 for one) of every column's per-checkpoint mean."""
    out = []
    for layer_rows in zip(*per_checkpoint):
        row: dict = {"layer": layer_rows[0]["layer"]}
        for column in COLUMNS:
            values = torch.tensor([float(r[column]) for r in layer_rows if r.get(column) is not None],
                                  dtype=torch.float64)
            if len(values):
                row[column] = float(values.mean())
                row[f"{column}_std"] = float(values.std()) if len(values) > 1 else 0.0
        out.append(row)
    return out


if __name__ == "__main__":
    main()
