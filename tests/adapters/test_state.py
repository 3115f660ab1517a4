"""Adapters registered in the model: model and adapter-only state dicts, and DDP gradient all-reduce.

DDP runs two CPU processes (gloo) started by ``torch.multiprocessing`` with ``fork`` where the platform has it,
as tests/metrics/test_metrics_ddp.py does.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.distributed as dist
from torch import nn

from tests._tolerance import assert_rounding_close, fan_in
from tests.adapters._adapter_dits import DIT_KINDS, attach_options, dit_blocks, perturb_, trained_dit
from mamihoi.adapters import GAPA, KHA, adapter_state_dict, freeze_base, load_adapter_state_dict

HINT_DIM, GEO_DIM = 6, 9


def attached(kind: str, *, perturbed: bool, seed: int = 0) -> tuple[nn.Module, KHA, GAPA]:
    """A trained foreign DiT (always the same base weights) with a KHA and a GAPA attached."""
    model = trained_dit(kind)
    blocks = dit_blocks(model)
    torch.manual_seed(seed)
    kha = KHA.from_blocks(blocks, hint_dim=HINT_DIM)
    gapa = GAPA(model.dim, GEO_DIM, heads=2, dim_head=8, psi_hidden=12)
    if perturbed:
        perturb_(kha, seed=seed + 11)
        perturb_(gapa, seed=seed + 12)
    kha.attach(blocks, **attach_options(model))
    gapa.attach(blocks, **attach_options(model))
    return model, kha, gapa


def inputs(seed: int, batch: int = 2, frames: int = 5) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, frames, 10, generator=g), torch.randint(0, 1000, (batch,), generator=g),
            torch.randn(batch, frames, HINT_DIM, generator=g), torch.randn(batch, 4, GEO_DIM, generator=g))


def run(model, kha, gapa, x, t, hint, geometry):
    with kha.condition(hint), gapa.condition(geometry):
        return model(x, t)


@pytest.mark.parametrize("kind", DIT_KINDS)
def test_model_state_dict_round_trip_carries_the_adapters(kind: str) -> None:
    source = attached(kind, perturbed=True)
    target = attached(kind, perturbed=False, seed=5)
    batch = inputs(0)
    assert not torch.allclose(run(*target, *batch), run(*source, *batch), atol=1e-3)
    target[0].load_state_dict(source[0].state_dict())  # strict: the key sets match
    assert torch.equal(run(*target, *batch), run(*source, *batch))
    with pytest.raises(RuntimeError, match="Unexpected key"):
        trained_dit(kind).load_state_dict(source[0].state_dict())  # a plain model has no such submodules


@pytest.mark.parametrize("kind", DIT_KINDS)
def test_adapter_state_dict_holds_only_adapters_and_loads_into_another_copy(kind: str) -> None:
    source, kha, gapa = attached(kind, perturbed=True)
    saved = adapter_state_dict(source)
    base_keys = set(trained_dit(kind).state_dict())
    assert set(saved) == set(source.state_dict()) - base_keys
    assert len(saved) == len(kha.state_dict()) + len(gapa.state_dict())
    target = attached(kind, perturbed=False, seed=5)
    base_before = {k: v.clone() for k, v in target[0].state_dict().items() if k in base_keys}
    assert load_adapter_state_dict(target[0], saved) == ([], [])
    batch = inputs(1)
    assert torch.equal(run(*target, *batch), run(source, kha, gapa, *batch))
    assert all(torch.equal(target[0].state_dict()[k], v) for k, v in base_before.items())
    # strictness: one adapter missing, or the adapters placed elsewhere
    target[2].detach()
    with pytest.raises(RuntimeError, match=r"0 missing keys .* unexpected keys"):
        load_adapter_state_dict(target[0], saved)
    missing, unexpected = load_adapter_state_dict(target[0], saved, strict=False)
    assert not missing and unexpected and all(".gapa." in key for key in unexpected)
    with pytest.raises(ValueError, match="holds no GAPA/KHA"):
        load_adapter_state_dict(trained_dit(kind), saved)


def test_adapter_state_dict_of_a_composing_model_and_of_an_adapter() -> None:
    model = nn.Module()
    model.stem = nn.Linear(4, 4)
    model.gapa = GAPA(8, 3, heads=2, dim_head=4)
    assert set(adapter_state_dict(model)) == {f"gapa.{k}" for k in model.gapa.state_dict()}
    assert adapter_state_dict(model.gapa).keys() == model.gapa.state_dict().keys()


# -- DDP -----------------------------------------------------------------------------------------------------
def _adapter_grads(rank_inputs: list[int], ddp: bool) -> dict[str, torch.Tensor]:
    """Gradients of the adapter parameters after one backward of the mean loss over the batches ``rank_inputs``."""
    model, kha, gapa = attached("mdm", perturbed=True)
    freeze_base(model)
    wrapped = nn.parallel.DistributedDataParallel(model) if ddp else model
    for seed in rank_inputs:
        x, t, hint, geometry = inputs(seed)
        with kha.condition(hint), gapa.condition(geometry):
            loss = wrapped(x, t).square().mean() / len(rank_inputs)
        loss.backward()
    return {name: p.grad.clone() for name, p in model.named_parameters() if p.requires_grad}


def _worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        torch.save(_adapter_grads([100 + rank], ddp=True), Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_available(), reason="torch.distributed is not available")
def test_ddp_all_reduces_the_gradients_of_attached_adapters(tmp_path: Path, run_ddp_workers) -> None:
    run_ddp_workers(_worker)
    both = _adapter_grads([100, 101], ddp=False)  # the average over the two ranks' batches, in one process
    alone = _adapter_grads([100], ddp=False)
    assert any(".kha." in name for name in both) and any(".gapa." in name for name in both)
    # The ranks ran one thread, this process two (other blockings), and the sums are ordered differently.
    # Reductions: forward and backward through the attached model, the tokens of a batch, the two batches.
    model, _, _ = attached("mdm", perturbed=True)
    x, _, _, geometry = inputs(100)
    tokens = 1 + x.shape[1]
    n = 2 * (fan_in(model) + len(dit_blocks(model)) * tokens + geometry.shape[1]) + x.shape[0] * tokens + 2
    # Norm-wise over the whole gradient: gapa.to_k.bias's gradient is 0 in exact arithmetic (softmax ignores a
    # shift shared by all keys), so its computed value is the rounding noise of terms as large as the others.
    scale = max(grad.abs().max().item() for grad in both.values())
    for rank in (0, 1):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        assert got.keys() == both.keys()
        for name, grad in both.items():
            assert_rounding_close(got[name], grad, n=n, scale=scale, msg=name)
    assert any(not torch.allclose(alone[k], both[k]) for k in both)  # the reduction really happened
