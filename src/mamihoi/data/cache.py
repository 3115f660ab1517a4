"""Keyed, atomically written caches.

A cache entry is one ``torch.save`` file ``{folder}/{name}-{key}.pt`` whose payload holds plain tensors,
lists, dicts, strings and numbers (so it loads with ``weights_only=True``). The key is a hash of everything the
entry depends on: the input files' sizes and modification times, the settings, and the *code* that builds it.
Touching an input or changing that code therefore changes the key and the entry is rebuilt; entries of the same
name with another key are deleted when a new one is written. Writes are atomic (:func:`mamihoi._io.atomic_write`):
a reader never sees half a file.

The code part of the key, :func:`code_fingerprint`, is derived, not a hand-bumped version number: it hashes the
source of the modules in :data:`CACHE_BUILDERS` and of every mamihoi module they import, transitively (read with
:mod:`ast` from the files, imports inside functions included, nothing executed). A hand-bumped version is stale
as soon as someone forgets to bump it, and a rebuilt cache costs minutes while a stale one silently serves windows
the current code would not build; a committed hash that a test compares fails on every edit and is bumped by
reflex. Each file enters as its syntax tree without docstrings (``ast.dump``), so comments, docstrings and
re-wrapping do not invalidate a cache, while any change to a statement does, even one that leaves the output
unchanged (the safe side). The syntax tree differs between Python versions, so a new interpreter rebuilds once.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import json
import logging
import os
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

from mamihoi._io import atomic_write

__all__ = ["CACHE_BUILDERS", "CACHE_VERSION", "module_sources", "source_digest", "code_fingerprint",
           "fingerprint_files", "cache_key", "atomic_save", "KeyedCache"]

logger = logging.getLogger(__name__)
T = TypeVar("T")
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # src/mamihoi
#: the modules that build the DataModule's cache entries; the key covers them and all they import from mamihoi
CACHE_BUILDERS: tuple[str, ...] = ("mamihoi.data.datamodule",)


def _module_file(name: str, root: Path) -> Path | None:
    """``mamihoi.a.b`` -> ``root/a/b.py`` or ``root/a/b/__init__.py`` (None: not a mamihoi module)."""
    parts = name.split(".")
    if parts[0] != "mamihoi" or len(parts) == 1:  # bare ``mamihoi`` (e.g. for __version__) shapes no entry
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(("mamihoi",) + (parts[:-1] if parts[-1] == "__init__" else parts))


def _imported_files(path: Path, root: Path) -> set[Path]:
    """The mamihoi source files ``path`` imports (anywhere in the file, relative imports resolved)."""
    own = _module_name(path, root).split(".")
    package = own if path.name == "__init__.py" else own[:-1]
    found: set[Path | None] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(_module_file(alias.name, root) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:  # ``from pkg import submodule`` names a file, ``from pkg import name`` pkg
                found.add(_module_file(f"{module}.{alias.name}", root) or _module_file(module, root))
    return {f for f in found if f is not None}


def module_sources(modules: Iterable[str], root: Path | str = PACKAGE_ROOT) -> list[Path]:
    """Source files of ``modules`` (dotted ``mamihoi.*`` names) and of every mamihoi module they import,
    transitively, sorted. ``root`` is the ``mamihoi`` package folder.

    Raises:
        ValueError: a name in ``modules`` is not a module under ``root``.
    """
    root = Path(root)
    todo = []
    for name in modules:
        path = _module_file(name, root)
        if path is None:
            raise ValueError(f"module_sources: {name!r} is not a module under {root} (give a dotted name such as "
                             f"'mamihoi.data.windows')")
        todo.append(path)
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo.extend(_imported_files(path, root) - seen)
    return sorted(seen)


def _without_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                node.body = node.body[1:] or [ast.Pass()]
    return tree


def source_digest(paths: Iterable[Path | str], root: Path | str = PACKAGE_ROOT) -> str:
    """16 hex digits of the SHA-256 over ``paths`` (relative to ``root``) and their docstring-free syntax trees:
    unchanged by comments, docstrings and layout, changed by any statement."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        tree = _without_docstrings(ast.parse(path.read_text(), str(path)))
        digest.update(f"{path.relative_to(root).as_posix()}\n{ast.dump(tree)}\n".encode())
    return digest.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def code_fingerprint(modules: tuple[str, ...] = CACHE_BUILDERS) -> str:
    """:func:`source_digest` of :func:`module_sources` of ``modules`` (computed once per process)."""
    return source_digest(module_sources(modules))


def __getattr__(name: str) -> str:
    if name == "CACHE_VERSION":  # the former hand-bumped version, now derived from the code
        return code_fingerprint()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
    """16 hex digits of the SHA-256 of ``parts`` (JSON with sorted keys) and :func:`code_fingerprint`."""
    text = json.dumps({"code": code_fingerprint(), **parts}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def atomic_save(obj: Any, path: Path | str) -> Path:
    """``torch.save`` ``obj`` to ``path`` atomically (:func:`mamihoi._io.atomic_write`: temp file, rename).

    The zip records are written without CRC-32 checksums: computing them made saving a 1.2 GB window cache
    7x slower (5.8 s vs 0.8 s here). A cut-off file still fails to load (its zip directory is at the end) and is
    then rebuilt; the rename means a reader never sees a half-written entry.
    """

    def write(handle) -> None:
        with _without_checksums():
            torch.save(obj, handle)

    return atomic_write(path, write)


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
