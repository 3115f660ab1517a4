"""Condition groups, per-sample dropout and the unconditional branch."""

from __future__ import annotations

import pytest
import torch

from tests.diffusion._diffusion_toys import condition_keys, make_batch
from mamihoi.diffusion.conditions import (
    CONDITION_GROUPS,
    conditions_from_batch,
    drop_conditions,
    null_conditions,
    sample_dropout,
    with_current_keys,
)


def test_conditions_from_batch_takes_the_contract_keys_only() -> None:
    batch, _ = make_batch(2, 6)
    conditions = conditions_from_batch(batch)
    assert set(conditions) == {"waypoints", "waypoint_mask", "bps", "bps_centre", "text_embedding", "mask"}
    with pytest.raises(KeyError, match="mask"):
        conditions_from_batch({"motion": batch["motion"]})


def test_earlier_batch_keys_still_give_the_same_conditions() -> None:
    """A batch built with ``cond`` / ``cond_mask`` (the earlier names) gives exactly the conditions of the renamed
    batch, with a DeprecationWarning; a batch with both names is refused."""
    batch, _ = make_batch(2, 6)
    old = {("cond" if k == "waypoints" else "cond_mask" if k == "waypoint_mask" else k): v for k, v in batch.items()}
    assert "waypoints" not in old and "cond" in old
    with pytest.warns(DeprecationWarning, match=r"conditions_from_batch: batch keys 'cond' -> 'waypoints'"):
        renamed = conditions_from_batch(old)
    current = conditions_from_batch(batch)
    assert set(renamed) == set(current)
    assert all(torch.equal(renamed[k], current[k]) for k in current)
    assert with_current_keys(batch) is batch  # nothing to rename: no copy, no warning
    with pytest.raises(ValueError, match=r"both \['cond'\] and their new names \['waypoints'\]"):
        conditions_from_batch({**batch, "cond": batch["waypoints"]})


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
    assert not out["waypoint_mask"][[0, 2]].any() and out["waypoint_mask"].dtype == torch.bool
    assert torch.equal(out["waypoint_mask"][1], before["waypoint_mask"][1])
    assert torch.equal(out["waypoints"][[0, 2]], torch.zeros_like(out["waypoints"][[0, 2]]))
    for key in ("bps", "bps_centre", "mask"):  # not in a dropped group
        assert torch.equal(out[key], before[key])


def test_null_conditions_drop_every_sample() -> None:
    batch, _ = make_batch(2, 6)
    out = null_conditions(condition_keys(batch), ["geometry"])
    assert torch.equal(out["bps"], torch.zeros_like(batch["bps"]))
    assert torch.equal(out["bps_centre"], torch.zeros_like(batch["bps_centre"]))  # dense GAPA tokens read it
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


def test_the_unconditional_branch_of_a_dense_model_sees_no_object() -> None:
    """Dense GAPA tokens are built from bps and bps_centre: with the geometry group dropped, two different
    objects (offsets and centres) give exactly the same prediction."""
    from mamihoi.models import MaMiHOI

    torch.manual_seed(0)
    model = MaMiHOI(dim=16, depth=1, heads=2, dim_head=8, ff_dim=16, bps_points=64, bps_hidden=16, bps_code_dim=8,
                    gapa_geometry_dim=16, gapa_heads=2, gapa_dim_head=8, gapa_psi_hidden=8, dense_hidden_dim=8,
                    gapa_tokens="dense", bps_basis=torch.randn(64, 3)).eval()
    with torch.no_grad():
        model.gapa.to_out.weight.normal_()  # let GAPA act
    batch, _ = make_batch(2, 6)
    other = dict(batch, bps=batch["bps"].flip(0) + 0.1, bps_centre=batch["bps_centre"] + 1.0)
    x_t, t = torch.randn(2, 6, 220), torch.tensor([5, 500])
    one = model(x_t, t, null_conditions(condition_keys(batch), ["geometry"]))
    two = model(x_t, t, null_conditions(condition_keys(other), ["geometry"]))
    assert torch.equal(one, two)
    assert not torch.allclose(model(x_t, t, condition_keys(batch)), model(x_t, t, condition_keys(other)))
