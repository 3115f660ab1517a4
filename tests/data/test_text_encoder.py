"""CLIP text encoder on a tiny open_clip config: real code path, weights file, cache hits, offline fast-fail."""

from __future__ import annotations

import json
import logging
import socket
import threading

import pytest
import torch

open_clip = pytest.importorskip("open_clip")

from tests._tolerance import assert_rounding_close, fan_in  # noqa: E402
from mamihoi.data import text_encoder as text_encoder_module  # noqa: E402
from mamihoi.data.text_encoder import CLIPTextEncoder, TextEncoderWeightsError  # noqa: E402

TINY_NAME = "mamihoi-test-tiny-clip"
TINY_CFG = {
    "embed_dim": 16,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "head_width": 16, "patch_size": 16},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}
SENTENCES = ["a person lifts the box", "push the chair to the table", "a person lifts the box"]


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("clip_cfg")
    (folder / f"{TINY_NAME}.json").write_text(json.dumps(TINY_CFG))
    open_clip.add_model_config(folder / f"{TINY_NAME}.json")
    return TINY_NAME


@pytest.fixture(scope="module")
def weights_file(tiny_clip, tmp_path_factory):
    torch.manual_seed(123)
    model = open_clip.create_model(tiny_clip)
    path = tmp_path_factory.mktemp("clip_weights") / "open_clip_pytorch_model.bin"
    torch.save(model.state_dict(), path)
    return path, model.eval()


class Spy:
    """Counts calls of the tower's encode_text and the texts it saw."""

    def __init__(self, encoder: CLIPTextEncoder) -> None:
        self.batches: list[int] = []
        self.encoder = encoder
        original = encoder._encode_uncached

        def wrapped(texts):
            self.batches.append(len(texts))
            return original(texts)

        encoder._encode_uncached = wrapped  # type: ignore[method-assign]


def test_file_weights_give_the_models_own_features(tiny_clip, weights_file, tmp_path) -> None:
    path, reference = weights_file
    encoder = CLIPTextEncoder(tiny_clip, pretrained=path, cache_dir=tmp_path)
    out = encoder.encode(SENTENCES)
    assert out.shape == (3, 16) and out.dtype == torch.float32 and not out.requires_grad
    tokens = open_clip.get_tokenizer(tiny_clip)(SENTENCES)
    with torch.no_grad():
        expected = reference.encode_text(tokens)
    # the encoder runs the unique texts (a smaller batch: other blockings); attention over the context tokens
    assert_rounding_close(out, expected, n=fan_in(reference) + len(reference.transformer.resblocks) * tokens.shape[1])
    assert torch.equal(out[0], out[2])
    assert encoder.weights_id.startswith("file-sha256:")
    assert not hasattr(encoder._model, "visual")  # image tower dropped
    assert not any(p.requires_grad for p in encoder._model.parameters()) and not encoder._model.training


def test_cache_hits_never_re_encode(tiny_clip, weights_file, tmp_path) -> None:
    path, _ = weights_file
    first = CLIPTextEncoder(tiny_clip, pretrained=path, cache_dir=tmp_path)
    spy = Spy(first)
    a = first.encode(SENTENCES)
    assert spy.batches == [2]  # duplicates encoded once
    first.encode(SENTENCES[:1])
    assert spy.batches == [2]  # in-memory hit
    files = sorted(p.name for p in first.cache_folder.glob("*.npy"))
    assert len(files) == 2 and (first.cache_folder / "meta.json").is_file()

    second = CLIPTextEncoder(tiny_clip, pretrained=path, cache_dir=tmp_path)
    spy2 = Spy(second)
    b = second.encode(list(reversed(SENTENCES)))
    assert spy2.batches == [] and not second.model_loaded  # disk hit: the tower is never even built
    assert torch.equal(b, a.flip(0))
    c = second.encode(["a new sentence", SENTENCES[1]])
    assert spy2.batches == [1] and torch.equal(c[1], a[1])


def test_cache_key_depends_on_weights_and_normalisation(tiny_clip, weights_file, tmp_path) -> None:
    path, _ = weights_file
    with pytest.warns(UserWarning, match="prompts do not steer the motion"):
        random_tower = CLIPTextEncoder(tiny_clip, pretrained=None, cache_dir=tmp_path)
    from_file = CLIPTextEncoder(tiny_clip, pretrained=path, cache_dir=tmp_path)
    normalised = CLIPTextEncoder(tiny_clip, pretrained=path, cache_dir=tmp_path, normalize=True)
    assert len({random_tower.cache_key, from_file.cache_key, normalised.cache_key}) == 3
    assert not torch.allclose(random_tower.encode(SENTENCES[:1]), from_file.encode(SENTENCES[:1]))
    assert torch.allclose(normalised.encode(SENTENCES[:1]).norm(dim=-1), torch.ones(1))


