"""Hooks, pooling and the per-layer table of mamihoi.analysis.feature_probe on a toy 3-block DiT."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mamihoi.adapters import GAPA
from mamihoi.analysis import FeatureProbe, pool_frames, probe_table, record_block_outputs


class Block(nn.Module):
    """A residual MLP block; ``tuple_output`` returns ``(tokens, None)`` as the CHOIS release's layers do."""

    def __init__(self, dim: int, tuple_output: bool = False) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.Tanh())
        self.tuple_output = tuple_output

    def forward(self, x):
        out = x + self.mlp(x)
        return (out, None) if self.tuple_output else out


class ToyDiT(nn.Module):
    def __init__(self, dim: int = 8, depth: int = 3, *, tuple_output: bool = False, layout: str = "btd") -> None:
        super().__init__()
        torch.manual_seed(0)
        self.blocks = nn.ModuleList(Block(dim, tuple_output) for _ in range(depth))
        self.layout = layout

    def forward(self, x):  # x [B, N, D]
        h = x if self.layout == "btd" else x.transpose(0, 1)
        for block in self.blocks:
            h = block(h)
            h = h[0] if isinstance(h, tuple) else h
        return h

    def manual(self, x):
        outs, h = [], x
        for block in self.blocks:
            h = h + block.mlp(h)
            outs.append(h)
        return outs


@pytest.mark.parametrize("tuple_output, layout", [(False, "btd"), (True, "btd"), (False, "tbd")])
def test_hooks_return_each_blocks_output(tuple_output, layout):
    model = ToyDiT(tuple_output=tuple_output, layout=layout)
    x = torch.randn(2, 5, 8)
    with torch.no_grad():
        recorded = record_block_outputs(model.blocks, lambda: model(x), layout=layout)
        expected = model.manual(x)
    assert len(recorded) == 3
    for got, want in zip(recorded, expected):
        torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_hooks_are_removed_even_when_run_raises():
    model = ToyDiT()

    def run():
        model(torch.randn(1, 4, 8))
        raise KeyError("boom")

    with pytest.raises(KeyError):
        record_block_outputs(model.blocks, run)
    assert all(not block._forward_hooks for block in model.blocks)
    record_block_outputs(list(model.blocks), lambda: model(torch.randn(1, 4, 8)))  # a plain list works too
    assert all(not block._forward_hooks for block in model.blocks)


def test_a_block_that_does_not_run_is_an_error():
    model = ToyDiT()
    with pytest.raises(RuntimeError, match=r"calls \[0, 0, 0\]"):
        record_block_outputs(model.blocks, lambda: None)


def test_recorded_output_includes_an_attached_adapters_residual():
    """The probe sees what the next block reads: the last block's output after GAPA's refinement."""
    model = ToyDiT()
    gapa = GAPA(8, 4, heads=1, dim_head=4)
    nn.init.normal_(gapa.to_out.weight)  # off the identity initialisation, so the residual is not zero
    handle = gapa.attach(model.blocks, prefix_tokens=1)
    x, geometry = torch.randn(2, 5, 8), torch.randn(2, 1, 4)
    with torch.no_grad(), gapa.condition(geometry):
        recorded = record_block_outputs(model.blocks, lambda: model(x))
        final = model(x)
    handle.remove()
    with torch.no_grad():
        plain = model(x)
    torch.testing.assert_close(recorded[-1], final, rtol=0, atol=0)
    assert (final - plain).abs().max() > 1e-3


def test_pooling_ignores_padded_frames_and_prefix_tokens():
    tokens = torch.zeros(2, 1 + 4, 3)
    tokens[:, 0] = 100.0  # prefix token
    tokens[0, 1:] = torch.tensor([[1.0], [2.0], [3.0], [1000.0]])  # frame 3 is padding
    tokens[1, 1:] = torch.tensor([[4.0], [-1000.0], [-1000.0], [-1000.0]])
    mask = torch.tensor([[True, True, True, False], [True, False, False, False]])
    pooled = pool_frames(tokens, mask, prefix_tokens=1)
    torch.testing.assert_close(pooled, torch.tensor([[2.0] * 3, [4.0] * 3]))
    with pytest.raises(ValueError, match="mask must be a bool"):
        pool_frames(tokens, mask)  # without dropping the prefix the mask does not fit


def test_probe_table_finds_the_layer_that_carries_the_target():
    """Layer 0 is a linear image of the target, layer 1 is independent of it."""
    g = torch.Generator().manual_seed(0)
    target = torch.randn(800, 5, generator=g, dtype=torch.float64)
    carrying = target @ torch.randn(5, 16, generator=g, dtype=torch.float64)
    unrelated = torch.randn(800, 16, generator=g, dtype=torch.float64)
    rows = probe_table([carrying, unrelated], {"geometry": target}, ridge=1e-8, truncate=["geometry"])
    assert [row["layer"] for row in rows] == [0, 1]
    assert rows[0]["geometry_r2"] > 0.999 and rows[0]["geometry_cos"] > 0.999
    assert abs(rows[1]["geometry_r2"]) < 0.1 and abs(rows[1]["geometry_cos"]) < 0.1
    assert "geometry_trunc_cos" in rows[1]


def test_feature_probe_collects_over_batches():
    model = ToyDiT()
    probe = FeatureProbe(model.blocks, prefix_tokens=1)
    g = torch.Generator().manual_seed(1)
    for _ in range(5):  # 40 windows: more than D + 1 in every training fold, so hidden -> hidden is exact
        x = torch.randn(8, 6, 8, generator=g)
        mask = torch.ones(8, 5, dtype=torch.bool)
        probe.add(lambda: model(x), {"own": model.manual(x)[1][:, 1:].mean(1)}, mask=mask)
    hidden, targets = probe.features()
    assert len(probe) == 40 and len(hidden) == 3
    torch.testing.assert_close(hidden[1], targets["own"])
    rows = probe.table(folds=3, ridge=1e-10)
    assert rows[1]["own_r2"] == pytest.approx(1.0, abs=1e-6)
    assert probe.calibration(pairs=2000).std == pytest.approx(8 ** -0.5, rel=0.1)
    with pytest.raises(ValueError, match="differ from the first batch"):
        probe.add(lambda: model(x), {"other": x[:, 0]})
