"""`python -m mamihoi ...` is the same entry point as the `mamihoi` console script."""

from mamihoi.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
