"""CHOIS's released text-motion evaluator, rebuilt and loaded from its files (for numbers comparable to CHOIS).

CHOIS (lijiaman/chois_release ``t2m_eval``) scores motions with the text-to-motion evaluator of Guo et al. 2022
retrained on FullBodyManipulation: ``MovementConvEncoder(72 -> 512 -> 512)`` + ``MotionEncoderBiGRUCo(512, 1024,
512)`` over the 24 global joint positions (72 channels, standardised by a mean and std), and
``TextEncoderBiGRUCo(300 + 15, 512, 512)`` over GloVe word vectors with part-of-speech one-hots
(``networks/evaluator_wrapper.py``, ``build_models``). The files it needs, from the CHOIS release:

- ``finest.tar``: the checkpoint (``checkpoints/<dataset>/text_motion_features/model/finest.tar``) with the state
  dicts ``movement_encoder``, ``motion_encoder`` and ``text_encoder``;
- ``t2m_mean_std_jpos.p``: a joblib pickle ``{"jpos_mean": [72], "jpos_std": [72]}`` (the processed data folder);
- for the text stream, the GloVe vocabulary ``our_vab_data.npy``, ``our_vab_words.pkl``, ``our_vab_idx.pkl``
  (``utils/word_vectorizer.py``, ``WordVectorizer``) and captions tokenised as ``word/POS`` (spaCy tags, the
  annotation files' ``caption#tokens`` lines).

The layer sizes are read from the checkpoint's shapes. CHOIS feeds world-frame joints of whole windows; feed
:class:`~mamihoi.format.batch.HOIMotion` in the frame the statistics were computed in.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence

from mamihoi.format.batch import HOIMotion
from mamihoi.models.evaluator import MotionEncoderBiGRU, MovementConvEncoder, _projection

__all__ = ["POS_TAGS", "GloveTextEncoderBiGRU", "ChoisEvaluator", "GloveVocabulary", "load_chois_evaluator"]

#: the 15 part-of-speech classes of the one-hot, in the reference's order (``POS_enumerator``)
POS_TAGS: tuple[str, ...] = ("VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV", "Loc_VIP",
                             "Body_VIP", "Obj_VIP", "Act_VIP", "Desc_VIP", "OTHER")
_VIP_WORDS: dict[str, str] = {
    **dict.fromkeys("left right clockwise counterclockwise anticlockwise forward back backward up down straight "
                    "curve".split(), "Loc_VIP"),
    **dict.fromkeys("arm chin foot feet face hand mouth leg waist eye knee shoulder thigh".split(), "Body_VIP"),
    **dict.fromkeys("stair dumbbell chair window floor car ball handrail baseball basketball table box suitcase "
                    "trashcan monitor floorlamp tripod clothesstand".split(), "Obj_VIP"),
    **dict.fromkeys("walk run swing pick bring kick put squat throw hop dance jump turn stumble stop sit lift lower "
                    "raise wash stand kneel stroll rub bend balance flap jog shuffle lean rotate spin spread climb "
                    "move place slide push pull release drag scoot grab hold tilt flip grasp".split(), "Act_VIP"),
    **dict.fromkeys("slowly carefully fast careful slow quickly happy angry sad happily angrily sadly".split(),
                    "Desc_VIP"),
}


class GloveTextEncoderBiGRU(nn.Module):
    """Word vectors ``[B, L, word]`` + POS one-hots ``[B, L, pos]`` with lengths ``[B]`` -> ``[B, output]``
    (reference ``TextEncoderBiGRUCo``: parameter names match its state dict)."""

    def __init__(self, word_size: int = 300, pos_size: int = len(POS_TAGS), hidden_size: int = 512,
                 output_size: int = 512) -> None:
        super().__init__()
        self.pos_emb = nn.Linear(pos_size, word_size)
        self.input_emb = nn.Linear(word_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _projection(2 * hidden_size, hidden_size, output_size)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, word_embs: Tensor, pos_onehot: Tensor, lengths: Tensor) -> Tensor:
        emb = self.input_emb(word_embs + self.pos_emb(pos_onehot))
        packed = pack_padded_sequence(emb, lengths.cpu(), batch_first=True, enforce_sorted=False)
        _, last = self.gru(packed, self.hidden.expand(-1, emb.shape[0], -1).contiguous())
        return self.output_net(torch.cat([last[0], last[1]], dim=-1))


class ChoisEvaluator(nn.Module):
    """CHOIS's evaluator: joints ``[B, T, 24, 3]`` (metres) and GloVe captions -> co-embeddings ``[B, coemb]``."""

    jpos_mean: Tensor
    jpos_std: Tensor

    def __init__(self, *, movement_hidden: int = 512, movement_latent: int = 512, motion_hidden: int = 1024,
                 text_hidden: int = 512, coemb_dim: int = 512, word_size: int = 300, unit_length: int = 4) -> None:
        super().__init__()
        self.unit_length = unit_length
        self.movement_encoder = MovementConvEncoder(72, movement_hidden, movement_latent)
        self.motion_encoder = MotionEncoderBiGRU(movement_latent, motion_hidden, coemb_dim)
        self.text_encoder = GloveTextEncoderBiGRU(word_size, len(POS_TAGS), text_hidden, coemb_dim)
        self.register_buffer("jpos_mean", torch.zeros(72))
        self.register_buffer("jpos_std", torch.ones(72))

    def encode_joints(self, joints: Tensor, lengths: Tensor) -> Tensor:
        """Global joints ``[B, T, 24, 3]`` and frame counts ``[B]`` -> motion co-embeddings."""
        if joints.dim() != 4 or joints.shape[-2:] != (24, 3):
            raise ValueError(f"joints: expected [B, T, 24, 3], got {list(joints.shape)}")
        x = (joints.reshape(*joints.shape[:2], 72).to(self.jpos_mean.dtype) - self.jpos_mean) / self.jpos_std
        movements = self.movement_encoder(x)
        return self.motion_encoder(movements, torch.div(lengths, self.unit_length, rounding_mode="floor"))

    def encode_motion(self, motion: HOIMotion) -> Tensor:
        return self.encode_joints(motion.joints, motion.mask.sum(-1))

    def encode_text(self, word_embs: Tensor, pos_onehot: Tensor, lengths: Tensor) -> Tensor:
        return self.text_encoder(word_embs.to(self.jpos_mean.dtype), pos_onehot.to(self.jpos_mean.dtype), lengths)


