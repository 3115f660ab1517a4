"""What attach does to the host besides hooks: KHA copies without hooks, nested-tensor inputs, torch.compile
in both orders, and pickling of marked modules."""

from __future__ import annotations

import io
import shutil
import warnings

import pytest
import torch
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import MDMLike, attach_options, dit_blocks, perturb_, trained_dit
from mamihoi.adapters import GAPA, KHA
from mamihoi.adapters._surgery import HOOK_DICTS, base_class

HINT_DIM, GEO_DIM = 3, 5


def conditions(seed: int, batch: int = 2, frames: int = 5):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, frames, HINT_DIM, generator=g), torch.randn(batch, 4, GEO_DIM, generator=g)


def test_kha_copy_carries_no_hooks_and_no_attached_adapters(dit) -> None:
    blocks = dit_blocks(dit)
    gapa = GAPA(dit.dim, GEO_DIM, heads=2, dim_head=8)
    gapa.attach(blocks, **attach_options(dit))  # attached before KHA is built
    calls = []

    def probe(module, args, output):
        calls.append(1)

    blocks[1].register_forward_hook(probe)
    blocks[0].register_forward_pre_hook(lambda module, args: None)
    blocks[2].register_full_backward_hook(lambda module, grad_in, grad_out: None)
    next(blocks[1].children())._register_state_dict_hook(lambda module, state, prefix, local: None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kha = KHA.from_blocks(blocks, hint_dim=HINT_DIM)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 3 and "block 0" in messages[0] and "forward_pre_hooks" in messages[0]
    assert "block 1" in messages[1] and "probe" in messages[1] and "state_dict_hooks" in messages[1]
    assert "block 2" in messages[2] and "backward_hooks" in messages[2]
    assert not any("GAPA" in m or "after_block" in m for m in messages)  # adapters' own hooks go silently
    for module in kha.modules():
        assert type(module) is base_class(module)
        assert not isinstance(module, GAPA)
        assert all(len(getattr(module, attr)) == 0 for attr in HOOK_DICTS), module
    assert not any(".gapa." in key for key in kha.state_dict())
    assert len(blocks[1]._forward_hooks) == 1 and len(blocks[2]._backward_hooks) == 1  # originals untouched
    kha.attach(blocks, **attach_options(dit))
    x, t = torch.randn(2, 5, 10), torch.randint(0, 1000, (2,))
    hint, geometry = conditions(0)
    with kha.condition(hint), gapa.condition(geometry):
        out = dit(x, t)
    assert len(calls) == 1  # the probe fires once per forward, not also inside the copy
    out.sum().backward()
    with kha.condition(hint), pytest.raises(RuntimeError, match=r"outside `gapa.condition"):
        dit(x, t)  # the error is about the real GAPA on the main block, raised once


class BatchFirstEncoder(nn.Module):
    """A stock batch-first nn.TransformerEncoder (nested tensors enabled, as by default)."""

    def __init__(self) -> None:
        super().__init__()
        self.inp = nn.Linear(10, 32)
        self.encoder = nn.TransformerEncoder(nn.TransformerEncoderLayer(32, 4, 64, batch_first=True), 3)

    def forward(self, x, padding):
        return self.encoder(self.inp(x), src_key_padding_mask=padding)


@pytest.mark.filterwarnings("ignore:The PyTorch API of nested tensors")
def test_padding_fast_path_with_nested_tensors() -> None:
    torch.manual_seed(0)
    model = perturb_(BatchFirstEncoder(), seed=1).eval()
    x = torch.randn(2, 6, 10)
    padding = torch.tensor([[False] * 4 + [True] * 2, [False] * 3 + [True] * 3])  # longest is 4 of 6 tokens
    seen = []
    probe = model.encoder.layers[0].register_forward_pre_hook(lambda module, args: seen.append(args[0].is_nested))
    with torch.no_grad():
        plain = model(x, padding)
    probe.remove()
    assert seen == [True]  # this is the path under test
    kha = KHA.from_blocks(model.encoder.layers, hint_dim=HINT_DIM)
    gapa = GAPA(32, GEO_DIM, heads=2, dim_head=8)
    kha.attach(model.encoder.layers)
    gapa.attach(model.encoder.layers)
    hint, geometry = conditions(1, frames=6)
    with torch.no_grad(), kha.condition(hint), gapa.condition(geometry):
        assert torch.equal(model(x, padding), plain)  # identity at init, padded positions (zeros) included
        perturb_(kha, seed=2), perturb_(gapa, seed=3)
        nested = model(x, padding)
        model.encoder.use_nested_tensor = False  # the same model on dense tensors with a padding mask
        dense = model(x, padding)
    valid = ~padding
    assert not torch.allclose(nested[valid], plain[valid], atol=1e-2)  # the adapters act
    layers = len(model.encoder.layers)  # attached: fan_in(model) counts the adapters; + the attended tokens
    assert_rounding_close(nested[valid], dense[valid], n=fan_in(model) + layers * x.shape[1] + geometry.shape[1])
    assert torch.equal(nested[padding], torch.zeros_like(nested[padding]))


def _compile_case(backend: str) -> None:
    """torch.compile before attach (recompiles with the hooks, back to plain after remove) and after attach."""
    torch._dynamo.reset()
    model = trained_dit("mdm", dim=16, heads=2, layers=2)
    blocks, options = dit_blocks(model), attach_options(model)
    x, t = torch.randn(2, 5, 10), torch.randint(0, 1000, (2,))
    hint, geometry = conditions(2)
    compiled = torch.compile(model, backend=backend)
    with torch.no_grad():
        plain = compiled(x, t)
        kha = perturb_(KHA.from_blocks(blocks, hint_dim=HINT_DIM), seed=4)
        gapa = perturb_(GAPA(16, GEO_DIM, heads=2, dim_head=8), seed=5)
        kha.attach(blocks, **options), gapa.attach(blocks, **options)
        with kha.condition(hint), gapa.condition(geometry):
            eager = model(x, t)
            after = compiled(x, t)  # compiled before attach
        assert not torch.allclose(eager, plain, atol=1e-3)
        n = fan_in(model) + len(blocks) * (1 + x.shape[1]) + geometry.shape[1]  # adapters attached: counted
        assert_rounding_close(after, eager, n=n)
        kha.detach(), gapa.detach()
        torch.testing.assert_close(compiled(x, t), plain, atol=0, rtol=0)
        torch._dynamo.reset()
        kha.attach(blocks, **options), gapa.attach(blocks, **options)
        compiled = torch.compile(model, backend=backend)  # compiled after attach
        with kha.condition(hint), gapa.condition(geometry):
            assert_rounding_close(compiled(x, t), eager, n=n)
    torch._dynamo.reset()


def test_torch_compile_in_both_orders_dynamo_guards() -> None:
    """The dynamo level (guards, tracing the hooks) with the eager backend: no C compiler needed."""
    _compile_case("eager")


@pytest.mark.slow
def test_torch_compile_in_both_orders_inductor() -> None:
    if not (shutil.which("gcc") or shutil.which("cc")):
        pytest.skip("torch.compile with inductor on the CPU needs a C compiler (no gcc or cc on PATH)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _compile_case("inductor")


def test_pickled_attached_model_loads_attached() -> None:
    model = trained_dit("mdm")
    blocks = dit_blocks(model)
    kha = perturb_(KHA.from_blocks(blocks, hint_dim=HINT_DIM), seed=6)
    gapa = perturb_(GAPA(model.dim, GEO_DIM, heads=2, dim_head=8), seed=7)
    kha.attach(blocks, **attach_options(model)), gapa.attach(blocks, **attach_options(model))
    x, t = torch.randn(2, 5, 10), torch.randint(0, 1000, (2,))
    hint, geometry = conditions(3)
    with kha.condition(hint), gapa.condition(geometry):
        reference = model(x, t)
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=False)
    assert isinstance(loaded, MDMLike) and type(loaded.encoder.layers[0]) is type(blocks[0])
    kha2, gapa2 = loaded.encoder.layers[0].kha, loaded.encoder.layers[2].gapa
    with kha2.condition(hint), gapa2.condition(geometry):
        assert torch.equal(loaded(x, t), reference)
    kha2.detach(), gapa2.detach()
    assert all(type(m) is base_class(m) for m in loaded.modules())
    assert torch.equal(loaded(x, t), trained_dit("mdm")(x, t))
