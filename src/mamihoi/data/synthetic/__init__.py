"""Moved: the synthetic generator is the top-level package :mod:`mamihoi.synthetic`."""

raise ImportError("mamihoi.data.synthetic moved to mamihoi.synthetic: use `from mamihoi.synthetic import "
                  "generate_dataset` or `python -m mamihoi.synthetic --root DIR`")
