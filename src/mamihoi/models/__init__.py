"""The denoiser: CHOIS-style backbone, condition encoders and the MaMiHOI composition.

>>> from mamihoi.models import MaMiHOI
>>> model = MaMiHOI.paper("baseline", dim=32, depth=1, heads=2, dim_head=16, ff_dim=32, bps_points=8,
...                       bps_hidden=16, bps_code_dim=8, text_dim=16, time_hidden_dim=16)
"""

from mamihoi.models.conditioning import (
    BPSEncoder,
    DenseGeometryEncoder,
    TimestepEncoder,
    sinusoidal_position_table,
    timestep_sinusoid,
)
from mamihoi.models.denoiser import FeedForward, SelfAttention, TransformerBackbone, TransformerBlock
from mamihoi.models.mamihoi import PAPER_VARIANTS, MaMiHOI

__all__ = [
    "PAPER_VARIANTS",
    "BPSEncoder",
    "DenseGeometryEncoder",
    "FeedForward",
    "MaMiHOI",
    "SelfAttention",
    "TimestepEncoder",
    "TransformerBackbone",
    "TransformerBlock",
    "sinusoidal_position_table",
    "timestep_sinusoid",
]


def __getattr__(name: str):
    if name in ("CLIPTextEncoder", "TextEncoderWeightsError"):
        raise ImportError(f"mamihoi.models.{name} moved to mamihoi.data.text_encoder.{name}")
    raise AttributeError(f"module 'mamihoi.models' has no attribute {name!r}")
