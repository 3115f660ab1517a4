"""The training objective: the main L1 and each auxiliary term against known values and slow references."""

from __future__ import annotations

import pytest
import torch

from tests._tolerance import assert_rounding_close, fan_in
from tests.diffusion._diffusion_toys import RecordingModel, TinyDenoiser, make_batch
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.format.representation import CONTACTS, JOINT_POS, JOINT_ROT6D, OBJ_COM, OBJ_ROT
from mamihoi.diffusion.objective import DiffusionObjective


def constant_model(output: torch.Tensor):
    """A denoiser that returns ``output`` whatever its input."""
    return lambda x_t, t, conditions: output.clone()


def run(objective, model, batch, rep, **kwargs):
    g = torch.Generator().manual_seed(0)
    return objective(model, batch, denormalise=rep.denormalise, generator=g, **kwargs)


def test_the_clean_sample_has_zero_loss_on_every_term() -> None:
    """Joints built by FK of the rotations: a perfect prediction has zero FK error (a wrong FK wiring would not)."""
    batch, rep = make_batch(3, 10, lengths=[10, 7, 4])
    out = run(DiffusionObjective(), constant_model(batch["motion"]), batch, rep)
    assert set(out.terms) == {"simple", "contact", "fk", "object_points"}
    for name, value in out.terms.items():
        assert value.item() == pytest.approx(0.0, abs=2e-6), name
    assert out.x0_hat.shape == batch["motion"].shape and out.timesteps.shape == (3,)


def test_simple_and_contact_terms_are_means_over_valid_frames() -> None:
    batch, rep = make_batch(2, 8, lengths=[8, 3])
    zeros = torch.zeros_like(batch["motion"])
    out = run(DiffusionObjective(fk_weight=0, object_points_weight=0), constant_model(zeros), batch, rep)
    valid = batch["motion"][batch["mask"]]  # [11, 220]
    # masked means (per sequence, then over the batch) against one mean over the valid rows
    n = valid.numel() + len(batch["lengths"])
    assert_rounding_close(out.terms["simple"], valid.abs().mean(), n=n)
    assert_rounding_close(out.terms["contact"], valid[:, CONTACTS].abs().mean(), n=n)
    assert_rounding_close(out.total, out.terms["simple"] + out.terms["contact"], n=2)


def shifted(batch, rep, channels: slice, delta: torch.Tensor) -> torch.Tensor:
    metric = rep.denormalise(batch["motion"])
    metric[..., channels] += delta
    return rep.normalise(metric)


def test_fk_term_of_a_shifted_root_is_the_shift() -> None:
    """Moving the predicted root by d moves every FK joint by d: each group's mean is sum|d| / 3, and the term
    is hand mean + foot mean (DON738110198/MaMi-HOI transformer_control_GAPA_motion_cond_diffusion.py, p_losses:
    fk_loss = fk_hand_loss + fk_foot_loss), so 2 sum|d| / 3."""
    batch, rep = make_batch(2, 6)
    prediction = shifted(batch, rep, slice(JOINT_POS.start, JOINT_POS.start + 3), torch.tensor([0.1, 0.0, -0.05]))
    out = run(DiffusionObjective(contact_weight=0, object_points_weight=0), constant_model(prediction), batch, rep)
    assert out.terms["fk"].item() == pytest.approx(2 * 0.15 / 3, rel=1e-4)


def test_fk_term_is_the_sum_of_the_hand_and_foot_means() -> None:
    """Turn the left wrist's (joint 20) global rotation by R: only its child, the left middle finger (22), moves,
    by (R G - G) o_22 (FK: p_22 = p_20 + G_20 o_22). The release's reduction (p_losses: L1 times the padding
    mask, mean over T x 4 joints x 3 per sample, then the batch mean; hand + foot) gives, on full windows,
    mean_{b,t} sum_xyz |delta_22| / 12 + 0. The former 8-joint mean would give half of it."""
    batch, rep = make_batch(2, 6, seed=3)
    metric = rep.denormalise(batch["motion"])
    rot6d = metric[..., JOINT_ROT6D].reshape(2, 6, 22, 6)
    rows = torch.stack([rot6d[..., 20, :3], rot6d[..., 20, 3:]], dim=-2)  # [B,T,2,3]: the first two rows of G
    third = torch.cross(rows[..., 0, :], rows[..., 1, :], dim=-1)
    g20 = torch.cat([rows, third[..., None, :]], dim=-2)
    turn = axis_angle_to_matrix(torch.tensor([0.0, 0.4, 0.3]))
    turned = turn @ g20
    metric_pred = metric.clone()
    block = metric_pred[..., JOINT_ROT6D].reshape(2, 6, 22, 6).clone()
    block[..., 20, :] = turned[..., :2, :].reshape(2, 6, 6)
    metric_pred[..., JOINT_ROT6D] = block.reshape(2, 6, 132)
    offset = batch["rest_offsets"][:, None, 22, :, None]  # [B,1,3,1]
    delta = ((turned - g20) @ offset).squeeze(-1)  # [B,T,3]
    expected = (delta.abs().sum(-1) / 12).mean()
    out = run(DiffusionObjective(contact_weight=0, object_points_weight=0),
              constant_model(rep.normalise(metric_pred)), batch, rep)
    assert out.terms["fk"].item() == pytest.approx(expected.item(), rel=1e-4)
    assert out.total.item() == pytest.approx(out.terms["simple"].item() + 0.5 * expected.item(), rel=1e-4)


