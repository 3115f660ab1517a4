import pytest
import torch

from mamihoi.format.batch import BATCH_LIST_KEYS, HOIMotion, batch_to, validate_batch


def make_motion(B=2, T=5, P=3, **overrides):
    fields = dict(
        joints=torch.zeros(B, T, 24, 3),
        joint_rot=torch.eye(3).expand(B, T, 22, 3, 3).clone(),
        object_com=torch.zeros(B, T, 3),
        object_rot=torch.eye(3).expand(B, T, 3, 3).clone(),
        contacts=torch.zeros(B, T, 4),
        mask=torch.ones(B, T, dtype=torch.bool),
        object_index=torch.zeros(B, dtype=torch.long),
        object_scale=torch.ones(B),
        hand_points=torch.zeros(B, T, 2, P, 3),
        hand_points_source="proxy",
    )
    fields.update(overrides)
    return HOIMotion(**fields)


def make_batch(B=2, T=6):
    return {
        "motion": torch.zeros(B, T, 220), "waypoints": torch.zeros(B, T, 220),
        "waypoint_mask": torch.zeros(B, T, 220, dtype=torch.bool), "mask": torch.ones(B, T, dtype=torch.bool),
        "lengths": torch.full((B,), T), "bps": torch.zeros(B, 1024, 3), "bps_centre": torch.zeros(B, 3),
        "text_embedding": torch.zeros(B, 512), "rest_offsets": torch.zeros(B, 24, 3),
        "object_index": torch.zeros(B, dtype=torch.long), "object_scale": torch.ones(B),
        "object_points": torch.zeros(B, 100, 3), "obj_rot_ref": torch.eye(3).expand(B, 3, 3),
        "canon_rot": torch.eye(3).expand(B, 3, 3), "canon_trans": torch.zeros(B, 3),
        "window_start": torch.zeros(B, dtype=torch.long),
        "seq_name": ["a"] * B, "text": ["t"] * B, "object_name": ["box"] * B,
    }


def test_valid_motion_and_properties():
    m = make_motion()
    assert m.batch_size == 2 and m.num_frames == 5
    moved = m.to("cpu").detach()
    assert isinstance(moved, HOIMotion) and moved.hand_points_source == "proxy"
    assert make_motion(hand_points=None, hand_points_source=None).hand_points is None


def test_motion_errors_name_field_and_shapes():
    with pytest.raises(ValueError, match=r"HOIMotion\.joint_rot: expected shape \[B,T,22,3,3\], got \[2, 5, 24, 3, 3\]"):
        make_motion(joint_rot=torch.zeros(2, 5, 24, 3, 3))
    with pytest.raises(ValueError, match=r"HOIMotion\.object_com: expected shape \[2,5,3\].*got \[2, 4, 3\]"):
        make_motion(object_com=torch.zeros(2, 4, 3))
    with pytest.raises(TypeError, match=r"HOIMotion\.mask: expected a bool tensor"):
        make_motion(mask=torch.ones(2, 5))
    with pytest.raises(TypeError, match=r"HOIMotion\.object_index: expected a int tensor"):
        make_motion(object_index=torch.zeros(2))
    with pytest.raises(ValueError, match="hand_points_source"):
        make_motion(hand_points_source=None)
    with pytest.raises(ValueError, match="hand_points_source"):
        make_motion(hand_points=None, hand_points_source="smplx")
    with pytest.raises(TypeError, match=r"HOIMotion\.contacts: expected a torch.Tensor"):
        make_motion(contacts=[[0, 0, 0, 0]])


def test_validate_batch():
    batch = make_batch()
    assert validate_batch(batch) is batch
    assert batch_to(batch, "cpu")["motion"].device.type == "cpu"
    bad = make_batch()
    del bad["bps"]
    with pytest.raises(KeyError, match="bps"):
        validate_batch(bad)
    old = {("cond" if k == "waypoints" else k): v for k, v in make_batch().items()}
    with pytest.raises(KeyError, match=r"missing keys \['waypoints'\] \('cond' is now 'waypoints'\)"):
        validate_batch(old)
    bad = make_batch()
    bad["waypoints"] = torch.zeros(2, 7, 220)
    with pytest.raises(ValueError, match=r"HOIBatch\.waypoints: expected shape \[2,6,220\]"):
        validate_batch(bad)
    bad = make_batch()
    bad["waypoint_mask"] = torch.zeros(2, 6, 220)
    with pytest.raises(TypeError, match="waypoint_mask"):
        validate_batch(bad)
    bad = make_batch()
    bad[BATCH_LIST_KEYS[0]] = ["only one"]
    with pytest.raises(ValueError, match="seq_name"):
        validate_batch(bad)
