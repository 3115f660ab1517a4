"""The released reconstruction guidance against a slow re-derivation of the release's formulas.

DON738110198/MaMi-HOI train/trainer_control_GAPA_chois.py (apply_different_guidance_loss,
apply_hand_object_interaction_guidance_loss, apply_feet_floor_contact_guidance) and
manip/model/transformer_control_GAPA_motion_cond_diffusion.py (cosine_beta_schedule,
p_mean_variance_reconstruction_guidance, p_sample_loop_guided).
"""

from __future__ import annotations

import math

import torch

from tests._tolerance import assert_rounding_close
from tests.diffusion._diffusion_toys import condition_keys, make_batch
from mamihoi.format.representation import CONTACTS
from mamihoi.diffusion import ReleaseReconstructionGuidance, make_sampling_scheduler, sample
from mamihoi.diffusion.objective import fk_joints


def release_posterior_variance(t: int, steps: int = 1000, s: float = 0.008) -> float:
    """cosine_beta_schedule, then posterior_variance = betas (1 - abar_prev) / (1 - abar)."""
    f = [math.cos(((i / steps) + s) / (1 + s) * math.pi * 0.5) ** 2 for i in range(steps + 1)]
    abar_curve = [v / f[0] for v in f]
    betas = [min(max(1 - abar_curve[i + 1] / abar_curve[i], 0.0), 0.999) for i in range(steps)]
    abar, prod = [], 1.0
    for beta in betas:
        prod *= 1 - beta
        abar.append(prod)
    prev = 1.0 if t == 0 else abar[t - 1]
    return betas[t] * (1 - prev) / (1 - abar[t])


def release_loss(x0: torch.Tensor, batch: dict, rep) -> torch.Tensor:
    """The release's loss, one sequence and frame at a time (full windows: no padding)."""
    bsz, frames, _ = x0.shape
    metric = rep.denormalise(x0)
    feet, contact_terms, floor_terms = [], [], []
    consistency = torch.zeros(())
    labels = (x0[..., CONTACTS.start:CONTACTS.start + 2] > 0.95).float()
    for b in range(bsz):
        joints = fk_joints(metric[b], batch["rest_offsets"][b].expand(frames, 24, 3))  # [T,24,3]
        rel = metric[b, :, 3:12].reshape(frames, 3, 3)
        rot = rel @ batch["obj_rot_ref"][b]
        centre = metric[b, :, 0:3]
        points = torch.einsum("tij,pj->tpi", rot, batch["object_points"][b]) + centre[:, None]
        for t in range(frames):
            feet.append((torch.minimum(joints[t, 10, 2], joints[t, 11, 2]) - 0.02) ** 2)
            for h, joint in enumerate((22, 23)):
                d = (points[t] - joints[t, joint]).norm(dim=-1).min()
                contact_terms.append(torch.clamp(d * labels[b, t, h] - 0.02, min=0.0))
            floor_terms.append(torch.clamp(points[t, :, 2], max=0.0).abs())
    for h, joint in enumerate((22, 23)):
        total = torch.zeros(())
        for b in range(bsz):
            joints = fk_joints(metric[b], batch["rest_offsets"][b].expand(frames, 24, 3))
            rot = (metric[b, :, 3:12].reshape(frames, 3, 3) @ batch["obj_rot_ref"][b]).detach()
            u = torch.einsum("tji,tj->ti", rot, joints[:, joint] - metric[b, :, 0:3].detach())
            u = u / u.norm(dim=-1, keepdim=True)
            total = total + ((u @ u.T) * (labels[b, :, h][:, None] * labels[b, :, h][None, :])).sum()
        consistency = consistency + 1 - total / (bsz * frames * frames)
    loss_feet = bsz * torch.stack(feet).mean()
    loss_hoi = bsz * (torch.stack(contact_terms).mean() + consistency + 100 * torch.cat(floor_terms).mean())
    return loss_hoi * 10000 + loss_feet * 100000 * 3


def _toy():
    batch, rep = make_batch(2, 6, seed=2)
    x0 = batch["motion"].clone()
    x0[..., CONTACTS.start:CONTACTS.start + 2] = 0.0
    x0[0, 1:5, CONTACTS.start + 1] = 1.0  # right hand in contact on frames 1-4 of sequence 0
    x0[1, 0:3, CONTACTS.start] = 0.97
    return batch, rep, x0


def test_update_is_the_release_step() -> None:
    batch, rep, x0 = _toy()
    guide = ReleaseReconstructionGuidance.from_batch(batch, rep.denormalise)
    x = x0.clone().requires_grad_(True)
    reference = release_loss(x, batch, rep)
    # vectorised against per-sequence, per-frame loops: forward kinematics (3-term products along <= 24 joints),
    # the consistency sum over frame pairs and the means over sequences and frames
    bsz, frames, _ = x0.shape
    n = 3 * 24 + frames * frames + bsz * frames
    assert_rounding_close(guide.loss(x0), reference.detach(), n=n)
    (grad,) = torch.autograd.grad(reference, x)
    for t in (1, 5, 9):
        step = 1e3 * release_posterior_variance(t) * grad
        expected = (x0 - step).clamp(-1, 1)
        # the gradient's rounding is relative to the step's size (up to ~100 here), not to the clamped result
        assert_rounding_close(guide(x0, t), expected, n=2 * n, scale=step.abs().max().item(), msg=f"t={t}")
        assert (expected - x0).abs().max() > 0.05
    assert not torch.equal(guide(x0, 9), x0)


def test_inactive_outside_zero_to_ten() -> None:
    batch, rep, x0 = _toy()
    guide = ReleaseReconstructionGuidance.from_batch(batch, rep.denormalise)
    assert guide(x0, 0) is x0 and guide(x0, 10) is x0 and guide(x0, 500) is x0


def test_the_sampler_passes_the_timestep() -> None:
    batch, rep, _ = _toy()
    seen: list[int] = []

    class Recorder:
        timestep_aware = True

        def __call__(self, x0: torch.Tensor, t: int) -> torch.Tensor:
            seen.append(t)
            return x0

    zeros = lambda x_t, t, c: torch.zeros_like(x_t)  # noqa: E731
    sample(zeros, condition_keys(batch), (2, 6, 220), sampler="ddim", steps=50, guidance=[Recorder()],
           guidance_last_k=3, generator=torch.Generator().manual_seed(0))
    expected = [int(t) for t in make_sampling_scheduler("ddim", 50).timesteps[-3:]]
    assert seen == expected
