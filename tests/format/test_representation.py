"""220-d layout, min-max normalisation, state-dict round trip and decoding."""

from __future__ import annotations

import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.format.batch import HOIMotion
from mamihoi.format.representation import (
    CONTACTS,
    FEATURE_DIM,
    HUMAN,
    JOINT_POS,
    JOINT_ROT6D,
    NORMALISED_CHANNELS,
    OBJ_COM,
    OBJ_ROT,
    MinMaxStats,
    Representation,
    pack_features,
    project_to_rotation,
    unpack_features,
)

G = torch.Generator().manual_seed(0)


def _random_stats() -> MinMaxStats:
    lo = torch.randn(75, generator=G)
    return MinMaxStats(min=lo, max=lo + torch.rand(75, generator=G) + 0.1)


def _parts(B=2, T=5, dtype=torch.float64):
    return {
        "object_com": torch.randn(B, T, 3, generator=G, dtype=dtype),
        "object_rot_rel": axis_angle_to_matrix(torch.randn(B, T, 3, generator=G, dtype=dtype)),
        "joints": torch.randn(B, T, 24, 3, generator=G, dtype=dtype),
        "joint_rot": axis_angle_to_matrix(torch.randn(B, T, 22, 3, generator=G, dtype=dtype)),
        "contacts": (torch.rand(B, T, 4, generator=G) > 0.5).to(dtype),
    }


def test_layout_covers_220_disjointly():
    covered = torch.zeros(FEATURE_DIM, dtype=torch.int64)
    for s in (OBJ_COM, OBJ_ROT, JOINT_POS, JOINT_ROT6D, CONTACTS):
        covered[s] += 1
    assert covered.eq(1).all()
    assert HUMAN.stop - HUMAN.start == 204 and (HUMAN.start, HUMAN.stop) == (JOINT_POS.start, JOINT_ROT6D.stop)
    assert NORMALISED_CHANNELS == tuple(range(3)) + tuple(range(12, 84))


def test_pack_unpack_round_trip():
    parts = _parts()
    x = pack_features(**parts)
    assert x.shape == (2, 5, 220)
    back = unpack_features(x)
    for key in ("object_com", "object_rot_rel", "joints", "contacts"):
        torch.testing.assert_close(back[key], parts[key])
    torch.testing.assert_close(back["joint_rot6d"], parts["joint_rot"][..., :2, :].reshape(2, 5, 22, 6))
    with pytest.raises(ValueError, match="joints has shape"):
        pack_features(**{**parts, "joints": parts["joints"][..., :23, :]})


def test_normalise_maps_min_max_to_unit_interval_and_inverts():
    stats = _random_stats()
    rep = Representation(stats)
    x = torch.randn(3, 4, 220, generator=G)
    channels = list(NORMALISED_CHANNELS)
    x[0, 0, channels] = stats.min
    x[0, 1, channels] = stats.max
    n = rep.normalise(x)
    with pytest.warns(DeprecationWarning, match=r"Representation.normalize\(\) is deprecated, use normalise\(\)"):
        assert torch.equal(rep.normalize(x), n)  # the earlier (US) names stay for this release
    torch.testing.assert_close(n[0, 0, channels], -torch.ones(75))
    torch.testing.assert_close(n[0, 1, channels], torch.ones(75))
    other = [c for c in range(220) if c not in channels]
    assert torch.equal(n[..., other], x[..., other])  # rotations and contacts untouched
    torch.testing.assert_close(rep.denormalise(n), x)
    with pytest.warns(DeprecationWarning, match=r"Representation.denormalize\(\) is deprecated, use denormalise"):
        assert torch.equal(rep.denormalize(n), rep.denormalise(n))
    # the min-max formula, written out
    torch.testing.assert_close(n[..., channels], 2 * (x[..., channels] - stats.min) / (stats.max - stats.min) - 1)


def test_degenerate_channel_gives_no_nan():
    stats = _random_stats()
    stats.max[5] = stats.min[5]
    rep = Representation(stats)
    x = torch.zeros(1, 2, 220)
    x[..., NORMALISED_CHANNELS[5]] = stats.min[5]
    n = rep.normalise(x)
    assert torch.isfinite(n).all() and n[..., NORMALISED_CHANNELS[5]].eq(0).all()
    torch.testing.assert_close(rep.denormalise(n), x)


