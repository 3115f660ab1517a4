"""Condition encoders: analytic sinusoids, sizes, dense geometry token features."""

from __future__ import annotations

import math

import pytest
import torch

from mamihoi.models.conditioning import (
    BPSEncoder,
    DenseGeometryEncoder,
    TimestepEncoder,
    sinusoidal_position_table,
    timestep_sinusoid,
)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_timestep_sinusoid_matches_formula() -> None:
    t = torch.tensor([0, 1, 37, 999])
    dim = 8
    code = timestep_sinusoid(t, dim)
    assert code.shape == (4, 8) and code.dtype == torch.float32
    for row, step in enumerate(t.tolist()):
        for i in range(dim // 2):
            w = 10000.0 ** (-i / (dim // 2 - 1))
            assert code[row, i].item() == pytest.approx(math.sin(step * w), abs=1e-4)
            assert code[row, dim // 2 + i].item() == pytest.approx(math.cos(step * w), abs=1e-4)


def test_position_table_matches_slow_reference() -> None:
    table = sinusoidal_position_table(7, 6)
    for p in range(7):
        for i in range(3):
            angle = p / 10000.0 ** (2 * i / 6)
            assert table[p, 2 * i].item() == pytest.approx(math.sin(angle), abs=1e-6)
            assert table[p, 2 * i + 1].item() == pytest.approx(math.cos(angle), abs=1e-6)


@pytest.mark.parametrize("bad", [0, 3, 7])
def test_odd_or_tiny_widths_are_rejected(bad: int) -> None:
    with pytest.raises(ValueError, match="even int"):
        timestep_sinusoid(torch.zeros(2), bad)


def test_paper_sizes() -> None:
    assert count(TimestepEncoder(512, sinusoid_dim=64, hidden_dim=256)) == 148_224
    assert count(BPSEncoder(1024, hidden_dim=512, out_dim=256)) == 1_704_704


def test_timestep_encoder_shape_and_determinism() -> None:
    torch.manual_seed(0)
    encoder = TimestepEncoder(16, sinusoid_dim=8, hidden_dim=12)
    t = torch.tensor([3, 3, 500])
    out = encoder(t)
    assert out.shape == (3, 16)
    assert torch.equal(out[0], out[1]) and not torch.equal(out[0], out[2])
    with pytest.raises(ValueError, match=r"shape \[B\]"):
        encoder(torch.zeros(2, 1, dtype=torch.long))


def test_bps_encoder_flattens_point_major() -> None:
    """Input feature ``3 i + c`` of the first layer is coordinate c of basis point i, as in lijiaman/chois_release
    ``trainer_chois.py`` (``input_obj_bps`` [B, 1024, 3] reshaped to [B, 1024*3] for the encoder's first
    ``nn.Linear``), so released weights read the right inputs. Pinned by values: one nonzero weight per hidden
    unit, read back from a hand-built BPS whose entries are all distinct."""
    encoder = BPSEncoder(4, hidden_dim=12, out_dim=3)
    with torch.no_grad():
        first = encoder.mlp[0]
        first.weight.copy_(torch.eye(12))  # hidden unit k passes input feature k through
        first.bias.zero_()
    bps = torch.arange(1.0, 13.0).reshape(1, 4, 3)  # point i, coordinate c holds 3 i + c + 1 (> 0: ReLU keeps it)
    point_major = torch.tensor([[bps[0, i, c] for i in range(4) for c in range(3)]])  # written out, no reshape
    torch.testing.assert_close(encoder(bps), encoder.mlp[2](point_major))
    with pytest.raises(ValueError, match=r"\[B, 4, 3\]"):
        encoder(torch.randn(2, 5, 3))


def test_dense_token_features_and_state() -> None:
    basis = torch.randn(6, 3)
    encoder = DenseGeometryEncoder(basis, out_dim=10, hidden_dim=8)
    bps = torch.randn(2, 6, 3)
    centre = torch.randn(2, 3)
    features = encoder.token_features(bps, centre)
    assert features.shape == (2, 6, 9)
    for b in range(2):
        for j in range(6):
            assert torch.allclose(features[b, j, 0:3], basis[j] + centre[b])
            assert torch.equal(features[b, j, 3:6], bps[b, j])
            assert torch.equal(features[b, j, 6:9], basis[j])
    # the surface point in the canonical frame is a linear function of the features
    surface = features[..., 0:3] + features[..., 3:6]
    assert torch.allclose(surface, basis + bps + centre[:, None])
    assert encoder(bps, centre).shape == (2, 6, 10)
    assert torch.equal(encoder.state_dict()["basis"], basis)  # travels in checkpoints


def test_dense_encoder_rejects_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        DenseGeometryEncoder(torch.randn(6, 2))
    encoder = DenseGeometryEncoder(torch.randn(6, 3), out_dim=4, hidden_dim=4)
    with pytest.raises(ValueError, match="bps must have shape"):
        encoder(torch.randn(2, 5, 3), torch.randn(2, 3))
    with pytest.raises(ValueError, match="bps_centre"):
        encoder(torch.randn(2, 6, 3), torch.randn(3, 3))
