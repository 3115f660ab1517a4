"""Generation past one window on the tiny checkpoint (window 32): frames, the windows' conditioning by value
(through a recording window sampler), seeds, and the single-window path left as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.data.windows import from_canonical
from mamihoi.diffusion.long_sequence import plan_windows

N = 300
WAYPOINTS = [(50, 0.3, 0.1), (120, 0.8, 0.3), (200, 1.2, 0.6), (280, 1.4, 0.9)]
FAST = {"steps": 2}


@pytest.fixture(scope="module")
def recorded(pipe):
    """A batched 300-frame call (seeds 5 and 6) and every window batch its sampler was given."""
    calls = []
    original = pipe.window_sampler

    def recording(sampler, seeds):
        inner = original(sampler, seeds)

        def sample_window(batch, known, known_mask, index):
            calls.append({key: value for key, value in batch.items()})
            return inner(batch, known, known_mask, index)

        return sample_window

    pipe.window_sampler = recording
    try:
        result = pipe("push the box along the path", "smallbox", waypoints=WAYPOINTS, num_frames=N, seed=[5, 6],
                      **FAST)
    finally:
        del pipe.window_sampler
    return result, calls


def test_a_long_request_returns_every_frame(pipe, recorded):
    result, calls = recorded
    starts, _ = plan_windows(N, pipe.window, 10)
    assert len(calls) == len(starts) and [int(c["window_start"][0]) for c in calls] == starts
    a = result.arrays[0]
    assert a["global_jpos"].shape == (N, 24, 3) and a["obj_rot"].shape == (N, 3, 3) and a["contacts"].shape == (N, 4)
    assert np.isfinite(a["global_jpos"]).all() and result.sample is None and result.inputs[0]["overlap"] == 10
    np.testing.assert_array_equal(a["waypoint_frames"], [0] + [f for f, _, _ in WAYPOINTS] + [N - 1])
    np.testing.assert_allclose(a["waypoints"][1:-1, :2], [xy for _, *xy in WAYPOINTS], atol=1e-6)


def test_waypoints_reach_the_windows_at_their_frames(pipe, recorded):
    """Each window is conditioned on exactly the path points past its known frames, by value: its denormalised
    condition mapped back to the world by its canonical transform is the user's waypoint (x, y) at its frame, and
    the end (x, y, z) at frame N - 1."""
    result, calls = recorded
    rep = pipe.module.representation
    end = np.asarray(result.inputs[0]["end"])
    seen = {}
    _, known = plan_windows(N, pipe.window, 10)
    for call, n_known in zip(calls, known):
        s = int(call["window_start"][0])
        given = call["waypoint_mask"][:, :, 0:3]
        com = from_canonical(rep.denormalise(call["waypoints"])[..., 0:3], call["canon_rot"], call["canon_trans"])
        for b in range(2):
            frames = torch.nonzero(given[b, 1:, 0]).flatten() + 1
            assert bool((frames >= max(n_known, 1)).all())  # nothing conditioned on the known frames but frame 0
            for f in frames.tolist():
                seen.setdefault(s + f, []).append(com[b, f].numpy())
                assert bool(given[b, f, 1]) and bool(given[b, f, 2]) == (s + f == N - 1)
    want = {f: (x, y) for f, x, y in WAYPOINTS}
    assert set(seen) == set(want) | {N - 1}
    for f, values in seen.items():
        for value in values:
            if f == N - 1:
                np.testing.assert_allclose(value, end, atol=1e-4)
            else:
                np.testing.assert_allclose(value[:2], want[f], atol=1e-4)


def test_same_seed_same_long_sequence(pipe, recorded, sampling_terms):
    result, _ = recorded
    alone = pipe("push the box along the path", "smallbox", waypoints=WAYPOINTS, num_frames=N, seed=6, **FAST)
    # alone against in a batch of two, window after window
    n = sampling_terms(FAST["steps"], windows=len(plan_windows(N, pipe.window, result.inputs[1]["overlap"])[0]))
    assert_rounding_close(alone.arrays[0]["global_jpos"], result.arrays[1]["global_jpos"], n=n)
    assert_rounding_close(alone.arrays[0]["obj_com"], result.arrays[1]["obj_com"], n=n)
    assert np.abs(result.arrays[0]["global_jpos"] - result.arrays[1]["global_jpos"]).max() > 1e-3


def test_one_window_takes_the_single_window_path_and_the_long_one_agrees(pipe, monkeypatch, sampling_terms):
    """N <= window never reaches the long path; the long path on one window builds the same conditioning and
    noise, so it gives the same sample (its conditioning is the single window's)."""
    from mamihoi.pipeline import HOIPipeline

    def refuse(*args, **kwargs):
        raise AssertionError("the long path was taken for a request within one window")

    captured = {}
    original = HOIPipeline.sample_window

    def capture(self, *args, **kwargs):
        captured["args"], captured["kwargs"] = args, kwargs
        return original(self, *args, **kwargs)

    monkeypatch.setattr(HOIPipeline, "sample_long", refuse)
    monkeypatch.setattr(HOIPipeline, "sample_window", capture)
    single = pipe("lift the box", "smallbox", waypoints=[(12, 0.3, 0.2)], num_frames=pipe.window, seed=3, **FAST)
    monkeypatch.undo()
    assert single.sample.shape == (1, pipe.window, 220)
    long = pipe.sample_long(*captured["args"], **captured["kwargs"])
    world = long["prediction"]
    n = sampling_terms(FAST["steps"])  # the long path's decoding (another order of the same transforms)
    assert_rounding_close(world.joints[0].numpy(), single.arrays[0]["global_jpos"], n=n)
    assert_rounding_close(world.object_com[0].numpy(), single.arrays[0]["obj_com"], n=n)


def test_bad_overlap_is_a_one_line_error(pipe):
    with pytest.raises(ValueError, match="overlap must be a whole number in 1..31") as error:
        pipe("lift", "smallbox", num_frames=100, overlap=32, **FAST)
    assert "\n" not in str(error.value)
