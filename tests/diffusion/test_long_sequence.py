"""Long sequences from overlapping windows: window plan, frame changes, seams, and a tiny trained model end to end.

The stub window sampler walks the body and the object on a circle about a pivot fixed in each window's canonical
frame (a yaw rotation of omega per frame). The canonical transform is equivariant under yaw rotations about
world points, so a correct stitcher yields one rigid circle walk in the world: frame t is frame 0 turned by
omega * t about the world pivot, whatever the window plan. Frame changes that were wrong anywhere (heading,
translation, the 6D rows, the relative object rotation) would bend that path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mamihoi.body.rotations import axis_angle_to_matrix, matrix_to_rot6d, rotation_z
from mamihoi.format.representation import MinMaxStats, Representation
from mamihoi.data.windows import (
    FrameStore, WindowIndex, canonical_transform, from_canonical, gather_windows, rotations_to_canonical,
)
from mamihoi.diffusion.long_sequence import (
    LongSequenceInputs, default_waypoint_mask, plan_windows, sample_long_sequence, seam_speed_ratio,
    window_to_world, world_to_window,
)

OMEGA, PIVOT = 0.03, (0.2, 0.9)  # rad per frame; pivot (x, y) in each window's canonical frame, metres


class FixedBPS:
    """BPS stand-in: the object's canonical centre and rotation flattened (enough to see they are passed)."""

    def bps(self, object_index, scale, rot, centre):
        return torch.cat([centre[:, None, :], rot], dim=1).float()


def _stats() -> MinMaxStats:
    g = torch.Generator().manual_seed(1)
    return MinMaxStats(min=-1.5 - torch.rand(75, generator=g), max=1.5 + torch.rand(75, generator=g))


def _inputs(B: int, N: int, overlap: int, window: int) -> LongSequenceInputs:
    g = torch.Generator().manual_seed(2)
    rnd = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    joints = rnd(B, 24, 3) * 0.3 + torch.tensor([1.0, -2.0, 0.9])
    mask = default_waypoint_mask(N, window, overlap, (8, 16, 24))[None].expand(B, N, 3).clone()
    return LongSequenceInputs(
        joints0=joints, joint_rot0=axis_angle_to_matrix(rnd(B, 22, 3)), object_com0=joints[:, 0] + 0.4,
        object_rot0=axis_angle_to_matrix(rnd(B, 3)), waypoints=rnd(B, N, 3), waypoint_mask=mask,
        text_embedding=rnd(B, 8), rest_offsets=rnd(B, 24, 3) * 0.1, trans2joint=rnd(B, 3) * 0.05,
        object_index=torch.zeros(B, dtype=torch.long), object_scale=torch.ones(B), object_points=rnd(B, 5, 3))


class CircleStub:
    """Returns the known frames where known, elsewhere frame 0 of the condition turned by OMEGA * t about PIVOT
    (canonical frame); records every call."""

    def __init__(self, representation: Representation) -> None:
        self.rep, self.calls = representation, []

    def __call__(self, batch, known, known_mask, index):
        self.calls.append({"batch": batch, "known": known, "known_mask": known_mask, "index": index})
        B, W = batch["mask"].shape
        raw0 = self.rep.denormalise(batch["waypoints"][:, 0])  # frame 0: object and human given in full
        angle = OMEGA * torch.arange(W, dtype=torch.float32)
        cos, sin = torch.cos(angle), torch.sin(angle)
        turn = torch.zeros(W, 3, 3)
        turn[:, 0, 0], turn[:, 0, 1], turn[:, 1, 0], turn[:, 1, 1], turn[:, 2, 2] = cos, -sin, sin, cos, 1.0
        pivot = torch.tensor([PIVOT[0], PIVOT[1], 0.0])

        def points(p):  # [B, ..., 3] -> [B, W, ..., 3]
            return torch.einsum("wij,b...j->bw...i", turn, p - pivot) + pivot

        def rows(six):  # 6D rows of G [B, J, 6] -> rows of turn @ G [B, W, J, 6]
            r = six.reshape(B, -1, 2, 3)
            return torch.einsum("wij,bkjc->bwkic", turn[:, :2, :2], r).reshape(B, W, -1, 6)

        raw = torch.cat([points(raw0[:, 0:3]), turn[None].expand(B, W, 3, 3).reshape(B, W, 9),
                         points(raw0[:, 12:84].reshape(B, 24, 3)).reshape(B, W, 72), rows(raw0[:, 84:216]).reshape(
                             B, W, 132), torch.full((B, W, 4), 0.5)], dim=-1)
        x0 = torch.where(known_mask, known, self.rep.normalise(raw))
        return x0 * batch["mask"][..., None]


