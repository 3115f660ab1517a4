"""Frozen CLIP text tower (open_clip) with an on-disk embedding cache.

``CLIPTextEncoder(...).encode(["a person lifts the box"]) -> [1, 512]`` float32 on the CPU. The encoder is a
plain object, not an ``nn.Module``: it never lands in a model's ``state_dict`` or checkpoint.

Weights (``pretrained``):
- a local file (``open_clip_pytorch_model.bin`` / ``.safetensors`` / OpenAI ``ViT-B-32.pt``), loaded strictly;
- an open_clip tag (``"laion2b_s34b_b79k"``, ``"openai"``...): taken from the local Hugging Face cache when
  present, downloaded only when the hub is reachable; offline it fails at once (never open_clip's ~46 s retry)
  with a message saying where to get the file;
- ``None``: a randomly initialised tower (seeded, so still deterministic) and a one-line warning: the embeddings
  then carry no meaning, which is fine for tests and the offline demo, not for real training.

Embeddings are cached one ``.npy`` file per sentence under ``cache_dir/<key>/``, the key hashing the model
config, the weights identity (file SHA-256 or tag) and the normalisation, so a sentence is encoded once ever.
The CLIP model itself is built lazily, on the first cache miss.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from mamihoi._io import atomic_write

__all__ = [
    "CLIPTextEncoder", "TextEncoderWeightsError", "default_text_cache_dir", "hub_reachable", "TEXT_MODEL",
]

log = logging.getLogger(__name__)
#: the default open_clip architecture (CLIP ViT-B/32, the release's text encoder)
TEXT_MODEL = "ViT-B-32"

_WEIGHTS_HELP = (
    "Get CLIP weights on a machine with network access and pass the file: for ViT-B-32 download "
    "`open_clip_pytorch_model.bin` from https://huggingface.co/laion/CLIP-ViT-B-32-laion2B-s34B-b79K "
    "(tag 'laion2b_s34b_b79k'), or the OpenAI weights `open_clip_pytorch_model.bin` from "
    "https://huggingface.co/timm/vit_base_patch32_clip_224.openai (use model_name='ViT-B-32-quickgelu' with "
    "that file), then CLIPTextEncoder(pretrained='/path/to/open_clip_pytorch_model.bin'). "
    "pretrained=None builds a random tower (text conditioning is then not semantic)."
)


#: the docs page saying where to get CLIP weights and how to pass them
WEIGHTS_DOCS = "docs/tutorials/train-fullbody.md#1-get-the-data-and-the-clip-weights"


class _DropRandomInitNotice(logging.Filter):
    """Drops open_clip's "No pretrained weights loaded ... initialized randomly" (the warning above says it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("No pretrained weights loaded")


class TextEncoderWeightsError(RuntimeError):
    """The requested CLIP weights cannot be found or fetched."""


