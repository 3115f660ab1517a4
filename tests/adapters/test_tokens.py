"""Tokens / TokenSlot: finding, replacing and passing through the tokens of structured block calls and outputs; the
issue's own failing cases on the CHOIS-structured client (tests/adapters/_foreign_blocks.py, rebuilt from
lijiaman/chois_release ``manip/model/transformer_module.py`` ``DecoderLayer``)."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict, namedtuple

import pytest
import torch
from torch import nn

from tests.adapters._adapter_dits import dit_blocks, perturb_, trained_dit
from mamihoi.adapters import GAPA, KHA, Tokens, adapter_state_dict, freeze_base, load_adapter_state_dict
from mamihoi.adapters._surgery import base_class
from mamihoi.adapters.tokens import TokenSlot


class _Block(nn.Module):
    def forward(self, hidden_states, mask=None, *, flag=False):
        return hidden_states


@dataclasses.dataclass
class _Out:
    attention: object
    hidden: torch.Tensor


@dataclasses.dataclass(frozen=True)
class _Frozen:
    hidden: torch.Tensor
    note: str = "kept"


_Pair = namedtuple("_Pair", "hidden attention")


def test_the_tokens_argument_is_found_positionally_or_by_name() -> None:
    h, other = torch.ones(1), torch.zeros(1)
    slot = TokenSlot(Tokens(), _Block(), what="test")
    assert slot.read_input((h,), {}) is h and slot.read_input((), {"hidden_states": h}) is h
    assert slot.replace_input((h, 3), {"flag": True}, other) == ((other, 3), {"flag": True})
    assert slot.replace_input((), {"hidden_states": h, "mask": 3}, other) == ((), {"hidden_states": other, "mask": 3})
    by_name = TokenSlot(Tokens(arg="mask"), _Block(), what="test")
    assert by_name.read_input((other, h), {}) is h and by_name.read_input((other,), {"mask": h}) is h
    assert by_name.insert_input((other,), {}, h) == ((other,), {"mask": h})
    assert TokenSlot(Tokens(arg=1), _Block(), what="test").insert_input((other, 5), {}, h) == ((other, h, 5), {})
    with pytest.raises(TypeError, match=r"test \(_Block\) got nothing at its tokens argument 0 \('hidden_states'\) "
                                        r"\(called with 0 positional arguments and keywords \['mask'\]\); pass "
                                        r"tokens=Tokens\(arg="):
        slot.read_input((), {"mask": h})
    with pytest.raises(TypeError, match="got int at its tokens argument 'mask'"):
        by_name.read_input((h, 3), {})


@pytest.mark.parametrize("output,where", [
    ((torch.ones(2), "attn"), 0), (("attn", torch.ones(2)), 1), ([torch.ones(2)], 0),
    ({"attn": 1, "hidden": torch.ones(2)}, "hidden"), (OrderedDict(hidden=torch.ones(2)), "hidden"),
    (_Out("attn", torch.ones(2)), "hidden"), (_Frozen(torch.ones(2)), "hidden"),
    (_Pair(torch.ones(2), "attn"), 0),
])
def test_default_output_entry_is_the_first_tensor_and_replacing_keeps_the_rest(output, where) -> None:
    slot = TokenSlot(Tokens(), _Block(), what="test")
    found, at = slot.read_output(output)
    assert at == where and torch.equal(found, torch.ones(2))
    new = torch.full((2,), 7.0)
    replaced = slot.replace_output(output, at, new)
    assert type(replaced) is type(output)
    assert slot.read_output(replaced)[0] is new
    assert slot.read_output(output)[0] is found  # the original output is not modified
    before = dataclasses.asdict(output) if dataclasses.is_dataclass(output) else dict(enumerate(output)) \
        if isinstance(output, (tuple, list)) else dict(output)
    after = dataclasses.asdict(replaced) if dataclasses.is_dataclass(replaced) else dict(enumerate(replaced)) \
        if isinstance(replaced, (tuple, list)) else dict(replaced)
    assert {k: v for k, v in before.items() if k != where} == {k: v for k, v in after.items() if k != where}


def test_explicit_output_entries_and_one_line_errors() -> None:
    tensor, attention = torch.ones(2), torch.zeros(3)
    assert TokenSlot(Tokens(out=1), _Block(), what="t").read_output((attention, tensor)) == (tensor, 1)
    assert TokenSlot(Tokens(out="hidden"), _Block(), what="t").read_output(_Out(attention, tensor)) == (tensor, "hidden")
    with pytest.raises(TypeError, match=r"t \(_Block\) returned tuple holding no tensor; pass tokens=Tokens\(out="):
        TokenSlot(Tokens(), _Block(), what="t").read_output(("a", None))
    with pytest.raises(TypeError, match=r"returned tuple, which has no entry 2 \(tokens=Tokens\(out=2\)\)"):
        TokenSlot(Tokens(out=2), _Block(), what="t").read_output((tensor, attention))
    with pytest.raises(TypeError, match="returned dict whose entry 'a' is str, not the tokens"):
        TokenSlot(Tokens(out="a"), _Block(), what="t").read_output({"a": "x", "b": tensor})
    with pytest.raises(TypeError, match="returned Tensor, which has no entry 0"):
        TokenSlot(Tokens(out=0), _Block(), what="t").read_output(tensor)
    for bad in ({"arg": -1}, {"arg": "not a name"}, {"out": 1.5}, {"arg": True}):
        with pytest.raises(ValueError, match="Tokens."):
            Tokens(**bad)
    with pytest.raises(TypeError, match="tokens must be a mamihoi.adapters.Tokens"):
        TokenSlot("hidden_states", _Block(), what="t")


# -- the cases on the CHOIS-structured client ----------------------------------------------------------------
def _chois_inputs(seed: int = 0, batch: int = 2, frames: int = 7):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, frames, 10, generator=g), torch.randint(0, 1000, (batch,), generator=g),
            torch.randn(batch, frames, 5, generator=g), torch.randn(batch, 1, 12, generator=g))


def _attention_maps(model: nn.Module, x, t) -> list[torch.Tensor]:
    """Every block's second output (the attention weights), recorded by a probe hook that sees the final outputs."""
    maps = []
    handles = [block.register_forward_hook(lambda m, a, out: maps.append(out[1])) for block in dit_blocks(model)]
    try:
        model(x, t)
    finally:
        for handle in handles:
            handle.remove()
    return maps


