"""attach / condition on foreign DiTs: exact identity, equivalence with explicit composition, removal, copies."""

from __future__ import annotations

import copy
import threading

import pytest
import torch
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import MDMLike, attach_options, dit_blocks, perturb_, sinusoid, trained_dit
from mamihoi.adapters import GAPA, KHA, adapter_state_dict, debug_checks, freeze_base
from mamihoi.adapters._surgery import base_class

HINT_DIM, GEO_DIM = 6, 9


def inputs(seed: int = 0, batch: int = 2, frames: int = 5, tokens: int = 4):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, frames, 10, generator=g)
    t = torch.randint(0, 1000, (batch,), generator=g)
    hint = torch.randn(batch, frames, HINT_DIM, generator=g)
    geometry = torch.randn(batch, tokens, GEO_DIM, generator=g)
    return x, t, hint, geometry


def adapters_for(model: nn.Module, *, perturbed: bool = False):
    blocks = dit_blocks(model)
    kha = KHA.from_blocks(blocks, hint_dim=HINT_DIM)
    gapa = GAPA(model.dim, GEO_DIM, heads=2, dim_head=8, psi_hidden=12)
    if perturbed:
        perturb_(kha, seed=11)
        perturb_(gapa, seed=12)
    options = attach_options(model)
    return kha, gapa, kha.attach(blocks, **options), gapa.attach(blocks[-1], **options)


def run(model, kha, gapa, x, t, hint, geometry, padding=None, mask=None):
    with kha.condition(hint), gapa.condition(geometry, mask):
        return model(x, t, padding)


def explicit(model, kha, gapa, x, t, hint, geometry, padding=None):
    """The same composition without hooks: KHA residuals from its forward (MDM) or its copy blocks run by hand
    (the others, called the model's way), GAPA called directly on the frame tokens."""
    if isinstance(model, MDMLike):
        time_token = model.time(sinusoid(t, model.dim, model.inp.weight.dtype))[None]
        tokens = torch.cat([time_token, model.inp(x).transpose(0, 1)], dim=0)
        pad = None if padding is None else torch.cat([padding.new_zeros(padding.shape[0], 1), padding], 1)
        kwargs = {"src_mask": None, "is_causal": False, "src_key_padding_mask": pad}
        residuals = kha(tokens, hint, prefix_tokens=1, layout="tbd", **kwargs)
        for block, residual in zip(model.encoder.layers, residuals):
            tokens = block(tokens, **kwargs) + residual
        frames = gapa(tokens[1:].transpose(0, 1), geometry)
        return model.out(frames)
    prefix = model.attach_options["prefix_tokens"]
    h, call = model.embed(x, t, padding)
    state = kha.copy_stack_input(h, hint, prefix_tokens=prefix)
    for index, (block, twin) in enumerate(zip(dit_blocks(model), kha.blocks)):
        state = call(twin, state)
        h = call(block, h) + kha.residual(index, state)
    return model.head(torch.cat([h[:, :prefix], gapa(h[:, prefix:], geometry)], dim=1))


@pytest.mark.parametrize("mode", ["eval", "train"])
def test_identity_at_init_bit_for_bit(dit, mode: str) -> None:
    getattr(dit, mode)()
    x, t, hint, geometry = inputs()
    plain = dit(x, t)
    kha, gapa, _, _ = adapters_for(dit)
    getattr(kha, mode)(), getattr(gapa, mode)()
    assert torch.equal(run(dit, kha, gapa, x, t, hint, geometry), plain)


def test_identity_at_init_frozen_base_inference(dit) -> None:
    freeze_base(dit)
    x, t, hint, geometry = inputs()
    with torch.no_grad():
        plain = dit(x, t)
        kha, gapa, _, _ = adapters_for(dit)
        assert torch.equal(run(dit, kha, gapa, x, t, hint, geometry), plain)


def test_hooks_equal_explicit_composition_and_forward_block_kwargs(dit) -> None:
    x, t, hint, geometry = inputs(frames=6)
    padding = torch.tensor([[False] * 6, [False] * 4 + [True] * 2])
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    hooked = run(dit, kha, gapa, x, t, hint, geometry, padding)
    kha.detach(), gapa.detach()
    with torch.no_grad():
        expected = explicit(dit, kha, gapa, x, t, hint, geometry, padding)
    # another kernel: the explicit run takes the no-grad (fused) paths of the blocks
    assert_rounding_close(hooked, expected, n=fan_in(dit) + fan_in(kha) + fan_in(gapa) + x.shape[1] + 1)
    assert not torch.allclose(hooked, dit(x, t, padding), atol=1e-3)