def default_text_cache_dir() -> Path:
    """``$MAMIHOI_CACHE_DIR/text_embeddings``, else ``~/.cache/mamihoi/text_embeddings``."""
    root = os.environ.get("MAMIHOI_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "mamihoi"
    return base / "text_embeddings"


def _env_offline() -> bool:
    return any(os.environ.get(name, "").strip().lower() in {"1", "true", "yes", "on"}
               for name in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"))


def hub_reachable(host: str = "huggingface.co", port: int = 443, timeout_s: float = 2.0) -> bool:
    """Cheap network probe: can a TCP connection to ``host:port`` be opened within ``timeout_s``?

    DNS resolution cannot be given a timeout in the standard library, so the probe runs in a daemon thread
    and counts as unreachable if it does not finish in time.
    """
    result: list[bool] = [False]

    def probe() -> None:
        try:
            socket.create_connection((host, port), timeout=timeout_s).close()
            result[0] = True
        except OSError:
            result[0] = False

    thread = threading.Thread(target=probe, daemon=True)
    thread.start()
    thread.join(timeout_s + 0.5)
    return result[0] and not thread.is_alive()


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


class CLIPTextEncoder:
    """Frozen open_clip text tower with an embedding cache.

    Args:
        model_name: open_clip architecture name (``open_clip.list_models()``), e.g. ``"ViT-B-32"`` (512-d).
        pretrained: local weights file, open_clip tag, or None for a random tower (see the module docstring).
        cache_dir: folder of the embedding cache; None = :func:`default_text_cache_dir`.
        use_cache: read and write the disk cache (the in-memory cache is always used).
        normalise: L2-normalise the embeddings (CLIP's contrastive space). The reference code feeds the raw
            projected feature, so the default is False. (``normalize=``: its earlier name, deprecated.)
        device: where the tower runs; embeddings are always returned on the CPU.
        batch_size: sentences per forward pass on a cache miss.
        random_init_seed: seed of the random tower when ``pretrained`` is None.
    """

    def __init__(
        self,
        model_name: str = TEXT_MODEL,
        *,
        pretrained: str | Path | None = None,
        cache_dir: str | Path | None = None,
        use_cache: bool = True,
        normalise: bool = False,
        device: str | torch.device = "cpu",
        batch_size: int = 256,
        random_init_seed: int = 0,
        normalize: bool | None = None,
    ) -> None:
        import open_clip

        if normalize is not None:
            warnings.warn("CLIPTextEncoder: normalize= is deprecated, use normalise=", DeprecationWarning,
                          stacklevel=2)
            normalise = normalize

        model_cfg = open_clip.get_model_config(model_name)
        if model_cfg is None:
            raise ValueError(
                f"model_name {model_name!r} is not an open_clip architecture; known: {open_clip.list_models()[:12]}..."
            )
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.model_name = model_name
        self.model_cfg = model_cfg
        self.context_length: int = int(model_cfg["text_cfg"].get("context_length", 77))
        self.embedding_dim: int = int(model_cfg["embed_dim"])
        self.normalise = normalise
        self.device = torch.device(device)
        self.batch_size = batch_size
        self.random_init_seed = random_init_seed
        self.use_cache = use_cache
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_text_cache_dir()
        self._weights_file, self._quick_gelu, self.weights_id = self._resolve_weights(pretrained)
        self.pretrained = pretrained
        self._model: torch.nn.Module | None = None
        self._tokenizer = None
        self._memory: dict[str, Tensor] = {}
        key_source = json.dumps(
            {"model": model_name, "cfg": model_cfg, "weights": self.weights_id, "normalize": normalise,
             "quick_gelu": self._quick_gelu},
            sort_keys=True,
        )
        self.cache_key = hashlib.sha256(key_source.encode()).hexdigest()[:20]
        if pretrained is None:  # one short line; open_clip's own "No pretrained weights loaded" is silenced
            warnings.warn(f"CLIPTextEncoder({model_name!r}) has NO pretrained weights: a random text tower "
                          f"(seed {random_init_seed}), so prompts do not steer the motion; to give weights see "
                          f"{WEIGHTS_DOCS}", UserWarning, stacklevel=2)

    # -- weights ---------------------------------------------------------------------------------------------
    def _resolve_weights(self, pretrained: str | Path | None) -> tuple[Path | None, bool, str]:
        """-> (local weights file or None, quick_gelu, weights identity for the cache key)."""
        from open_clip.pretrained import get_pretrained_cfg, list_pretrained_tags_by_model

        if pretrained is None:
            return None, False, f"random-init:seed={self.random_init_seed}"
        path = Path(pretrained).expanduser()
        if path.is_file():
            return path, False, f"file-sha256:{_file_sha256(path)}"
        text = str(pretrained)
        tag_cfg = get_pretrained_cfg(self.model_name, text)
        if not tag_cfg:
            if os.sep in text or path.suffix in {".bin", ".pt", ".pth", ".safetensors"}:
                raise FileNotFoundError(f"pretrained weights file {text!r} does not exist. " + _WEIGHTS_HELP)
            raise ValueError(
                f"pretrained={text!r} is neither an existing file nor an open_clip tag of {self.model_name!r} "
                f"(tags: {list_pretrained_tags_by_model(self.model_name)}). " + _WEIGHTS_HELP
            )
        quick_gelu = bool(tag_cfg.get("quick_gelu", False))
        cached = self._tag_from_hf_cache(tag_cfg)
        if cached is None:
            if _env_offline() or not hub_reachable():
                raise TextEncoderWeightsError(
                    f"CLIP weights for {self.model_name!r} tag {text!r} are not in the local Hugging Face cache and "
                    "the hub is unreachable (HF_HUB_OFFLINE is set or there is no network). " + _WEIGHTS_HELP
                )
            from open_clip.pretrained import download_pretrained

            try:
                cached = Path(download_pretrained(tag_cfg))
            except Exception as error:  # the hub answered the probe but the download failed
                raise TextEncoderWeightsError(
                    f"downloading CLIP weights for tag {text!r} failed: {error}. " + _WEIGHTS_HELP
                ) from error
        return cached, quick_gelu, f"tag:{self.model_name}/{text}"

    @staticmethod
    def _tag_from_hf_cache(tag_cfg: dict) -> Path | None:
        """The tag's weights file if the Hugging Face cache already holds it (no network)."""
        hub = tag_cfg.get("hf_hub", "")
        if not hub:
            return None
        try:
            from huggingface_hub import try_to_load_from_cache
        except ImportError:
            return None
        repo_id, filename = os.path.split(hub)
        names = [filename] if filename else ["open_clip_model.safetensors", "open_clip_pytorch_model.bin"]
        for name in names:
            found = try_to_load_from_cache(repo_id, name)
            if isinstance(found, str) and Path(found).is_file():
                return Path(found)
        return None

    # -- model -----------------------------------------------------------------------------------------------
    @property
    def model_loaded(self) -> bool:
        """Whether the CLIP tower has been built (it is built on the first cache miss only)."""
        return self._model is not None

    def _load_model(self) -> torch.nn.Module:
        import open_clip

        notice, factory_log = _DropRandomInitNotice(), logging.getLogger("open_clip.factory")
        factory_log.addFilter(notice)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.random_init_seed)
                model = open_clip.create_model(
                    self.model_name,
                    pretrained=str(self._weights_file) if self._weights_file is not None else None,
                    force_quick_gelu=self._quick_gelu,
                    device="cpu",
                )
        finally:
            factory_log.removeFilter(notice)
        if hasattr(model, "visual"):
            del model.visual  # the image tower is never used; drop its memory
        model.eval().requires_grad_(False).to(self.device)
        self._tokenizer = open_clip.get_tokenizer(self.model_name)
        return model

    def _encode_uncached(self, texts: list[str]) -> Tensor:
        if self._model is None:
            self._model = self._load_model()
        chunks = []
        with torch.inference_mode():
            for start in range(0, len(texts), self.batch_size):
                tokens = self._tokenizer(texts[start:start + self.batch_size]).to(self.device)
                features = self._model.encode_text(tokens, normalize=self.normalise)
                chunks.append(features.float().cpu())
        return torch.cat(chunks)

    # -- cache -----------------------------------------------------------------------------------------------
    @property
    def cache_folder(self) -> Path:
        """``cache_dir / cache_key``: where this model + weights' embeddings live."""
        return self.cache_dir / self.cache_key

    def _cache_path(self, text: str) -> Path:
        return self.cache_folder / f"{hashlib.sha256(text.encode('utf-8')).hexdigest()[:32]}.npy"

    def _read_disk(self, text: str) -> Tensor | None:
        path = self._cache_path(text)
        if not path.is_file():
            return None
        array = np.load(path)
        if array.shape != (self.embedding_dim,):
            log.warning("ignoring stale text-embedding cache file %s with shape %s", path, array.shape)
            return None
        return torch.from_numpy(array.astype(np.float32, copy=False))

    def _write_meta(self) -> None:
        meta = self.cache_folder / "meta.json"
        if not meta.is_file():
            self.cache_folder.mkdir(parents=True, exist_ok=True)
            info = {"model_name": self.model_name, "weights": self.weights_id, "normalize": self.normalise,
                    "embedding_dim": self.embedding_dim}
            atomic_write(meta, json.dumps(info, indent=1))

    # -- public ----------------------------------------------------------------------------------------------
    def encode(self, texts: Sequence[str]) -> Tensor:
        """Sentences -> [N, embedding_dim] float32 CPU tensor (frozen tower, no grad), cached.

        Raises:
            TypeError: ``texts`` is a bare string or holds a non-string.
        """
        if isinstance(texts, (str, bytes)) or not isinstance(texts, Sequence):
            raise TypeError(f"texts must be a sequence of str (e.g. a list), got {type(texts).__name__}")
        for index, text in enumerate(texts):
            if not isinstance(text, str):
                raise TypeError(f"texts[{index}] must be a str, got {type(text).__name__}")
        missing = []
        for text in dict.fromkeys(texts):
            if text in self._memory:
                continue
            found = self._read_disk(text) if self.use_cache else None
            if found is None:
                missing.append(text)
            else:
                self._memory[text] = found
        if missing:
            encoded = self._encode_uncached(missing)
            if self.use_cache:
                self._write_meta()
            for text, row in zip(missing, encoded):
                row = row.clone()
                self._memory[text] = row
                if self.use_cache:
                    atomic_write(self._cache_path(text), lambda f: np.save(f, row.numpy()))
        if not texts:
            return torch.zeros(0, self.embedding_dim)
        return torch.stack([self._memory[text] for text in texts])

    __call__ = encode

    def __repr__(self) -> str:
        return (f"CLIPTextEncoder(model_name={self.model_name!r}, weights={self.weights_id!r}, "
                f"dim={self.embedding_dim}, cache={str(self.cache_folder)!r})")