@pytest.mark.parametrize("inject_into", [None, "pos_ffn"])
def test_chois_decoder_layers_take_kha_and_gapa(inject_into) -> None:
    """The two failures of the issue (``kha.attach(layer_stack, prefix_tokens=1)``, and ``inject_into="pos_ffn"``) and
    GAPA on ``layer_stack[-1]``: identity at init, attention maps passed through, the adapters' own effect equals
    the composition written out by hand, adapter-only training, state-dict round trip, exact removal."""
    model = trained_dit("chois")
    stack = dit_blocks(model)
    x, t, hint, geometry = _chois_inputs()
    with torch.no_grad():
        plain, plain_maps = model(x, t), _attention_maps(model, x, t)
    base_state = {k: v.clone() for k, v in model.state_dict().items()}
    kha = KHA.from_blocks(stack, hint_dim=5)
    gapa = GAPA(32, 12, heads=2, dim_head=8, psi_hidden=12)
    handle_k = kha.attach(stack, prefix_tokens=1, inject_into=inject_into)
    handle_g = gapa.attach(stack[-1], prefix_tokens=1)
    with torch.no_grad(), kha.condition(hint), gapa.condition(geometry):
        assert torch.equal(model(x, t), plain)  # identity at initialisation, bit for bit (eval)
        maps = _attention_maps(model, x, t)
    assert all(torch.equal(a, b) for a, b in zip(maps, plain_maps))  # the blocks' attention outputs pass through

    assert freeze_base(model) == sum(v.numel() for v in base_state.values() if v.is_floating_point())
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    target = torch.randn_like(plain)
    losses = []
    for _ in range(5):
        with kha.condition(hint), gapa.condition(geometry):
            loss = (model(x, t) - target).square().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]
    assert all(torch.equal(model.state_dict()[k], v) for k, v in base_state.items())  # only adapters trained

    with torch.no_grad(), kha.condition(hint), gapa.condition(geometry):
        adapted, adapted_maps = model(x, t), _attention_maps(model, x, t)
    assert all(m.shape == p.shape for m, p in zip(adapted_maps, plain_maps))

    saved = adapter_state_dict(model)
    assert saved and all(k.startswith(("motion_transformer.layer_stack.0.kha.", "motion_transformer.layer_stack.2.gapa."))
                         for k in saved)
    other = trained_dit("chois")  # the same base weights, fresh adapters at the same places
    other_stack = dit_blocks(other)
    kha2, gapa2 = KHA.from_blocks(other_stack, hint_dim=5), GAPA(32, 12, heads=2, dim_head=8, psi_hidden=12)
    kha2.attach(other_stack, prefix_tokens=1, inject_into=inject_into)
    gapa2.attach(other_stack[-1], prefix_tokens=1)
    assert load_adapter_state_dict(other, saved) == ([], [])
    with torch.no_grad(), kha2.condition(hint), gapa2.condition(geometry):
        assert torch.equal(other(x, t), adapted)

    handle_k.remove(), handle_g.remove()
    assert set(model.state_dict()) == set(base_state)
    assert all(type(m) is base_class(m) for m in model.modules())
    with torch.no_grad():
        assert torch.equal(model(x, t), plain)
    if inject_into is None:  # the composition by hand: residual l on block l's tokens, GAPA on the last frames
        h, call = model.embed(x, t, None)
        with torch.no_grad():
            state = kha.copy_stack_input(h, hint, prefix_tokens=1)
            for index, (block, twin) in enumerate(zip(stack, kha.blocks)):
                state = call(twin, state)
                h = call(block, h) + kha.residual(index, state)
            expected = model.head(torch.cat([h[:, :1], gapa(h[:, 1:], geometry)], dim=1))
        assert torch.equal(adapted, expected)  # the same operations in the same order


