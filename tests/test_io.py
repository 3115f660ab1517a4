"""mamihoi._io: a write replaces the file whole, or leaves the old one and no temporary behind."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest
import torch

from mamihoi._io import atomic_folder, atomic_open, atomic_write, temporary_sibling


class Boom(RuntimeError):
    pass


def _fail_midway(handle) -> None:
    handle.write(b"half a new file")
    handle.flush()
    raise Boom("writer failed")


@pytest.mark.parametrize(("writer", "expected"), [
    (b"\x00new bytes", b"\x00new bytes"),
    ("new text \u00e9\n", "new text \u00e9\n".encode("utf-8")),
    (lambda f: f.write(b"from a callable"), b"from a callable"),
], ids=["bytes", "str", "callable"])
def test_success_replaces_the_file(tmp_path, writer, expected):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    assert atomic_write(path, writer) == path
    assert path.read_bytes() == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_an_error_mid_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old content")
    with pytest.raises(Boom):
        atomic_write(path, _fail_midway)
    assert path.read_bytes() == b"old content"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]
    with pytest.raises(Boom), atomic_open(path) as handle:
        handle.write(b"partial")
        raise Boom("inside the with block")
    assert path.read_bytes() == b"old content"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_an_error_before_any_file_existed_leaves_nothing(tmp_path):
    with pytest.raises(Boom):
        atomic_write(tmp_path / "sub" / "new.npy", _fail_midway)
    assert list((tmp_path / "sub").iterdir()) == []  # the folder was made, no file or temporary in it


def test_array_and_tensor_writers_round_trip(tmp_path):
    array = np.arange(12, dtype=np.float32).reshape(3, 4)
    atomic_write(tmp_path / "a.npy", lambda f: np.save(f, array))
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), array)
    atomic_write(tmp_path / "a.npz", lambda f: np.savez_compressed(f, x=array))
    np.testing.assert_array_equal(np.load(tmp_path / "a.npz")["x"], array)
    with atomic_open(tmp_path / "t.pt") as handle:
        torch.save({"x": torch.arange(5)}, handle)
    assert torch.equal(torch.load(tmp_path / "t.pt", weights_only=True)["x"], torch.arange(5))


def test_files_get_the_permissions_of_an_ordinary_open(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "f", b"x")
        temporary = temporary_sibling(tmp_path / "g")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f").stat().st_mode) == 0o640  # mkstemp alone would give 0600
    assert stat.S_IMODE(temporary.stat().st_mode) == 0o640 and temporary.parent == tmp_path


def test_a_bad_writer_is_named(tmp_path):
    with pytest.raises(TypeError, match="writer must be bytes, str or a callable"):
        atomic_write(tmp_path / "f", 3.5)
    assert list(tmp_path.iterdir()) == []


def test_atomic_folder_replaces_whole_or_not_at_all(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "old.txt").write_text("old")
    with atomic_folder(folder) as staging:
        assert staging.parent == tmp_path and staging != folder and not any(staging.iterdir())
        (staging / "new.txt").write_text("new")
        assert (folder / "old.txt").is_file()  # untouched until the block ends
    assert [p.name for p in folder.iterdir()] == ["new.txt"]
    with pytest.raises(Boom), atomic_folder(folder) as staging:
        (staging / "partial.txt").write_text("partial")
        raise Boom("export failed")
    assert [p.name for p in folder.iterdir()] == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["frames"]
