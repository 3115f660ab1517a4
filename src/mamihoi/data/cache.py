"""Keyed, atomically written caches.

A cache entry is one ``torch.save`` file ``{folder}/{name}-{key}.pt`` whose payload holds plain tensors,
lists, dicts, strings and numbers (so it loads with ``weights_only=True``). The key is a hash of everything the
entry depends on: the input files' sizes and modification times, the settings, and :data:`CACHE_VERSION`
(bumped whenever the code that builds an entry changes its output). Touching an input therefore changes the key
and the entry is rebuilt; entries of the same name with another key are deleted when a new one is written.
Writes go to a temporary file in the same folder, then ``os.replace``: a reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable, Iterable, TypeVar

import torch

try:  # torch >= 2.6 can skip the zip checksums
    from torch.utils.serialization import config as _serialization_config

    def _without_checksums():
        return _serialization_config.patch({"save.compute_crc32": False})
except ImportError:  # older torch always writes them
    _without_checksums = contextlib.nullcontext

import mamihoi

__all__ = ["CACHE_VERSION", "fingerprint_files", "cache_key", "atomic_save", "KeyedCache"]

logger = logging.getLogger(__name__)
CACHE_VERSION = f"{mamihoi.__version__}/data-3"  # data-3: reference frame per window, release canonical frame
T = TypeVar("T")


def fingerprint_files(paths: Iterable[Path | str], root: Path | str | None = None) -> list[list[Any]]:
    """``[[relative path, size in bytes, mtime in ns], ...]`` of existing files, sorted by path."""
    out = []
    for p in paths:
        p = Path(p)
        st = p.stat()
        name = os.path.relpath(p, root) if root is not None else str(p)
        out.append([name, st.st_size, st.st_mtime_ns])
    return sorted(out)


def cache_key(parts: dict[str, Any]) -> str:
    """16 hex digits of the SHA-256 of ``parts`` (JSON with sorted keys) and :data:`CACHE_VERSION`."""
    text = json.dumps({"version": CACHE_VERSION, **parts}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def atomic_save(obj: Any, path: Path | str) -> Path:
    """``torch.save`` to a temporary file next to ``path``, then rename it onto ``path``.

    The zip records are written without CRC-32 checksums: computing them made saving a 1.2 GB window cache
    7x slower (5.8 s vs 0.8 s here). A cut-off file still fails to load (its zip directory is at the end) and is
    then rebuilt; the rename means a reader never sees a half-written entry.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f, _without_checksums():
            torch.save(obj, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


class KeyedCache:
    """A folder of keyed entries.

    Args:
        folder: where the entries live (created on the first write).
    """

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)

    def path(self, name: str, key: str) -> Path:
        return self.folder / f"{name}-{key}.pt"

    def load(self, name: str, key: str) -> Any | None:
        """The payload of entry ``name`` with ``key``, or None when it is absent, unreadable or mismatched."""
        path = self.path(name, key)
        if not path.is_file():
            return None
        try:
            content = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a corrupt entry is deleted (so it is rebuilt), never trusted
            logger.warning("cache entry %s is unreadable (%s: %s); deleting it", path, type(exc).__name__, exc)
            path.unlink(missing_ok=True)
            return None
        if not isinstance(content, dict) or content.get("key") != key:
            return None
        return content["payload"]

    def save(self, name: str, key: str, payload: Any, *, describe: dict[str, Any] | None = None) -> Path:
        """Write entry ``name`` atomically and delete its entries with other keys."""
        path = atomic_save({"key": key, "describe": describe or {}, "payload": payload}, self.path(name, key))
        for stale in self.folder.glob(f"{name}-*.pt"):
            if stale != path and stale.name[len(name) + 1:-3].isalnum():
                stale.unlink(missing_ok=True)
        return path

    def get_or_build(self, name: str, parts: dict[str, Any], build: Callable[[], T]) -> tuple[T, bool]:
        """Load entry ``name`` keyed by ``parts``, or ``build()`` and save it. Returns ``(payload, built)``."""
        key = cache_key(parts)
        payload = self.load(name, key)
        if payload is not None:
            return payload, False
        payload = build()
        self.save(name, key, payload, describe=parts)
        return payload, True

    def exists(self, name: str, parts: dict[str, Any]) -> bool:
        """Whether entry ``name`` keyed by ``parts`` is on disk and intact.

        Intact means its zip directory (the last bytes ``torch.save`` writes) reads back: a file cut off at any point
        fails this, without loading the payload.
        """
        path = self.path(name, cache_key(parts))
        if not path.is_file():
            return False
        try:
            with zipfile.ZipFile(path) as archive:
                return any(n.endswith("data.pkl") for n in archive.namelist())
        except (zipfile.BadZipFile, OSError):
            logger.warning("cache entry %s is cut off or corrupt; it will be rebuilt", path)
            return False
