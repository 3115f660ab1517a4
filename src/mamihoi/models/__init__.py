"""The denoiser: CHOIS-style backbone, condition encoders, the MaMiHOI composition and the CLIP text encoder.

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
from mamihoi.models.text_encoder import CLIPTextEncoder, TextEncoderWeightsError

__all__ = [
    "PAPER_VARIANTS",
    "BPSEncoder",
    "CLIPTextEncoder",
    "DenseGeometryEncoder",
    "FeedForward",
    "MaMiHOI",
    "SelfAttention",
    "TextEncoderWeightsError",
    "TimestepEncoder",
    "TransformerBackbone",
    "TransformerBlock",
    "sinusoidal_position_table",
    "timestep_sinusoid",
]
