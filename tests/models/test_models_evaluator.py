"""The text-motion evaluator: its HOI features, padding, the contrastive loss, and CHOIS's checkpoint loader.

The loader test builds a state dict with the key names and shapes of lijiaman/chois_release
``t2m_eval/networks/modules.py`` (``MovementConvEncoder``, ``MotionEncoderBiGRUCo``, ``TextEncoderBiGRUCo``: the
parameter names below are read off those classes) and checks that every tensor lands where it should.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from tests._tolerance import assert_rounding_close
from mamihoi.body.rotations import axis_angle_to_matrix
from mamihoi.format.batch import HOIMotion
from mamihoi.models.chois_evaluator import POS_TAGS, GloveVocabulary, load_chois_evaluator
from mamihoi.models.evaluator import TextMotionEvaluator, contrastive_loss, hoi_motion_features

SMALL = dict(movement_hidden=8, movement_latent=8, motion_hidden=12, text_hidden=8, coemb_dim=6, text_dim=10)


def _motion(batch: int = 3, frames: int = 20, lengths: tuple[int, ...] = (20, 13, 9), seed: int = 0) -> HOIMotion:
    g = torch.Generator().manual_seed(seed)
    mask = torch.arange(frames)[None] < torch.tensor(lengths)[:, None]
    return HOIMotion(
        joints=torch.randn(batch, frames, 24, 3, generator=g),
        joint_rot=axis_angle_to_matrix(torch.randn(batch, frames, 22, 3, generator=g)),
        object_com=torch.randn(batch, frames, 3, generator=g),
        object_rot=axis_angle_to_matrix(torch.randn(batch, frames, 3, generator=g)),
        contacts=torch.zeros(batch, frames, 4), mask=mask,
        object_index=torch.zeros(batch, dtype=torch.long), object_scale=torch.ones(batch))


def test_hoi_features_follow_the_220_layout_and_are_relative_to_frame_0() -> None:
    motion = _motion()
    features = hoi_motion_features(motion)
    assert features.shape == (3, 20, 216)
    valid = motion.mask
    torch.testing.assert_close(features[..., 12:84][valid], motion.joints.reshape(3, 20, 72)[valid])
    torch.testing.assert_close(features[..., 84:90][valid], motion.joint_rot[..., 0, :2, :].reshape(3, 20, 6)[valid])
    torch.testing.assert_close(features[:, 0, 3:12], torch.eye(3).reshape(1, 9).expand(3, 9), atol=1e-6, rtol=0)
    assert (features[~valid] == 0).all()
    # a constant rotation of the object's rest frame (R_t -> R_t Q) leaves the relative rotation unchanged
    q = axis_angle_to_matrix(torch.tensor([0.3, -1.0, 0.5]))
    turned = HOIMotion(**{**motion.__dict__, "object_rot": motion.object_rot @ q})
    torch.testing.assert_close(hoi_motion_features(turned), features, atol=1e-5, rtol=0)


def test_padded_frames_do_not_change_the_motion_embedding() -> None:
    model = TextMotionEvaluator(**SMALL).eval()
    motion = _motion()
    noisy = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in motion.__dict__.items()}
    noisy["joints"][~motion.mask] = 1e3
    noisy["object_com"][~motion.mask] = -1e3
    a = model.encode_motion(motion)
    b = model.encode_motion(HOIMotion(**noisy))
    torch.testing.assert_close(a, b)
    shorter = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in motion.__dict__.items()}
    shorter["mask"][0, 16:] = False  # fewer valid frames: a different embedding
    assert not torch.allclose(model.encode_motion(HOIMotion(**shorter))[0], a[0])
    text, emb = model(motion, torch.randn(3, 10))
    assert text.shape == emb.shape == (3, 6)


def test_contrastive_loss_by_hand() -> None:
    text = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0]])
    motion = torch.tensor([[0.0, 1.0], [3.0, 0.0], [0.0, 0.0]])
    losses = contrastive_loss(text, motion, margin=4.0, shift=1)
    # positives: distances 1, 0, 1; negatives (text i, motion i+1): |t0-m1| = 3, |t1-m2| = 3, |t2-m0| = 0
    assert losses["loss_pos"].item() == pytest.approx(2 / 3)
    assert losses["loss_neg"].item() == pytest.approx((1 + 1 + 16) / 3)
    assert losses["loss"].item() == pytest.approx(2 / 3 + 6)
    with pytest.raises(ValueError, match="shift"):
        contrastive_loss(text, motion, shift=0)


def _chois_state(hidden: int = 6, latent: int = 5, motion_hidden: int = 7, text_hidden: int = 4, coemb: int = 3,
                 word: int = 9) -> dict[str, dict[str, torch.Tensor]]:
    """Random tensors under the parameter names of CHOIS's three evaluator modules."""
    g = torch.Generator().manual_seed(1)

    def r(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g)

    def gru(inp: int, h: int) -> dict[str, torch.Tensor]:
        out = {}
        for suffix in ("", "_reverse"):
            out |= {f"gru.weight_ih_l0{suffix}": r(3 * h, inp), f"gru.weight_hh_l0{suffix}": r(3 * h, h),
                    f"gru.bias_ih_l0{suffix}": r(3 * h), f"gru.bias_hh_l0{suffix}": r(3 * h)}
        return out

    def head(h: int) -> dict[str, torch.Tensor]:
        return {"output_net.0.weight": r(h, 2 * h), "output_net.0.bias": r(h), "output_net.1.weight": r(h),
                "output_net.1.bias": r(h), "output_net.3.weight": r(coemb, h), "output_net.3.bias": r(coemb),
                "hidden": r(2, 1, h)}

    return {
        "movement_encoder": {"main.0.weight": r(hidden, 72, 4), "main.0.bias": r(hidden),
                             "main.3.weight": r(latent, hidden, 4), "main.3.bias": r(latent),
                             "out_net.weight": r(latent, latent), "out_net.bias": r(latent)},
        "motion_encoder": {"input_emb.weight": r(motion_hidden, latent), "input_emb.bias": r(motion_hidden),
                           **gru(motion_hidden, motion_hidden), **head(motion_hidden)},
        "text_encoder": {"pos_emb.weight": r(word, 15), "pos_emb.bias": r(word),
                         "input_emb.weight": r(text_hidden, word), "input_emb.bias": r(text_hidden),
                         **gru(text_hidden, text_hidden), **head(text_hidden)},
        "epoch": 12,
    }