def test_fk_term_ignores_non_root_joint_positions() -> None:
    """FK uses the rotations and the root only: moving a hand joint's position channel changes nothing."""
    batch, rep = make_batch(2, 6)
    wrist = JOINT_POS.start + 3 * 20
    prediction = shifted(batch, rep, slice(wrist, wrist + 3), torch.tensor([0.3, 0.3, 0.3]))
    out = run(DiffusionObjective(contact_weight=0, object_points_weight=0), constant_model(prediction), batch, rep)
    assert out.terms["fk"].item() == pytest.approx(0.0, abs=2e-6)


def test_object_point_term_matches_a_slow_reference() -> None:
    batch, rep = make_batch(2, 5, lengths=[5, 3])
    metric = rep.denormalise(batch["motion"])
    pred_metric = metric.clone()
    pred_metric[..., OBJ_COM] += torch.tensor([0.0, 0.2, 0.0])
    turn = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 0.4]))
    pred_metric[..., OBJ_ROT] = (turn @ metric[..., OBJ_ROT].reshape(2, 5, 3, 3)).reshape(2, 5, 9)
    out = run(DiffusionObjective(contact_weight=0, fk_weight=0), constant_model(rep.normalise(pred_metric)), batch, rep)

    errors = []
    for b in range(2):
        for t in range(int(batch["lengths"][b])):
            for x, sign in ((pred_metric, 1), (metric, -1)):
                rot = x[b, t, OBJ_ROT].reshape(3, 3) @ batch["obj_rot_ref"][b]
                points = (rot @ batch["object_points"][b].T).T + x[b, t, OBJ_COM]
                errors.append(sign * points)
    diffs = torch.stack(errors[0::2]) + torch.stack(errors[1::2])
    # the points are differences of metre-scale positions, so their rounding is relative to those positions
    scale = max(e.abs().max().item() for e in errors)
    assert_rounding_close(out.terms["object_points"], diffs.abs().mean(), n=2 * 3 + 3 + diffs.numel(), scale=scale)


def test_padding_does_not_change_the_loss() -> None:
    batch, rep = make_batch(2, 8, lengths=[8, 5], seed=4)
    model = TinyDenoiser(frames=12)
    t = torch.tensor([10, 700])
    noise = torch.randn(2, 12, 220, generator=torch.Generator().manual_seed(1))
    padded = {}
    for key, value in batch.items():
        if value.ndim >= 2 and value.shape[1] == 8 and key not in ("bps", "rest_offsets", "object_points"):
            extra = torch.zeros(value.shape[0], 4, *value.shape[2:], dtype=value.dtype)
            if key != "mask" and value.dtype == torch.bool:
                extra = torch.rand_like(extra.float()) > 0.5
            elif key != "mask":
                extra = 50 * torch.randn_like(extra)
            value = torch.cat([value, extra], dim=1)
        padded[key] = value
    padded["motion"][1, 5:] = 77.0  # garbage on frames the mask already excludes
    batch["motion"][1, 5:] = -3.0
    objective = DiffusionObjective()
    short = objective(model, batch, denormalise=rep.denormalise, timesteps=t, noise=noise[:, :8])
    long = objective(model, padded, denormalise=rep.denormalise, timesteps=t, noise=noise)
    # the model sees 12 frames instead of 8 (other blockings); the masked means sum other zeros
    n = fan_in(model) + noise.numel()
    for name in short.terms:
        assert_rounding_close(long.terms[name], short.terms[name], n=n, msg=name)
    assert_rounding_close(long.total, short.total, n=n + len(short.terms))


def test_weights_scale_and_disable_terms() -> None:
    batch, rep = make_batch(2, 6)
    model = TinyDenoiser(frames=6)
    base = run(DiffusionObjective(), model, batch, rep)
    expected = base.terms["simple"] + base.terms["contact"] + 0.5 * base.terms["fk"] + base.terms["object_points"]
    torch.testing.assert_close(base.total, expected)
    heavy = run(DiffusionObjective(contact_weight=2, fk_weight=3, object_points_weight=0.25), model, batch, rep)
    torch.testing.assert_close(heavy.total, base.terms["simple"] + 2 * base.terms["contact"]
                               + 3 * base.terms["fk"] + 0.25 * base.terms["object_points"])
    plain = DiffusionObjective(contact_weight=0, fk_weight=0, object_points_weight=0)
    out = plain(model, batch, generator=torch.Generator().manual_seed(0))  # no denormalise needed
    assert set(out.terms) == {"simple"}
    torch.testing.assert_close(out.total, base.terms["simple"])


