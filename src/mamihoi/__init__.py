"""mamihoi: MaMi-HOI human-object interaction synthesis by diffusion.

The main names are reachable from the top (imported on first use)::

    from mamihoi import GAPA, KHA, MaMiHOI, HOIDiffusionModule, HOIDataModule, HOIMetrics

Packages, lowest layer first (docs/concepts/layout.md): :mod:`mamihoi.adapters`, :mod:`mamihoi.body`,
:mod:`mamihoi.format`, :mod:`mamihoi.data`, :mod:`mamihoi.models`, :mod:`mamihoi.diffusion`,
:mod:`mamihoi.metrics`, :mod:`mamihoi.viz`, :mod:`mamihoi.analysis`, :mod:`mamihoi.synthetic`,
:mod:`mamihoi.lightning`, :mod:`mamihoi.pipeline`, :mod:`mamihoi.cli`.
"""

# the one place the version is written: pyproject.toml reads it ([tool.setuptools.dynamic])
__version__ = "0.1.0"

from mamihoi._exports import lazy_exports  # noqa: E402

_EXPORTS = {
    "GAPA": "mamihoi.adapters", "KHA": "mamihoi.adapters",
    "HOIBatch": "mamihoi.format", "HOIMotion": "mamihoi.format",
    "HOIDataModule": "mamihoi.data.datamodule",
    "MaMiHOI": "mamihoi.models.mamihoi",
    "HOIMetrics": "mamihoi.metrics",
    "HOIDiffusionModule": "mamihoi.lightning.module",
    "generate_dataset": "mamihoi.synthetic",
}
__all__ = ["__version__", *sorted(_EXPORTS)]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, eager=("__version__",))
