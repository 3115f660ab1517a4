"""Condition groups, per-sample dropout and the unconditional branch."""

from __future__ import annotations

import pytest
import torch

from _diffusion_toys import condition_keys, make_batch
from mamihoi.diffusion.conditions import (
    CONDITION_GROUPS,
    conditions_from_batch,
    drop_conditions,
    null_conditions,
    sample_dropout,
)


def test_conditions_from_batch_takes_the_contract_keys_only() -> None:
    batch, _ = make_batch(2, 6)
    conditions = conditions_from_batch(batch)
    assert set(conditions) == {"cond", "cond_mask", "bps", "bps_centre", "text_embedding", "mask"}
    with pytest.raises(KeyError, match="mask"):
        conditions_from_batch({"motion": batch["motion"]})


def test_drop_zeroes_only_the_chosen_samples_and_groups() -> None:
    batch, _ = make_batch(3, 6)
    conditions = condition_keys(batch)
    before = {k: v.clone() for k, v in conditions.items()}
    which = torch.tensor([True, False, True])
    out = drop_conditions(conditions, {"text": which, "waypoints": which})
    for key, value in before.items():  # inputs untouched
        assert torch.equal(conditions[key], value)
    assert torch.equal(out["text_embedding"][[0, 2]], torch.zeros(2, 512))
    assert torch.equal(out["text_embedding"][1], before["text_embedding"][1])
    assert not out["cond_mask"][[0, 2]].any() and out["cond_mask"].dtype == torch.bool
    assert torch.equal(out["cond_mask"][1], before["cond_mask"][1])
    assert torch.equal(out["cond"][[0, 2]], torch.zeros_like(out["cond"][[0, 2]]))
    for key in ("bps", "bps_centre", "mask"):  # not in a dropped group
        assert torch.equal(out[key], before[key])


def test_null_conditions_drop_every_sample() -> None:
    batch, _ = make_batch(2, 6)
    out = null_conditions(condition_keys(batch), ["geometry"])
    assert torch.equal(out["bps"], torch.zeros_like(batch["bps"]))
    assert torch.equal(out["text_embedding"], batch["text_embedding"])
    with pytest.raises(ValueError, match="unknown condition group"):
        null_conditions(condition_keys(batch), ["objects"])


def test_sample_dropout_probabilities() -> None:
    g = torch.Generator().manual_seed(0)
    assert sample_dropout(8, {"text": 0.0, "geometry": 0.0}, generator=g) == {}
    assert sample_dropout(8, {"text": 1.0}, generator=g)["text"].all()
    draws = sample_dropout(20000, {"text": 0.3, "waypoints": 0.7}, generator=g)
    assert abs(draws["text"].float().mean().item() - 0.3) < 0.02
    assert abs(draws["waypoints"].float().mean().item() - 0.7) < 0.02
    first = sample_dropout(16, {"text": 0.5}, generator=torch.Generator().manual_seed(3))
    second = sample_dropout(16, {"text": 0.5}, generator=torch.Generator().manual_seed(3))
    assert torch.equal(first["text"], second["text"])
    with pytest.raises(ValueError, match="must be in"):
        sample_dropout(4, {"text": 1.5})
    assert set(CONDITION_GROUPS) == {"text", "geometry", "waypoints"}
