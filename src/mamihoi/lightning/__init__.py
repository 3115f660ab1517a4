"""Lightning integration: the LightningModule, the CLI, callbacks (prediction and metrics writers) and the demo.

``from mamihoi.lightning import HOIDiffusionModule, EvaluationOptions, HOIPredictionWriter, MetricsWriter,
cli_main``.
"""

from mamihoi.lightning.callbacks import HOIPredictionWriter, MetricsWriter, metrics_markdown
from mamihoi.lightning.module import HOIDiffusionModule
from mamihoi.lightning.options import EvaluationOptions
from mamihoi.lightning.perceptual import PerceptualMetrics


def cli_main(*args, **kwargs):
    """:func:`mamihoi.lightning.cli.cli_main` (imported on use: it pulls in the datamodule)."""
    from mamihoi.lightning.cli import cli_main as run

    return run(*args, **kwargs)


__all__ = ["EvaluationOptions", "HOIDiffusionModule", "HOIPredictionWriter", "MetricsWriter", "PerceptualMetrics", "cli_main",
           "metrics_markdown"]