def test_random_tower_is_seeded(tiny_clip, tmp_path) -> None:
    with pytest.warns(UserWarning):
        a = CLIPTextEncoder(tiny_clip, use_cache=False, cache_dir=tmp_path).encode(SENTENCES[:1])
    torch.manual_seed(999)  # the global seed does not matter
    with pytest.warns(UserWarning):
        b = CLIPTextEncoder(tiny_clip, use_cache=False, cache_dir=tmp_path).encode(SENTENCES[:1])
    assert torch.equal(a, b)
    assert not list(tmp_path.iterdir())  # use_cache=False writes nothing


def test_random_tower_says_so_once_and_short(tiny_clip, tmp_path, caplog, recwarn) -> None:
    """One warning of one line naming the docs page (which exists), and open_clip's own notice silenced."""
    from pathlib import Path

    caplog.set_level("DEBUG")
    CLIPTextEncoder(tiny_clip, use_cache=False, cache_dir=tmp_path).encode(SENTENCES[:1])
    messages = [str(w.message) for w in recwarn if issubclass(w.category, UserWarning)]
    assert len(messages) == 1 and "\n" not in messages[0] and len(messages[0]) < 250, messages
    page, anchor = text_encoder_module.WEIGHTS_DOCS.split("#")
    assert messages[0].endswith(text_encoder_module.WEIGHTS_DOCS)
    heading = "## 1. Get the data and the CLIP weights"  # the mkdocs anchor the message links to
    assert anchor == "1-get-the-data-and-the-clip-weights" and heading in (
        Path(__file__).parents[2] / page).read_text().splitlines()
    assert not [r.getMessage() for r in caplog.records if "pretrained weights" in r.getMessage().lower()]
    assert not logging.getLogger("open_clip.factory").filters  # the filter is removed again


def test_hub_tag_offline_fails_fast(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(CLIPTextEncoder, "_tag_from_hf_cache", staticmethod(lambda cfg: None))
    probes = []
    monkeypatch.setattr(text_encoder_module, "hub_reachable", lambda: probes.append(1) or True)
    with pytest.raises(TextEncoderWeightsError, match="open_clip_pytorch_model.bin"):
        CLIPTextEncoder("ViT-B-32", pretrained="laion2b_s34b_b79k", cache_dir=tmp_path)
    assert probes == []  # fast because offline means no network probe at all (timings: bench_test_timings.py)


def test_hub_tag_without_network_fails_fast(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.delenv("TRANSFORMERS_OFFLINE", raising=False)
    monkeypatch.setattr(CLIPTextEncoder, "_tag_from_hf_cache", staticmethod(lambda cfg: None))
    probes = []
    monkeypatch.setattr(text_encoder_module, "hub_reachable", lambda: probes.append(1) or False)
    with pytest.raises(TextEncoderWeightsError, match="unreachable"):
        CLIPTextEncoder("ViT-B-32", pretrained="openai", cache_dir=tmp_path)
    assert probes == [1]  # one bounded probe, then the error (no download attempt)


def test_hub_probe_is_bounded(monkeypatch) -> None:
    """A connection attempt that hangs (as DNS can, with no timeout in the standard library) counts as
    unreachable: the probe gives up on it instead of waiting; the attempt itself gets the timeout."""
    release, timeouts = threading.Event(), []

    def hanging_connection(address, timeout):
        timeouts.append(timeout)
        release.wait(30)  # returns only when the test lets it: a probe that waited would report True
        return socket.socket()

    monkeypatch.setattr(text_encoder_module.socket, "create_connection", hanging_connection)
    try:
        assert text_encoder_module.hub_reachable("hangs.invalid", 443, timeout_s=0.1) is False
        assert timeouts == [0.1]
    finally:
        release.set()


def test_bad_arguments(tiny_clip, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        CLIPTextEncoder(tiny_clip, pretrained=str(tmp_path / "missing.bin"))
    with pytest.raises(ValueError, match="neither an existing file nor an open_clip tag"):
        CLIPTextEncoder("ViT-B-32", pretrained="not-a-tag")
    with pytest.raises(ValueError, match="not an open_clip architecture"):
        CLIPTextEncoder("no-such-model")
    with pytest.warns(UserWarning):
        encoder = CLIPTextEncoder(tiny_clip, cache_dir=tmp_path)
    with pytest.raises(TypeError, match="sequence of str"):
        encoder.encode("a bare string")
    with pytest.raises(TypeError, match=r"texts\[1\]"):
        encoder.encode(["ok", 3])  # type: ignore[list-item]
    assert encoder.encode([]).shape == (0, 16)
