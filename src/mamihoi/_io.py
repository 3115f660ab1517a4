"""Atomic file output: a file (or a folder) appears complete or not at all.

Every writer in mamihoi goes through :func:`atomic_write` / :func:`atomic_open` (or :func:`atomic_folder` for a
folder of files): the content is written to a temporary sibling (same folder, so the final ``os.replace`` is an
atomic rename on one file system), flushed and ``fsync``-ed, given the permissions an ordinary ``open`` would give
(``mkstemp`` makes 0600 files), then renamed onto the target. An exception (or Ctrl-C) anywhere before the rename
deletes the temporary and leaves an existing target untouched. A reader therefore sees the old file or the new one.

``atomic_write`` takes a *writer*, any callable that writes to an open binary handle, so one helper serves bytes,
text, ``torch.save``, ``np.save`` / ``np.savez`` and image encoders (PIL's ``save`` with a ``format=``)::

    atomic_write(path, lambda f: torch.save(obj, f))
    atomic_write(path, "some text\\n")               # str: UTF-8; bytes: as they are
    with atomic_open(path) as f:                     # the same as a context manager yielding the handle
        np.save(f, array)
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Union

__all__ = ["atomic_write", "atomic_open", "atomic_folder", "temporary_sibling"]

Writer = Union[bytes, str, Callable[[IO[bytes]], object]]


def _umask() -> int:
    """The process umask, read without changing it where Linux allows (``os.umask`` alone must set it)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def temporary_sibling(path: str | os.PathLike, *, suffix: str = ".part") -> Path:
    """Create an empty temporary file next to ``path`` (hidden name ``.{name}.XXXX.part``, usual permissions).

    The caller owns it: rename it onto ``path`` or delete it. Prefer :func:`atomic_write`, which does both.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(handle)
    os.chmod(name, 0o666 & ~_umask())
    return Path(name)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike) -> Iterator[IO[bytes]]:
    """Open a temporary sibling of ``path`` for binary writing; when the ``with`` block ends without an exception
    the file is fsync-ed and renamed onto ``path``, otherwise it is deleted (``path`` keeps its old content)."""
    path = Path(path)
    temporary = temporary_sibling(path)
    try:
        with open(temporary, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike, writer: Writer) -> Path:
    """Write ``path`` atomically (see the module docstring) and return it.

    Args:
        path: the target file; its folder is created when missing.
        writer: ``bytes`` (written as they are), ``str`` (UTF-8) or a callable taking the open binary handle
            (e.g. ``lambda f: np.save(f, a)``).

    Returns:
        ``Path(path)``.

    Raises:
        TypeError: ``writer`` is none of the above. Whatever ``writer`` raises propagates after the cleanup.
    """
    path = Path(path)
    if isinstance(writer, str):
        data: bytes | None = writer.encode("utf-8")
    elif isinstance(writer, (bytes, bytearray, memoryview)):
        data = bytes(writer)
    elif callable(writer):
        data = None
    else:
        raise TypeError(f"atomic_write: writer must be bytes, str or a callable taking a binary file, got "
                        f"{type(writer).__name__}")
    with atomic_open(path) as handle:
        if data is None:
            writer(handle)
        else:
            handle.write(data)
    return path


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike) -> Iterator[Path]:
    """Build the folder ``path`` atomically: yields an empty temporary sibling folder to fill; when the block
    ends without an exception an existing ``path`` is removed and the temporary renamed onto it, otherwise the
    temporary is deleted and ``path`` is left as it was.

    The swap of a non-empty folder takes two steps (remove, rename): a crash between them leaves no folder, never
    a half-filled one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent))
    os.chmod(staging, 0o777 & ~_umask())
    try:
        yield staging
        if path.exists():
            shutil.rmtree(path)
        os.replace(staging, path)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