def test_a_block_whose_tokens_are_not_the_first_tensor_needs_tokens_out() -> None:
    class Swapped(nn.Module):  # returns (attention, tokens)
        def __init__(self) -> None:
            super().__init__()
            self.norm = nn.LayerNorm(8)

        def forward(self, x):
            return torch.ones(x.shape[0], 2, x.shape[1], x.shape[1]), self.norm(x)

    blocks = nn.ModuleList([Swapped(), Swapped()])
    perturb_(blocks, seed=0)
    kha, gapa = KHA.from_blocks(blocks, hint_dim=2), GAPA(8, 3, heads=2, dim_head=4)
    x, hint, geometry = torch.randn(2, 5, 8), torch.randn(2, 5, 2), torch.randn(2, 1, 3)
    with kha.attach(blocks), kha.condition(hint), pytest.raises(ValueError, match=r"KHA: copy block 0 \(Swapped\) "
                                                                                 r"returned tokens of shape "
                                                                                 r"\(2, 2, 5, 5\) \(entry 0 of its "
                                                                                 r"output\) for tokens of shape "
                                                                                 r"\(2, 5, 8\).*Tokens\(out="):
        blocks[0](x)
    with gapa.attach(blocks[-1]), gapa.condition(geometry), pytest.raises(ValueError, match=r"GAPA\(dim=8\) hooked "
                                                                                            r"on Swapped whose tokens "
                                                                                            r"\(entry 0 of its output\)"
                                                                                            r" have shape \(2, 2, 5, 5\)"
                                                                                            r".*Tokens\(out="):
        blocks[-1](x)
    perturb_(kha, seed=1), perturb_(gapa, seed=2)
    with kha.attach(blocks, tokens=Tokens(out=1)), gapa.attach(blocks[-1], tokens=Tokens(out=1)):
        with kha.condition(hint), gapa.condition(geometry):
            attention, tokens = blocks[1](blocks[0](x)[1])
    assert torch.equal(attention, torch.ones(2, 2, 5, 5))
    state = kha.copy_stack_input(x, hint)
    h = x
    for index, (block, twin) in enumerate(zip(blocks, kha.blocks)):
        state = twin(state)[1]
        h = block(h)[1] + kha.residual(index, state)
    torch.testing.assert_close(tokens, gapa(h, geometry), rtol=0, atol=0)
