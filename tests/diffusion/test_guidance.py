"""Reconstruction guidance: each callable lowers its own cost, and leaves frames outside its gate alone."""

from __future__ import annotations

import pytest
import torch

from tests.diffusion._diffusion_toys import condition_keys, make_batch
from mamihoi.format.representation import CONTACTS, JOINT_POS
from mamihoi.diffusion.guidance import FeetOnFloorGuidance, HandObjectContactGuidance, ObjectAboveFloorGuidance
from mamihoi.diffusion.objective import object_points_world
from mamihoi.diffusion.samplers import sample

LHAND, RHAND, LFOOT, RFOOT = range(CONTACTS.start, CONTACTS.stop)


def toy(seed: int = 0):
    batch, rep = make_batch(2, 6, lengths=[6, 4], seed=seed)
    return batch, rep, batch["motion"].clone()


def joint_z(rep, x0, joint: int) -> torch.Tensor:
    return rep.denormalise(x0)[..., JOINT_POS.start + 3 * joint + 2]


def test_hand_contact_guidance_pulls_contact_hands_to_the_object() -> None:
    batch, rep, x0 = toy()
    x0[..., [LHAND, RHAND]] = 0.0
    x0[0, 1:4, RHAND] = 1.0  # right-hand contact on three frames of sequence 0
    guide = HandObjectContactGuidance.from_batch(batch, rep.denormalise, step_size=0.01)
    before = guide.cost(x0)
    after_x0 = guide(x0)
    after = guide.cost(after_x0)
    assert before[0] > 0 and after[0] < before[0]
    assert before[1] == 0 and after[1] == 0
    changed = (after_x0 != x0).any(dim=-1)
    assert changed[0, 1:4].all() and not changed[0, [0, 4, 5]].any() and not changed[1].any()


def test_hand_contact_cost_is_the_nearest_point_distance() -> None:
    batch, rep, x0 = toy()
    x0[..., [LHAND, RHAND]] = 0.0
    x0[1, 2, LHAND] = 1.0
    guide = HandObjectContactGuidance.from_batch(batch, rep.denormalise)
    metric = rep.denormalise(x0)[1, 2]
    points = object_points_world(metric[None], batch["object_points"][1:2], batch["obj_rot_ref"][1:2])[0]
    finger = metric[JOINT_POS].reshape(24, 3)[22]
    expected = (points - finger).norm(dim=-1).min()
    assert guide.cost(x0)[1].item() == pytest.approx(expected.item(), rel=1e-5)


def test_feet_guidance_lifts_penetrating_feet_and_pins_contact_feet() -> None:
    batch, rep, x0 = toy(seed=1)
    metric = rep.denormalise(x0)
    metric[0, :, JOINT_POS.start + 3 * 10 + 2] = -0.05  # left toe 5 cm below the floor, sequence 0
    metric[1, :, JOINT_POS.start + 3 * 11 + 2] = 0.10  # right toe 10 cm up, sequence 1
    x0 = rep.normalise(metric)
    x0[..., [LFOOT, RFOOT]] = 0.0
    x0[1, :2, RFOOT] = 1.0  # ... in contact on the first two frames
    guide = FeetOnFloorGuidance.from_batch(batch, rep.denormalise, step_size=0.01)
    before, moved = guide.cost(x0), guide(x0)
    after = guide.cost(moved)
    assert (after < before).all()
    assert (joint_z(rep, moved, 10)[0] > joint_z(rep, x0, 10)[0]).all()  # lifted
    assert (joint_z(rep, moved, 11)[1, :2] < joint_z(rep, x0, 11)[1, :2]).all()  # pulled down on contact
    torch.testing.assert_close(joint_z(rep, moved, 11)[1, 2:], joint_z(rep, x0, 11)[1, 2:])  # free frames
    assert before[0].item() == pytest.approx(0.05 * 6 * 1 + float(torch.relu(-joint_z(rep, x0, 11)[0]).sum()), rel=1e-4)


