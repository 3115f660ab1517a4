"""The `mamihoi` command line.

For now it only prints the version and a help text; the LightningCLI subcommands
(`fit`, `validate`, `test`, `predict`) are wired in by the Lightning issue.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mamihoi import __version__


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mamihoi",
        description="MaMi-HOI: human-object interaction synthesis by diffusion (text, object geometry, waypoints).",
    )
    parser.add_argument("--version", action="version", version=f"mamihoi {__version__}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse `argv` (default: sys.argv[1:]); returns the process exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not args:
        parser.print_help()
        return 0
    parser.parse_args(args)
    return 0