def _circle_truth(inputs: LongSequenceInputs, N: int) -> dict:
    """Frame t = frame 0 turned by OMEGA t about the pivot, mapped to the world by the start's canonical frame."""
    rot, trans = canonical_transform(inputs.joints0, matrix_to_rot6d(inputs.joint_rot0)[:, 0], inputs.trans2joint)
    pivot = from_canonical(torch.tensor([[PIVOT[0], PIVOT[1], 0.0]]).expand(len(rot), 3)[:, None], rot, trans)[:, 0]
    turn = rotation_z(OMEGA * torch.arange(N, dtype=torch.float32))  # [N, 3, 3]

    def points(p):
        return torch.einsum("tij,b...j->bt...i", turn, p - pivot.reshape(-1, *[1] * (p.dim() - 2), 3)) \
            + pivot.reshape(-1, 1, *[1] * (p.dim() - 2), 3)

    return {"joints": points(inputs.joints0), "com": points(inputs.object_com0),
            "joint_rot": torch.einsum("tij,bkjl->btkil", turn, inputs.joint_rot0),
            "object_rot": torch.einsum("tij,bjl->btil", turn, inputs.object_rot0)}


@pytest.mark.parametrize("N,W,overlap,count", [(600, 120, 10, 6), (230, 120, 10, 2), (231, 120, 10, 3),
                                               (120, 120, 10, 1), (7, 120, 10, 1), (100, 32, 5, 4)])
def test_window_plan_counts_and_covers(N, W, overlap, count):
    starts, known = plan_windows(N, W, overlap)
    assert len(starts) == count == (1 if N <= W else 1 + math.ceil((N - W) / (W - overlap)))
    assert starts[0] == 0 and known[0] == 0 and starts[-1] == max(N - W, 0)
    for k in range(1, count):  # every window knows what the previous ones generated, at least `overlap` frames
        assert known[k] == starts[k - 1] + W - starts[k] >= overlap
    assert starts[:-1] == list(range(0, (count - 1) * (W - overlap), W - overlap))


@pytest.mark.parametrize("N", [120, 230, 340, 560, 600])
def test_window_plan_is_the_release_loop_where_it_covers_every_frame(N):
    """lijiaman/chois_release manip/model/transformer_object_motion_cond_diffusion.py,
    p_sample_loop_sliding_window_w_canonical: windows at ``range(0, N, W - overlap)``, stopping at the first that
    would run past the end (its frames are dropped). Where that loop covers every frame, the plans agree; elsewhere
    ours moves the last window back to end at N - 1 (560: the release would stop at frame 549)."""
    W, overlap = 120, 10
    release = []
    for t in range(0, N, W - overlap):
        if t + W > N:
            break
        release.append(t)
    starts, _ = plan_windows(N, W, overlap)
    if release[-1] + W == N:
        assert starts == release
    else:
        assert starts[:-1] == release and starts[-1] == N - W > release[-1]


@pytest.mark.parametrize("args,needle", [((100, 32, 32), "overlap"), ((100, 32, 40), "overlap"),
                                         ((100, 32, 0), "overlap"), ((0, 32, 5), "num_frames"),
                                         ((-3, 32, 5), "num_frames"), ((100, 1, 0), "window")])
def test_bad_arguments_give_one_line_errors(args, needle):
    with pytest.raises(ValueError, match=needle) as info:
        plan_windows(*args)
    assert "\n" not in str(info.value)


def test_bad_inputs_are_named():
    inputs = _inputs(2, 50, 5, 32)
    rep = Representation(_stats())
    inputs.trans2joint = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="trans2joint"):
        sample_long_sequence(CircleStub(rep), inputs, FixedBPS(), window=32, overlap=5, representation=rep)
    inputs = _inputs(2, 50, 5, 32)
    inputs.waypoint_mask[0, 10, 0] = not bool(inputs.waypoint_mask[0, 10, 1])
    with pytest.raises(ValueError, match="x and y"):
        sample_long_sequence(CircleStub(rep), inputs, FixedBPS(), window=32, overlap=5, representation=rep)
    with pytest.raises(ValueError, match="representation"):
        sample_long_sequence(CircleStub(rep), _inputs(2, 50, 5, 32), FixedBPS(), window=32, overlap=5)