def test_object_floor_guidance_lifts_only_a_sunken_object() -> None:
    batch, rep, x0 = toy(seed=2)
    metric = rep.denormalise(x0)
    metric[0, :, 2] = -0.3  # COM 30 cm below the floor: the whole object is under it
    metric[1, :, 2] = 1.5  # far above it
    x0 = rep.normalise(metric)
    guide = ObjectAboveFloorGuidance.from_batch(batch, rep.denormalise, step_size=0.01, num_iterations=3)
    before, moved = guide.cost(x0), guide(x0)
    assert guide.cost(moved)[0] < before[0] and before[1] == 0
    assert torch.equal(moved[1], x0[1])


def test_guidance_in_the_sampler_keeps_feet_out_of_the_floor() -> None:
    """A model that always sinks the toes; guidance in the last steps lifts them."""
    batch, rep, target = toy(seed=3)
    metric = rep.denormalise(target)
    metric[..., JOINT_POS.start + 3 * 10 + 2] = -0.2
    sunk = rep.normalise(metric)
    model = lambda x_t, t, c: sunk  # noqa: E731
    guide = FeetOnFloorGuidance.from_batch(batch, rep.denormalise, step_size=0.05, num_iterations=5)
    kwargs = {"sampler": "ddim", "steps": 10, "generator": torch.Generator().manual_seed(0)}
    plain = sample(model, condition_keys(batch), target.shape, **kwargs)
    kwargs["generator"] = torch.Generator().manual_seed(0)
    guided = sample(model, condition_keys(batch), target.shape, guidance=[guide], guidance_last_k=3, **kwargs)
    assert guide.cost(guided).sum() < guide.cost(plain).sum()
    assert (joint_z(rep, guided, 10)[batch["mask"]] > joint_z(rep, plain, 10)[batch["mask"]]).all()


def test_bad_guidance_arguments_are_named() -> None:
    batch, rep, _ = toy()
    with pytest.raises(ValueError, match="step_size must be > 0"):
        FeetOnFloorGuidance(rep.denormalise, step_size=0)
    with pytest.raises(ValueError, match="object_points must be"):
        ObjectAboveFloorGuidance(rep.denormalise, batch["object_points"][0], batch["obj_rot_ref"])
    with pytest.raises(KeyError, match="object_points"):
        HandObjectContactGuidance.from_batch({"mask": batch["mask"]}, rep.denormalise)


def test_guidance_works_under_inference_mode() -> None:
    """Lightning's predict/test loops run under torch.inference_mode; guidance must still differentiate."""
    with torch.inference_mode():
        batch, rep, x0 = toy(seed=4)
        x0[..., [LHAND, RHAND]] = 1.0
        guide = HandObjectContactGuidance.from_batch(batch, rep.denormalise, step_size=0.01)
        moved = guide(x0)
    assert guide.cost(moved).sum() < guide.cost(x0.clone()).sum()


def test_the_earlier_denormalize_keyword_builds_the_same_guidance() -> None:
    """Every guidance class and ``from_batch`` still take ``denormalize=`` (deprecated): the guided x0 is the same."""
    from mamihoi.diffusion.release_guidance import ReleaseReconstructionGuidance

    batch, rep, x0 = toy(seed=1)
    x0[..., CONTACTS] = 1.0  # every gate open, so each cost moves x0
    builds = [
        (lambda **k: FeetOnFloorGuidance(mask=batch["mask"], step_size=0.01, **k), "FeetOnFloorGuidance"),
        (lambda **k: HandObjectContactGuidance.from_batch(batch, step_size=0.01, **k), "from_batch"),
        (lambda **k: ObjectAboveFloorGuidance(object_points=batch["object_points"], obj_rot_ref=batch["obj_rot_ref"],
                                              floor_height=10.0, step_size=0.01, **k), "ObjectAboveFloorGuidance"),
        (lambda **k: ReleaseReconstructionGuidance.from_batch(batch, **k), "ReleaseReconstructionGuidance"),
    ]
    for build, owner in builds:
        new = build(denormalise=rep.denormalise)
        with pytest.warns(DeprecationWarning, match=f"{owner}.*denormalize= is deprecated, use denormalise="):
            old = build(denormalize=rep.denormalise)
        args = (x0, 5) if getattr(new, "timestep_aware", False) else (x0,)
        moved = new(*args)
        assert not torch.equal(moved, x0), owner
        assert torch.equal(old(*args), moved), owner