class GloveVocabulary:
    """GloVe vectors of the CHOIS release (``our_vab_*`` files in ``folder``) -> the text encoder's inputs.

    ``encode(tokens)`` takes ``word/POS`` tokens and returns word vectors ``[L, 300]``, POS one-hots ``[L, 15]``
    and the length, padded as the reference's evaluation dataset: ``sos`` + the first 30 tokens + ``eos``, then
    ``unk`` to 32. Unknown words map to ``unk`` / OTHER; listed motion words to their VIP class.
    """

    def __init__(self, folder: str | Path, prefix: str = "our_vab", max_text_len: int = 30) -> None:
        folder = Path(folder)
        names = [folder / f"{prefix}_{part}" for part in ("data.npy", "words.pkl", "idx.pkl")]
        missing = [str(p) for p in names if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"GloveVocabulary: missing {', '.join(missing)} (the CHOIS release's GloVe "
                                    "vocabulary, t2m_eval utils/word_vectorizer.py)")
        vectors = np.load(names[0])
        with open(names[1], "rb") as f:
            words = pickle.load(f)
        with open(names[2], "rb") as f:
            index = pickle.load(f)
        self.vectors = {w: vectors[index[w]] for w in words}
        self.max_text_len = max_text_len

    def _pos(self, tag: str) -> np.ndarray:
        onehot = np.zeros(len(POS_TAGS), dtype=np.float32)
        onehot[POS_TAGS.index(tag) if tag in POS_TAGS else POS_TAGS.index("OTHER")] = 1
        return onehot

    def encode(self, tokens: Sequence[str]) -> tuple[Tensor, Tensor, int]:
        tokens = ["sos/OTHER", *list(tokens)[: self.max_text_len], "eos/OTHER"]
        length = len(tokens)
        tokens += ["unk/OTHER"] * (self.max_text_len + 2 - length)
        vecs, pos = [], []
        for token in tokens:
            word, _, tag = token.partition("/")
            if word in self.vectors:
                vecs.append(self.vectors[word])
                pos.append(self._pos(_VIP_WORDS.get(word, tag)))
            else:
                vecs.append(self.vectors["unk"])
                pos.append(self._pos("OTHER"))
        return torch.from_numpy(np.stack(vecs)).float(), torch.from_numpy(np.stack(pos)), length


def load_chois_evaluator(checkpoint: str | Path | Mapping, mean_std: str | Path | Mapping) -> ChoisEvaluator:
    """Build :class:`ChoisEvaluator` with the sizes of ``checkpoint`` and load its weights and statistics.

    Args:
        checkpoint: path of ``finest.tar`` or its loaded dict (``movement_encoder``, ``motion_encoder``,
            ``text_encoder`` state dicts).
        mean_std: path of ``t2m_mean_std_jpos.p`` (joblib) or a mapping with ``jpos_mean`` and ``jpos_std`` [72].
    """
    if not isinstance(checkpoint, Mapping):
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"CHOIS evaluator checkpoint {checkpoint} not found (finest.tar of the CHOIS "
                                    "release's text_motion_features model)")
        checkpoint = torch.load(checkpoint, map_location="cpu", weights_only=False)
    parts = ("movement_encoder", "motion_encoder", "text_encoder")
    missing = [p for p in parts if p not in checkpoint]
    if missing:
        raise KeyError(f"load_chois_evaluator: the checkpoint has no {missing}; expected CHOIS's finest.tar")
    move, motion, text = (checkpoint[p] for p in parts)
    try:
        model = ChoisEvaluator(
            movement_hidden=move["main.0.weight"].shape[0], movement_latent=move["main.3.weight"].shape[0],
            motion_hidden=motion["input_emb.weight"].shape[0], coemb_dim=motion["output_net.3.weight"].shape[0],
            text_hidden=text["input_emb.weight"].shape[0], word_size=text["input_emb.weight"].shape[1])
    except KeyError as error:
        raise KeyError(f"load_chois_evaluator: a state dict lacks {error}; expected CHOIS's finest.tar") from None
    for name, state in zip(parts, (move, motion, text)):
        getattr(model, name).load_state_dict(state, strict=True)
    if not isinstance(mean_std, Mapping):
        import joblib

        mean_std = joblib.load(mean_std)
    for key, buffer in (("jpos_mean", model.jpos_mean), ("jpos_std", model.jpos_std)):
        value = torch.as_tensor(np.asarray(mean_std[key]), dtype=torch.float32).reshape(-1)
        if value.shape != (72,):
            raise ValueError(f"mean_std[{key!r}]: expected 72 values (24 joints x 3), got {list(value.shape)}")
        buffer.copy_(value)
    return model.eval()
