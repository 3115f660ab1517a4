"""The denoiser: the CHOIS-style backbone and the MaMiHOI composition (baseline, ablations, full model).

>>> from mamihoi.models import BackboneOptions, MaMiHOI
>>> model = MaMiHOI.paper("baseline", backbone=BackboneOptions(
...     dim=32, depth=1, heads=2, dim_head=16, ff_dim=32, bps_points=8, bps_hidden=16, bps_code_dim=8, text_dim=16,
...     time_hidden_dim=16))

Options are typed groups (:mod:`mamihoi.models.options`); every denoiser subclasses :class:`HOIDenoiser`.

The backbone and its block, :class:`TransformerBackbone` and :class:`TransformerBlock`, are public building
blocks exported here: the adapters attach to ``backbone.blocks`` (KHA's ``inject_into="attn_norm"`` names a
``TransformerBlock`` sub-module) and they build a CHOIS-style denoiser of your own. Their parts (attention,
feed-forward) and the condition encoders are importable from :mod:`mamihoi.models.denoiser` and
:mod:`mamihoi.models.conditioning`.
"""

from mamihoi._exports import lazy_exports
from mamihoi.models.base import HOIDenoiser
from mamihoi.models.denoiser import TransformerBackbone, TransformerBlock
from mamihoi.models.mamihoi import PAPER_VARIANTS, MaMiHOI
from mamihoi.models.options import BackboneOptions, GAPAOptions, KHAOptions

__all__ = [
    "PAPER_VARIANTS", "MaMiHOI", "HOIDenoiser", "BackboneOptions", "KHAOptions", "GAPAOptions",
    "TransformerBackbone", "TransformerBlock",
]

_MOVED = {
    "CLIPTextEncoder": "mamihoi.data.text_encoder.CLIPTextEncoder",
    "TextEncoderWeightsError": "mamihoi.data.text_encoder.TextEncoderWeightsError",
    **{name: f"mamihoi.models.conditioning.{name}" for name in (
        "BPSEncoder", "DenseGeometryEncoder", "TimestepEncoder", "sinusoidal_position_table", "timestep_sinusoid")},
    **{name: f"mamihoi.models.denoiser.{name}" for name in ("FeedForward", "SelfAttention")},
}
__getattr__, _ = lazy_exports(__name__, {}, _MOVED)