def test_canonical_round_trip_and_agreement_with_gather_windows():
    g = torch.Generator().manual_seed(3)
    T = 9
    rot6d = matrix_to_rot6d(axis_angle_to_matrix(torch.randn(T, 22, 3, generator=g)))
    store = FrameStore(joints=torch.randn(T, 24, 3, generator=g), joint_rot6d=rot6d,
                       object_com=torch.randn(T, 3, generator=g),
                       object_rot=axis_angle_to_matrix(torch.randn(T, 3, generator=g)),
                       contacts=torch.rand(T, 4, generator=g), seq_offset=torch.tensor([0]),
                       seq_length=torch.tensor([T]))
    rot, trans = canonical_transform(store.joints[:1], rot6d[:1, 0], torch.randn(1, 3, generator=g))
    index = WindowIndex(seq_index=torch.tensor([0]), start=torch.tensor([0]), length=torch.tensor([T]),
                        canon_rot=rot, canon_trans=trans)
    expected = gather_windows(store, index, window=T)
    world = {"joints": store.joints[None], "rot6d": rot6d[None], "com": store.object_com[None],
             "obj_rot": store.object_rot[None], "contacts": store.contacts[None]}
    ref = rotations_to_canonical(store.object_rot[:1], rot)
    raw = world_to_window(world, rot, trans, ref)
    torch.testing.assert_close(raw, expected["features"], atol=1e-5, rtol=0)
    back = window_to_world(raw, rot, trans, ref)
    for key, value in world.items():
        torch.testing.assert_close(back[key], value, atol=1e-5, rtol=0)


@pytest.mark.parametrize("N,W,overlap", [(100, 32, 5), (75, 32, 8), (20, 32, 5), (32, 32, 5)])
def test_stub_circle_walk_is_one_rigid_motion_in_the_world(N, W, overlap):
    B = 2
    rep = Representation(_stats())
    inputs = _inputs(B, N, overlap, W)
    stub = CircleStub(rep)
    out = sample_long_sequence(stub, inputs, FixedBPS(), window=W, overlap=overlap, representation=rep)
    starts, known = plan_windows(N, W, overlap)
    assert out.starts == tuple(starts) and out.known == tuple(known) and len(stub.calls) == len(starts)
    assert out.motion.joints.shape == (B, N, 24, 3) and bool(out.motion.mask.all())
    truth = _circle_truth(inputs, N)
    torch.testing.assert_close(out.motion.joints, truth["joints"], atol=2e-4, rtol=0)
    torch.testing.assert_close(out.motion.object_com, truth["com"], atol=2e-4, rtol=0)
    torch.testing.assert_close(out.motion.joint_rot, truth["joint_rot"], atol=2e-4, rtol=0)
    torch.testing.assert_close(out.motion.object_rot, truth["object_rot"], atol=2e-4, rtol=0)
    assert bool((out.motion.contacts == 0.5).all())
    for k, call in enumerate(stub.calls):
        assert call["index"] == k
        frames = call["known_mask"].any(dim=-1)
        assert bool((frames == (torch.arange(W) < known[k])[None]).all())  # known: exactly the first known[k] frames
        assert bool((call["known_mask"] == frames[..., None]).all())  # ... and all 220 channels of them
        assert int(call["batch"]["lengths"][0]) == min(W, N - starts[k])


def test_overlap_frames_equal_the_previous_window_after_the_frame_change():
    N, W, overlap, B = 100, 32, 5, 2
    rep = Representation(_stats())
    stub = CircleStub(rep)
    out = sample_long_sequence(stub, _inputs(B, N, overlap, W), FixedBPS(), window=W, overlap=overlap,
                               representation=rep)
    for k in range(1, len(out.starts)):
        s, n = out.starts[k], out.known[k]
        prev_s = out.starts[k - 1]
        prev = window_to_world(rep.denormalise(out.window_samples[k - 1]), out.canon_rot[:, k - 1],
                               out.canon_trans[:, k - 1], stub.calls[k - 1]["batch"]["obj_rot_ref"])
        mine = window_to_world(rep.denormalise(out.window_samples[k][:, :n]), out.canon_rot[:, k],
                               out.canon_trans[:, k], stub.calls[k]["batch"]["obj_rot_ref"])
        lo = max(s, prev_s)  # the last window may start before the previous one: compare where both have frames
        for key in ("joints", "com", "rot6d", "obj_rot", "contacts"):
            torch.testing.assert_close(mine[key][:, lo - s:], prev[key][:, lo - prev_s:s + n - prev_s],
                                       atol=1e-5, rtol=0)
        # the stitched result keeps the earlier windows' world frames on the overlap: exact continuity
        torch.testing.assert_close(out.motion.joints[:, s:s + n], mine["joints"], atol=1e-5, rtol=0)


