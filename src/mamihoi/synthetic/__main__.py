"""``python -m mamihoi.synthetic --root DIR [--sequences 64] [--seed 0] ...``: write a synthetic dataset."""

from __future__ import annotations

import argparse
import sys

from mamihoi.synthetic.dataset import generate_dataset
from mamihoi.synthetic.objects import object_names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mamihoi.synthetic", description=__doc__)
    parser.add_argument("--root", required=True, help="output folder (created)")
    parser.add_argument("--sequences", type=int, default=64, help="number of sequences (default 64)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--objects", nargs="+", default=None, choices=object_names(), metavar="NAME",
                        help=f"objects to use (default: all of {', '.join(object_names())})")
    parser.add_argument("--sdf-grid-dim", type=int, default=64, help="SDF grid samples per axis (default 64)")
    parser.add_argument("--test-fraction", type=float, default=0.2,
                        help="share of sequences by the test subjects 16-17 (default 0.2)")
    parser.add_argument("--overwrite", action="store_true", help="replace dataset files already in --root")
    args = parser.parse_args(argv)
    summary = generate_dataset(args.root, num_sequences=args.sequences, seed=args.seed, objects=args.objects,
                               sdf_grid_dim=args.sdf_grid_dim, test_fraction=args.test_fraction,
                               overwrite=args.overwrite)
    print(f"wrote {summary.num_train} train + {summary.num_test} test sequences of {len(summary.objects)} objects "
          f"({', '.join(f'{k} {v}' for k, v in sorted(summary.actions.items()))}) to {summary.root} "
          f"in {summary.seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