def test_identity_default_and_state_dict_round_trip():
    x = torch.randn(2, 3, 220, generator=G)
    assert torch.equal(Representation().normalise(x), x)
    rep = Representation(_random_stats())
    state = rep.state_dict()
    assert set(state) == {"stat_min", "stat_max"}
    fresh = Representation()
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh.normalise(x), rep.normalise(x))
    assert MinMaxStats.from_dict(rep.stats.to_dict()).max.equal(rep.stat_max)
    with pytest.raises(RuntimeError, match="Unexpected key"):
        fresh.load_state_dict({**state, "bogus": torch.zeros(1)})


def test_stats_validation_and_from_features():
    with pytest.raises(ValueError, match=r"MinMaxStats.min: expected a tensor of shape \[75\]"):
        MinMaxStats(min=torch.zeros(74), max=torch.ones(75))
    with pytest.raises(ValueError, match="NaN"):
        MinMaxStats(min=torch.full((75,), float("nan")), max=torch.ones(75))
    with pytest.raises(ValueError, match="max < min"):
        MinMaxStats(min=torch.ones(75), max=torch.zeros(75))
    x = torch.randn(2, 6, 220, generator=G)
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 3:] = False
    x[1, 3:] = 1e6  # padded frames must not count
    stats = MinMaxStats.from_features(x, mask)
    valid = torch.cat([x[0], x[1, :3]])[:, list(NORMALISED_CHANNELS)]
    torch.testing.assert_close(stats.max, valid.amax(0))
    with pytest.raises(ValueError, match=r"expected shape \[\.\.\., 220\]"):
        Representation().normalise(torch.zeros(2, 219))


def test_decode_recovers_ground_truth():
    B, T = 2, 5
    parts = _parts(B, T, torch.float32)
    rep = Representation(_random_stats())
    obj_ref = axis_angle_to_matrix(torch.randn(B, 3, generator=G))
    batch = {"obj_rot_ref": obj_ref, "mask": torch.ones(B, T, dtype=torch.bool),
             "object_index": torch.tensor([0, 1]), "object_scale": torch.tensor([1.0, 0.9])}
    motion = rep.decode(rep.normalise(pack_features(**parts)), batch)
    assert isinstance(motion, HOIMotion) and motion.hand_points is None
    # float32 round trip: min-max normalise and back (2 operations each way, rounding relative to the range's
    # bounds) for positions; rotations through 6D and Gram-Schmidt (norms, a dot and a cross product)
    bounds = max(rep.stats.min.abs().max().item(), rep.stats.max.abs().max().item())
    assert_rounding_close(motion.joints, parts["joints"], n=4, scale=bounds)
    assert_rounding_close(motion.object_com, parts["object_com"], n=4, scale=bounds)
    assert_rounding_close(motion.joint_rot, parts["joint_rot"], n=3 * 3)
    assert_rounding_close(motion.object_rot, parts["object_rot_rel"] @ obj_ref[:, None], n=3 * 3 + 3)
    assert torch.equal(motion.object_scale, batch["object_scale"])
    with pytest.raises(ValueError, match=r"obj_rot_ref'\]: expected shape \[2, 3, 3\]"):
        rep.decode(torch.zeros(B, T, 220), {**batch, "obj_rot_ref": obj_ref[:1]})


def test_project_to_rotation():
    R = axis_angle_to_matrix(torch.randn(10, 3, generator=G, dtype=torch.float64))
    torch.testing.assert_close(project_to_rotation(R), R)
    noisy = project_to_rotation(R + 0.1 * torch.randn(10, 3, 3, generator=G, dtype=torch.float64))
    torch.testing.assert_close(noisy @ noisy.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(10, 3, 3))
    torch.testing.assert_close(torch.linalg.det(noisy), torch.ones(10, dtype=torch.float64))
    reflected = project_to_rotation(-torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(torch.linalg.det(reflected), torch.tensor(1.0, dtype=torch.float64))