def test_the_loss_backpropagates_into_the_model() -> None:
    batch, rep = make_batch(2, 6)
    model = TinyDenoiser(frames=6)
    run(DiffusionObjective(), model, batch, rep).total.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert model.text.weight.grad.abs().sum() > 0 and model.geometry.weight.grad.abs().sum() > 0


def test_condition_dropout_zeroes_what_the_model_sees() -> None:
    batch, rep = make_batch(4, 6)
    model = RecordingModel(TinyDenoiser(frames=6))
    run(DiffusionObjective(text_dropout=1.0, waypoint_dropout=1.0), model, batch, rep)
    _, _, seen = model.calls[-1]
    assert torch.equal(seen["text_embedding"], torch.zeros_like(batch["text_embedding"]))
    assert not seen["waypoint_mask"].any() and not seen["waypoints"].any()
    assert torch.equal(seen["bps"], batch["bps"])
    run(DiffusionObjective(), model, batch, rep)
    _, _, seen = model.calls[-1]
    assert torch.equal(seen["text_embedding"], batch["text_embedding"])
    assert DiffusionObjective(geometry_dropout=0.1, text_dropout=0.2).cfg_groups == ("text", "geometry")
    assert DiffusionObjective().cfg_groups == ()


def test_timesteps_and_noise_are_drawn_from_the_generator() -> None:
    batch, rep = make_batch(3, 6)
    model = TinyDenoiser(frames=6)
    a, b = run(DiffusionObjective(), model, batch, rep), run(DiffusionObjective(), model, batch, rep)
    assert torch.equal(a.timesteps, b.timesteps) and torch.equal(a.total, b.total)
    draws = DiffusionObjective()(model, batch, denormalise=rep.denormalise,
                                 generator=torch.Generator().manual_seed(5)).timesteps
    assert ((draws >= 0) & (draws < 1000)).all()


def test_bad_input_is_named() -> None:
    batch, rep = make_batch(2, 6)
    model = TinyDenoiser(frames=6)
    objective = DiffusionObjective()
    with pytest.raises(ValueError, match="denormalise= is required"):
        objective(model, batch)
    with pytest.raises(KeyError, match="rest_offsets"):
        objective(model, {k: v for k, v in batch.items() if k != "rest_offsets"}, denormalise=rep.denormalise)
    with pytest.raises(ValueError, match=r"batch\['motion'\] must have shape"):
        objective(model, {**batch, "motion": batch["motion"][..., :200]}, denormalise=rep.denormalise)
    with pytest.raises(ValueError, match="no valid frame"):
        objective(model, {**batch, "mask": torch.zeros(2, 6, dtype=torch.bool)}, denormalise=rep.denormalise)
    with pytest.raises(ValueError, match="timesteps must be"):
        objective(model, batch, denormalise=rep.denormalise, timesteps=torch.tensor([0, 1000]))
    with pytest.raises(ValueError, match="model output must have shape"):
        objective(lambda x, t, c: x[..., :10], batch, denormalise=rep.denormalise)
    with pytest.raises(ValueError, match="fk_weight must be >= 0"):
        DiffusionObjective(fk_weight=-1)
    with pytest.raises(ValueError, match="dropout must be in"):
        DiffusionObjective(text_dropout=2.0)


def test_the_earlier_denormalize_keyword_gives_the_same_loss() -> None:
    """``denormalize=`` (the US spelling of earlier releases) still works, with a DeprecationWarning, and computes
    the very loss of ``denormalise=``; passing both is refused."""
    batch, rep = make_batch(2, 6)
    model = constant_model(torch.zeros_like(batch["motion"]))
    new = run(DiffusionObjective(), model, batch, rep)
    with pytest.warns(DeprecationWarning, match="DiffusionObjective: denormalize= is deprecated, use denormalise="):
        old = DiffusionObjective()(model, batch, denormalize=rep.denormalise,
                                   generator=torch.Generator().manual_seed(0))
    assert set(old.terms) == set(new.terms) == {"simple", "contact", "fk", "object_points"}
    assert all(torch.equal(old.terms[k], new.terms[k]) for k in new.terms)
    with pytest.raises(TypeError, match="pass denormalise= only"):
        DiffusionObjective()(model, batch, denormalise=rep.denormalise, denormalize=rep.denormalise)