def test_waypoints_reach_each_window_in_its_canonical_frame():
    N, W, overlap, B = 100, 32, 5, 2
    rep = Representation(_stats())
    inputs = _inputs(B, N, overlap, W)
    stub = CircleStub(rep)
    out = sample_long_sequence(stub, inputs, FixedBPS(), window=W, overlap=overlap, representation=rep)
    for k, call in enumerate(stub.calls):
        s, n, length = out.starts[k], max(out.known[k], 1), int(call["batch"]["lengths"][0])
        waypoints, given_mask = call["batch"]["waypoints"], call["batch"]["waypoint_mask"]
        expected = torch.zeros(B, W, 3, dtype=torch.bool)
        expected[:, n:length] = inputs.waypoint_mask[:, s + n:s + length]
        assert bool((given_mask[:, :, 0:3][:, 1:] == expected[:, 1:]).all())
        assert bool(given_mask[:, 0, :216].all()) and not bool(given_mask[:, :, 216:].any())
        com = rep.denormalise(waypoints)[..., 0:3]
        world = from_canonical(com, out.canon_rot[:, k], out.canon_trans[:, k])
        given = expected[..., 0]
        torch.testing.assert_close(world[given][:, :2], inputs.waypoints[:, s:s + W][given][:, :2], atol=1e-5, rtol=0)


def test_per_window_text_and_its_count():
    N, W, overlap, B = 100, 32, 5, 2
    rep = Representation(_stats())
    inputs = _inputs(B, N, overlap, W)
    inputs.text_embedding = torch.arange(4.0)[None, :, None].expand(B, 4, 8).clone()
    stub = CircleStub(rep)
    sample_long_sequence(stub, inputs, FixedBPS(), window=W, overlap=overlap, representation=rep)
    assert [float(c["batch"]["text_embedding"][0, 0]) for c in stub.calls] == [0.0, 1.0, 2.0, 3.0]
    inputs.text_embedding = inputs.text_embedding[:, :3]
    with pytest.raises(ValueError, match="K = 4"):
        sample_long_sequence(stub, inputs, FixedBPS(), window=W, overlap=overlap, representation=rep)


def _seam_ratio_by_hand(joints: np.ndarray, seams, fps: float, q: float) -> list[float]:
    out = []
    for seq in joints:
        seam_speeds, other = [], []
        for t in range(seq.shape[0] - 1):
            for j in range(seq.shape[1]):
                v = math.sqrt(sum((seq[t + 1, j, c] - seq[t, j, c]) ** 2 for c in range(3))) * fps
                (seam_speeds if t in seams else other).append(v)
        out.append(max(seam_speeds) / float(np.quantile(np.array(other), q)))
    return out


def test_seam_speed_ratio_against_a_hand_computation():
    g = torch.Generator().manual_seed(4)
    joints = torch.cumsum(torch.randn(3, 40, 5, 3, generator=g) * 0.01, dim=1)
    joints[1, 21:] += 0.2  # a step at the seam (20, 21) of sequence 1
    got = seam_speed_ratio(joints, [20, 31], fps=30.0, quantile=0.99)
    expected = _seam_ratio_by_hand(joints.double().numpy(), {20, 31}, 30.0, 0.99)
    torch.testing.assert_close(got.ratio.double(), torch.tensor(expected, dtype=torch.float64), rtol=1e-5, atol=0)
    assert float(got.ratio[1]) > 3.0 > float(got.ratio[0])
    with pytest.raises(ValueError, match="seams"):
        seam_speed_ratio(joints, [39])