def test_one_step_changes_output_and_remove_restores_exactly(dit) -> None:
    x, t, hint, geometry = inputs()
    base_state = {k: v.clone() for k, v in dit.state_dict().items()}
    assert freeze_base(dit) == sum(v.numel() for v in base_state.values() if v.is_floating_point())
    plain = dit(x, t)  # after freezing: frozen eval MultiheadAttention takes its (numerically different) fast path
    kha, gapa, handle_k, handle_g = adapters_for(dit)
    saved = adapter_state_dict(dit)  # the adapters are registered in the model, under their hosts
    assert set(dit.state_dict()) == set(base_state) | set(saved) and not set(base_state) & set(saved)
    stack = dit.stack_path
    assert dit.get_submodule(f"{stack}.0.kha") is kha and dit.get_submodule(f"{stack}.2.gapa") is gapa
    assert all(key.startswith((f"{stack}.0.kha.", f"{stack}.2.gapa.")) for key in saved)
    optimiser = torch.optim.SGD([*kha.parameters(), *gapa.parameters()], lr=0.1)
    loss = (run(dit, kha, gapa, x, t, hint, geometry) - torch.randn_like(plain)).pow(2).mean()
    loss.backward()
    assert all(z.weight.grad.abs().sum() > 0 for z in kha.zero_linears)
    assert gapa.to_out.weight.grad.abs().sum() > 0
    optimiser.step()
    after = run(dit, kha, gapa, x, t, hint, geometry).detach()
    assert not torch.allclose(after, plain, atol=1e-6)
    assert all(torch.equal(dit.state_dict()[k], v) for k, v in base_state.items())  # base frozen
    handle_k.remove()
    handle_g.remove()
    assert kha.attachment is None and gapa.attachment is None
    assert set(dit.state_dict()) == set(base_state)  # unregistered
    assert all(type(block) is base_class(block) for block in dit.modules())  # own classes back
    assert torch.equal(dit(x, t), plain)
    handle_k.remove()  # idempotent


