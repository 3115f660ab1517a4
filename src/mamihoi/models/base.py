"""``HOIDenoiser``: the base class of every denoiser the Lightning module trains (``MaMiHOI`` is one).

The training and sampling code needs only the call contract below; the class exists so that configs and the
command line can type ``model.denoiser`` against it (``--model.denoiser.help`` lists our denoisers, not every
``torch.nn`` class) and so that a new denoiser documents what it must provide.

Forward contract::

    denoiser(x_t [B, T, feature_dim] float, timesteps [B] long, conditions) -> x0_hat [B, T, feature_dim]

``conditions`` holds the batch's condition tensors (:data:`mamihoi.diffusion.conditions.CONDITION_KEYS`): the
waypoint condition ``waypoints`` [B, T, feature_dim] (normalised units) with its bool mask ``waypoint_mask``
[B, T, feature_dim],
the BPS offsets ``bps`` [B, N, 3] (metres), ``text_embedding`` [B, text_dim], the valid-frame mask ``mask``
[B, T] bool and, for dense geometry, ``bps_centre`` [B, 3] (metres). Outputs on padded frames are unspecified.

Optional members the Lightning module reads when present: ``hparams`` (a dict of constructor arguments, so a
checkpoint can rebuild the denoiser), ``text_dim`` / ``bps_points`` (checked against the batch) and
``adapter_modules()`` (modules kept trainable by ``train_only_adapters``).
"""

from __future__ import annotations

from collections.abc import Mapping
from torch import Tensor, nn

__all__ = ["HOIDenoiser"]


class HOIDenoiser(nn.Module):
    """An x0 denoiser: ``forward(x_t, timesteps, conditions) -> x0_hat`` (shapes in the module docstring)."""

    def forward(self, x_t: Tensor, timesteps: Tensor, conditions: Mapping[str, Tensor]) -> Tensor:
        """Predict clean motion [B, T, feature_dim] from noisy ``x_t`` [B, T, feature_dim] at ``timesteps`` [B]."""
        raise NotImplementedError(f"{type(self).__name__} must implement forward(x_t, timesteps, conditions)")

    def adapter_modules(self) -> list[nn.Module]:
        """Modules outside the adapters' own that ``train_only_adapters`` keeps trainable (none by default)."""
        return []