def test_chois_loader_takes_sizes_weights_and_statistics_from_the_files(tmp_path: Path) -> None:
    import joblib

    state = _chois_state()
    torch.save(state, tmp_path / "finest.tar")
    mean, std = np.linspace(-1, 1, 72), np.linspace(0.5, 2, 72)
    joblib.dump({"jpos_mean": mean, "jpos_std": std}, tmp_path / "t2m_mean_std_jpos.p")
    model = load_chois_evaluator(tmp_path / "finest.tar", tmp_path / "t2m_mean_std_jpos.p")
    for part in ("movement_encoder", "motion_encoder", "text_encoder"):
        loaded = getattr(model, part).state_dict()
        assert set(loaded) == set(state[part])
        for key, value in state[part].items():
            torch.testing.assert_close(loaded[key], value, msg=f"{part}.{key}")
    assert_rounding_close(model.jpos_std.double(), torch.from_numpy(std), n=1, dtype=torch.float32)
    joints = torch.randn(2, 16, 24, 3)
    lengths = torch.tensor([16, 12])
    got = model.encode_joints(joints, lengths)
    x = (joints.reshape(2, 16, 72) - torch.from_numpy(mean).float()) / torch.from_numpy(std).float()
    expected = model.motion_encoder(model.movement_encoder(x), lengths // 4)  # the standardisation is applied
    torch.testing.assert_close(got, expected)
    assert got.shape == (2, 3)
    assert model.encode_text(torch.randn(2, 5, 9), torch.eye(15)[:5].expand(2, 5, 15), torch.tensor([5, 3])).shape \
        == (2, 3)
    with pytest.raises(KeyError, match="no \\['text_encoder'\\]"):
        load_chois_evaluator({k: v for k, v in state.items() if k != "text_encoder"}, {"jpos_mean": mean,
                                                                                       "jpos_std": std})


def test_glove_vocabulary_pads_like_the_reference(tmp_path: Path) -> None:
    words = ["sos", "eos", "unk", "person", "lift", "box"]
    np.save(tmp_path / "our_vab_data.npy", np.arange(len(words) * 3, dtype=np.float32).reshape(-1, 3))
    (tmp_path / "our_vab_words.pkl").write_bytes(pickle.dumps(words))
    (tmp_path / "our_vab_idx.pkl").write_bytes(pickle.dumps({w: i for i, w in enumerate(words)}))
    vocabulary = GloveVocabulary(tmp_path)
    vectors, pos, length = vocabulary.encode(["person/NOUN", "lift/VERB", "the/DET", "box/NOUN"])
    assert vectors.shape == (32, 3) and pos.shape == (32, 15) and length == 6
    assert vectors[0, 0] == 0 and vectors[5, 0] == 3 and vectors[31, 0] == 6  # sos ... eos, then unk
    tags = [POS_TAGS[i] for i in pos.argmax(-1)[:6]]
    assert tags == ["OTHER", "NOUN", "Act_VIP", "OTHER", "Obj_VIP", "OTHER"]  # "the" is not in the vocabulary
    assert vocabulary.encode(["lift/VERB"] * 40)[2] == 32  # cropped to 30 tokens + sos + eos
    with pytest.raises(FileNotFoundError, match="our_vab_data.npy"):
        GloveVocabulary(tmp_path / "nowhere")