def test_scale_in_condition_overrides_attribute(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, handle_g = adapters_for(dit, perturbed=True)
    handle_g.remove()
    with kha.condition(hint, scale=0.0):
        assert torch.equal(dit(x, t), dit_plain_output(dit, kha, x, t))
    with kha.condition(hint):
        assert not torch.allclose(dit(x, t), dit_plain_output(dit, kha, x, t), atol=1e-4)


def dit_plain_output(dit, kha, x, t):
    kha.detach()
    try:
        return dit(x, t)
    finally:
        kha.attach(dit_blocks(dit), **attach_options(dit))


def test_nested_condition_innermost_wins(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    other = geometry.flip(1) * 2
    with kha.condition(hint), gapa.condition(geometry):
        outer = dit(x, t)
        with gapa.condition(other):
            inner = dit(x, t)
        assert torch.equal(dit(x, t), outer)
    assert torch.equal(inner, run(dit, kha, gapa, x, t, hint, other))


def test_errors_name_the_problem(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit)
    with pytest.raises(RuntimeError, match=r"outside `kha.condition"):
        dit(x, t)
    with kha.condition(hint), pytest.raises(RuntimeError, match=r"outside `gapa.condition"):
        dit(x, t)
    with pytest.raises(RuntimeError, match="already attached"):
        kha.attach(dit_blocks(dit), **attach_options(dit))
    with pytest.raises(RuntimeError, match="already attached"):
        gapa.attach(dit_blocks(dit)[0])
    with pytest.raises(ValueError, match="hint has 4 tokens but the blocks see 5"):
        run(dit, kha, gapa, x, t, hint[:, :4], geometry)
    with pytest.raises(ValueError, match="hint batch size 1"):
        run(dit, kha, gapa, x, t, hint[:1], geometry)
    with pytest.raises(ValueError, match="geometry batch size 3"):
        run(dit, kha, gapa, x, t, hint, torch.cat([geometry, geometry[:1]]))
    with pytest.raises(ValueError, match="geometry_dim=9"):
        gapa.condition(geometry[..., :5]).__enter__()
    with pytest.raises(ValueError, match="hint_dim=6"):
        kha.condition(hint[..., :5]).__enter__()
    bad = hint.clone()
    bad[0, 0, 0] = float("inf")
    assert not torch.isfinite(run(dit, kha, gapa, x, t, bad, geometry)).all()  # checks are off by default
    with debug_checks(), pytest.raises(ValueError, match="NaN or inf"):
        run(dit, kha, gapa, x, t, bad, geometry)
    with kha.condition(hint), gapa.condition(geometry), pytest.raises(RuntimeError, match="called in order"):
        if isinstance(dit, MDMLike):
            dit_blocks(dit)[1](torch.randn(6, 2, 32))
        else:
            tokens, call = dit.embed(x, t, None)
            call(dit_blocks(dit)[1], tokens)


def test_attach_checks_targets(dit) -> None:
    blocks = dit_blocks(dit)
    kha = KHA.from_blocks(blocks, hint_dim=HINT_DIM)
    with pytest.raises(ValueError, match="got 2 blocks but the copy has 3"):
        kha.attach(blocks[:2])
    with pytest.raises(ValueError, match="layout"):
        kha.attach(blocks, layout="bdt")
    with pytest.raises(ValueError, match="prefix_tokens"):
        kha.attach(blocks, prefix_tokens=-1)
    assert kha.attachment is None  # a failed attach leaves nothing behind
    mismatched = KHA.from_blocks([nn.TransformerEncoderLayer(32, 4, 48) for _ in range(3)], hint_dim=2)
    with pytest.raises(ValueError, match="block 0 .* does not match the copy"):
        mismatched.attach(blocks)  # other feed-forward width (MDM) or other block type (adaLN)
    gapa = GAPA(16, GEO_DIM)  # wrong width for these 32-wide blocks
    gapa.attach(blocks, **attach_options(dit))
    x, t, _, geometry = inputs()
    with gapa.condition(geometry), pytest.raises(ValueError, match=r"GAPA\(dim=16\) hooked on .* shape \(\d+, \d+, 32\), "
                                                                  r"not \[B, N, 16\]"):
        dit(x, t)


def test_gapa_refines_frame_tokens_only_in_sequence_first_layout() -> None:
    gapa = perturb_(GAPA(8, 3, heads=2, dim_head=4), seed=0)
    identity = nn.Identity()
    gapa.attach(identity, layout="tbd", prefix_tokens=2)
    tokens, geometry = torch.randn(2 + 6, 3, 8), torch.randn(3, 5, 3)
    with gapa.condition(geometry):
        out = identity(tokens)
    assert torch.equal(out[:2], tokens[:2])
    assert_rounding_close(out[2:], gapa(tokens[2:].transpose(0, 1), geometry).transpose(0, 1),
                          n=fan_in(gapa) + geometry.shape[1])  # another memory layout: kernels may block differently
    with gapa.condition(geometry), pytest.raises(ValueError, match="no frame tokens"):
        identity(tokens[:2])
    gapa.detach()
    assert torch.equal(identity(tokens), tokens)


def test_deepcopy_of_attached_model_is_working_and_independent(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    reference = run(dit, kha, gapa, x, t, hint, geometry).detach()
    dit2, kha2, gapa2 = copy.deepcopy((dit, kha, gapa))
    assert torch.equal(run(dit2, kha2, gapa2, x, t, hint, geometry), reference)
    with torch.no_grad():
        for p in kha2.zero_linears.parameters():
            p.mul_(3.0)
    assert not torch.allclose(run(dit2, kha2, gapa2, x, t, hint, geometry), reference, atol=1e-5)
    assert torch.equal(run(dit, kha, gapa, x, t, hint, geometry), reference)
    with kha.condition(hint), gapa.condition(geometry), pytest.raises(RuntimeError, match="outside"):
        dit2(x, t)  # the copy reads its own adapters' conditions
    kha2.attachment.remove()
    gapa2.detach()
    with pytest.raises(RuntimeError, match="outside"):
        dit(x, t)  # the original is still attached
    assert torch.equal(dit2(x, t), trained_dit(dit.kind)(x, t))


def test_bf16_autocast_attached_model_is_finite(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    dit.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = run(dit, kha, gapa, x, t, hint, geometry)
        out.float().pow(2).mean().backward()
    assert torch.isfinite(out).all()
    assert gapa.gamma_raw.grad is not None and torch.isfinite(gapa.gamma_raw.grad)
    assert all(torch.isfinite(p.grad).all() for p in kha.parameters() if p.grad is not None)


def test_deepcopy_of_the_model_alone_copies_its_registered_adapters(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    reference = run(dit, kha, gapa, x, t, hint, geometry).detach()
    dit2 = copy.deepcopy(dit)
    stack = dit.stack_path
    kha2, gapa2 = dit2.get_submodule(f"{stack}.0.kha"), dit2.get_submodule(f"{stack}.2.gapa")
    assert kha2 is not kha and gapa2 is not gapa and kha2.attachment is not None
    assert torch.equal(run(dit2, kha2, gapa2, x, t, hint, geometry), reference)


def test_deepcopy_of_an_attached_adapter_alone_is_detached(dit) -> None:
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(dit, perturbed=True)
    reference = run(dit, kha, gapa, x, t, hint, geometry).detach()
    kha2, gapa2 = copy.deepcopy(kha), copy.deepcopy(gapa)
    assert kha2.attachment is None and gapa2.attachment is None  # the model was not copied with them
    assert all(torch.equal(a, b) for a, b in zip(kha2.state_dict().values(), kha.state_dict().values()))
    other = trained_dit(dit.kind)
    blocks, options = dit_blocks(other), attach_options(other)
    with kha2.attach(blocks, **options), gapa2.attach(blocks[-1], **options):
        assert torch.equal(run(other, kha2, gapa2, x, t, hint, geometry), reference)
    assert torch.equal(run(dit, kha, gapa, x, t, hint, geometry), reference)  # the original stays attached


def test_eval_train_and_dtype_of_the_model_reach_attached_adapters() -> None:
    model = trained_dit("mdm", dropout=0.3)
    x, t, hint, geometry = inputs()
    kha, gapa, _, _ = adapters_for(model, perturbed=True)
    model.train()
    assert kha.training and all(block.training for block in kha.blocks) and gapa.training
    assert not torch.equal(run(model, kha, gapa, x, t, hint, geometry), run(model, kha, gapa, x, t, hint, geometry))
    model.eval()  # turns off the copy's dropout too: sampling is deterministic
    assert not kha.training and not any(m.training for m in kha.modules()) and not gapa.training
    assert torch.equal(run(model, kha, gapa, x, t, hint, geometry), run(model, kha, gapa, x, t, hint, geometry))
    model.to(torch.float64)
    assert {p.dtype for p in [*kha.parameters(), *gapa.parameters()]} == {torch.float64}
    out = run(model, kha, gapa, x.double(), t, hint.double(), geometry.double())
    assert out.dtype == torch.float64
    kha.detach(), gapa.detach()
    explicit_out = explicit(model, kha, gapa, x.double(), t, hint.double(), geometry.double())
    assert_rounding_close(out, explicit_out, n=fan_in(model) + fan_in(kha) + fan_in(gapa) + x.shape[1] + 1)


def test_identity_at_init_in_train_mode_needs_the_same_random_draws() -> None:
    """With dropout in train mode the copy block l draws its masks between main blocks l and l + 1, which shifts
    the later main blocks' masks: the output is not the plain one for the same seed. It is bit for bit when the
    copy draws nothing (here: the copy in eval mode), and always with dropout 0 (test_identity_at_init_bit_for_bit)."""
    model = trained_dit("mdm", dropout=0.3).train()
    x, t, hint, geometry = inputs()
    torch.manual_seed(7)
    plain = model(x, t)
    kha, gapa, _, _ = adapters_for(model)
    model.train()
    torch.manual_seed(7)
    assert not torch.equal(run(model, kha, gapa, x, t, hint, geometry), plain)
    kha.blocks.eval()
    torch.manual_seed(7)
    assert torch.equal(run(model, kha, gapa, x, t, hint, geometry), plain)


def test_host_and_name_of_the_registration(dit) -> None:
    blocks = dit_blocks(dit)
    kha = KHA.from_blocks(blocks, hint_dim=HINT_DIM)
    handle = kha.attach(blocks, host=dit, name="waypoints", **attach_options(dit))
    assert dit.waypoints is kha and "registered as" in repr(handle)
    handle.remove()
    assert not hasattr(dit, "waypoints")
    with pytest.raises(ValueError, match="inside the container ModuleList"):
        kha.attach(blocks, host=blocks)
    with pytest.raises(ValueError, match="already has an attribute 'forward'"):
        kha.attach(blocks, host=dit, name="forward")
    gapa = GAPA(dit.dim, GEO_DIM)
    with pytest.raises(ValueError, match="part of the adapter itself"):
        gapa.attach(gapa.motion_norm)  # would make the module tree a cycle
    assert gapa.attachment is None and not gapa.motion_norm._forward_hooks
    with pytest.raises(ValueError, match="identifier"):
        kha.attach(blocks, name="a.b")
    assert kha.attachment is None and len(blocks[0]._forward_pre_hooks) == 0  # failed attaches leave nothing
    assert all(type(block) is base_class(block) for block in blocks)


def test_two_threads_in_one_condition_is_an_error() -> None:
    gapa = GAPA(8, 3, heads=2, dim_head=4)
    geometry = torch.randn(1, 2, 3)
    inside, release = threading.Event(), threading.Event()

    def worker() -> None:
        with gapa.condition(geometry):
            inside.set()
            release.wait(10)

    thread = threading.Thread(target=worker)
    thread.start()
    try:
        assert inside.wait(10)
        with pytest.raises(RuntimeError, match="serves one forward at a time"):
            with gapa.condition(geometry):
                pass
    finally:
        release.set()
        thread.join(10)
    with gapa.condition(geometry), gapa.condition(geometry * 2):  # the worker left; nesting in one thread is fine
        assert torch.equal(gapa._current_condition()[0], geometry * 2)