# ------------------------------------------------------------------------------ a tiny trained model, end to end
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(module, test dataset, geometry) after a few training steps of a tiny model on the tiny synthetic set
    (BPS at each window's frame 0, as the long sequences compute it)."""
    import lightning as L

    from tests.lightning._lt_fixtures import datamodule, shared_dataset, tiny_denoiser
    from mamihoi.diffusion import DiffusionSampler
    from mamihoi.lightning import EvaluationOptions, HOIDiffusionModule

    torch.manual_seed(0)
    dm = datamodule(shared_dataset(tmp_path_factory), bps={"frame": "first"})
    fast = DiffusionSampler(sampler="dpmpp", steps=3)
    module = HOIDiffusionModule(tiny_denoiser(dropout=0.0), val_sampler=fast, test_sampler=fast,
                                evaluation=EvaluationOptions(sample_every_n_epochs=0, waypoint_frames=(8, 16, 24),
                                                              sampling_progress=False))
    L.Trainer(accelerator="cpu", max_steps=4, logger=False, enable_progress_bar=False, enable_model_summary=False,
              enable_checkpointing=False, limit_val_batches=0, default_root_dir=str(tmp_path_factory.mktemp("ls"))
              ).fit(module, dm)
    dm.setup("test")
    return module.eval(), dm.datasets["test"], dm.datasets["test"].geometry


def test_one_window_equals_the_module_sampling_the_dataset_window(trained):
    from mamihoi.diffusion.long_sequence import inputs_from_dataset

    module, dataset, geometry = trained
    rows = [0, 1]
    W = dataset.config.window
    inputs, _ = inputs_from_dataset(dataset, rows, W, overlap=5)
    out = sample_long_sequence(module, inputs, geometry, window=W, overlap=5)
    batch = dataset.__getitems__(rows)
    direct = module.representation.decode(module.sample(batch, module.predict_sampler, stage="predict",
                                                        guided=True), batch)
    world = from_canonical(direct.joints, batch["canon_rot"], batch["canon_trans"])
    torch.testing.assert_close(out.motion.joints, world, atol=1e-4, rtol=0)
    com = from_canonical(direct.object_com, batch["canon_rot"], batch["canon_trans"])
    torch.testing.assert_close(out.motion.object_com, com, atol=1e-4, rtol=0)


def test_long_sequence_of_the_trained_model_and_its_seam_statistic(trained):
    from mamihoi.diffusion.long_sequence import inputs_from_dataset

    module, dataset, geometry = trained
    W, overlap = dataset.config.window, 5
    inputs, truth = inputs_from_dataset(dataset, [0, 1], 100, overlap=overlap)
    imposed = sample_long_sequence(module, inputs, geometry, window=W, overlap=overlap, crossfade=False)
    out = sample_long_sequence(module, inputs, geometry, window=W, overlap=overlap)
    assert out.motion.joints.shape == truth.joints.shape and bool(torch.isfinite(out.motion.joints).all())
    assert len(out.seams) == len(plan_windows(100, W, overlap)[0]) - 1

    def own_joints(seq, k, n):
        raw = module.representation.denormalise(seq.window_samples[k][:, :n])
        return from_canonical(raw[..., 12:84].reshape(2, n, 24, 3), seq.canon_rot[:, k], seq.canon_trans[:, k])

    for k in range(1, len(out.starts)):
        s, n = out.starts[k], out.known[k]
        # crossfade=False: the known frames of every later window are exactly imposed
        torch.testing.assert_close(own_joints(imposed, k, n), imposed.motion.joints[:, s:s + n], atol=1e-4, rtol=0)
        # crossfade: the last known frame is the window's own, and the frames before it keep the earlier windows'
        # values (weight 0 at the first known frame)
        torch.testing.assert_close(own_joints(out, k, n)[:, -1], out.motion.joints[:, s + n - 1], atol=1e-4, rtol=0)
    torch.testing.assert_close(out.motion.joints[:, :out.starts[1] + 1], imposed.motion.joints[:, :out.starts[1] + 1],
                               atol=1e-5, rtol=0)
    n = out.known[1]  # the last step's x0 is the model's on the known frames, not the imposed values
    assert float((out.window_samples[1][:, :n] - imposed.window_samples[1][:, :n]).abs().max()) > 0
    got = seam_speed_ratio(out.motion.joints, out.seams)
    expected = _seam_ratio_by_hand(out.motion.joints.double().numpy(), set(out.seams), 30.0, 0.99)
    torch.testing.assert_close(got.ratio.double(), torch.tensor(expected, dtype=torch.float64), rtol=1e-4, atol=0)
