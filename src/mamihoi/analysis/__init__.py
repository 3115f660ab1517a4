"""Diagnostics of trained denoisers: the layer-wise feature probe of paper App. E.1 (Table 6).

``from mamihoi.analysis import FeatureProbe, linear_probe_r2, geometry_alignment``. The HOI driver that runs it on
a checkpoint's test windows is :mod:`mamihoi.lightning.probe`.
"""

from mamihoi.analysis.feature_probe import TABLE_COLUMNS, FeatureProbe, pool_frames, probe_table, record_block_outputs
from mamihoi.analysis.linear import (
    Alignment, Summary, geometry_alignment, kfold_indices, layer_norm_rows, linear_probe_r2,
    random_cosine_calibration, truncated_cosine,
)

__all__ = ["Alignment", "FeatureProbe", "Summary", "TABLE_COLUMNS", "geometry_alignment", "kfold_indices",
           "layer_norm_rows", "linear_probe_r2", "pool_frames", "probe_table", "random_cosine_calibration",
           "record_block_outputs", "truncated_cosine"]
