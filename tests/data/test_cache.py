"""Keyed atomic caches: round trip, key changes, stale entries, corrupt files, touched inputs, changed code."""

from __future__ import annotations

import os
import shutil

import pytest
import torch

from mamihoi.data import cache as cache_module
from mamihoi.data.cache import KeyedCache, atomic_save, cache_key, fingerprint_files


def test_atomic_save_round_trip_and_no_leftovers(tmp_path):
    path = atomic_save({"x": torch.arange(3), "names": ["a"]}, tmp_path / "sub" / "e.pt")
    assert torch.load(path, weights_only=True)["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in path.parent.iterdir()) == ["e.pt"]


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(Exception):
        atomic_save({"bad": lambda: 0}, tmp_path / "e.pt")  # lambdas cannot be pickled
    assert list(tmp_path.iterdir()) == []


def test_get_or_build_builds_once_and_rebuilds_on_new_key(tmp_path):
    cache = KeyedCache(tmp_path)
    calls = []

    def build(v):
        calls.append(v)
        return {"value": torch.tensor(v)}

    assert cache.get_or_build("entry", {"a": 1}, lambda: build(1))[1] is True
    payload, built = cache.get_or_build("entry", {"a": 1}, lambda: build(99))
    assert (built, int(payload["value"]), calls) == (False, 1, [1])
    payload, built = cache.get_or_build("entry", {"a": 2}, lambda: build(2))
    assert (built, int(payload["value"])) == (True, 2)
    assert [p.name for p in tmp_path.iterdir()] == [f"entry-{cache_key({'a': 2})}.pt"]  # stale one removed


def test_corrupt_entry_is_rebuilt(tmp_path, caplog):
    cache = KeyedCache(tmp_path)
    cache.get_or_build("entry", {"a": 1}, lambda: {"v": 1})
    cache.path("entry", cache_key({"a": 1})).write_bytes(b"garbage")
    payload, built = cache.get_or_build("entry", {"a": 1}, lambda: {"v": 2})
    assert built and payload == {"v": 2} and "unreadable" in caplog.text


def test_cut_off_entry_is_rebuilt(tmp_path, caplog):
    cache = KeyedCache(tmp_path)
    cache.get_or_build("entry", {"a": 1}, lambda: {"v": torch.arange(10000)})
    path = cache.path("entry", cache_key({"a": 1}))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # e.g. a full disk or a killed copy
    payload, built = cache.get_or_build("entry", {"a": 1}, lambda: {"v": torch.arange(3)})
    assert built and torch.equal(payload["v"], torch.arange(3)) and "unreadable" in caplog.text


def test_touching_an_input_changes_the_key(tmp_path):
    data = tmp_path / "input.bin"
    data.write_bytes(b"1234")
    cache = KeyedCache(tmp_path / "cache")
    parts = lambda: {"files": fingerprint_files([data], tmp_path)}  # noqa: E731
    cache.get_or_build("e", parts(), lambda: {"v": 1})
    assert cache.get_or_build("e", parts(), lambda: {"v": 2})[1] is False
    st = data.stat()
    os.utime(data, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert cache.get_or_build("e", parts(), lambda: {"v": 3}) == ({"v": 3}, True)
    assert fingerprint_files([data], tmp_path)[0][:2] == ["input.bin", 4]


def test_key_is_order_independent_and_setting_sensitive():
    assert cache_key({"a": 1, "b": [1, 2]}) == cache_key({"b": [1, 2], "a": 1})
    assert cache_key({"a": 1}) != cache_key({"a": 1.5})


# ------------------------------------------------------------------------- the code part of the key
BUILDER_FILES = ("data/windows.py", "data/dataset.py", "data/bps.py", "data/sdf_grid.py", "data/fullbody.py",
                 "data/objects.py", "data/text_encoder.py", "format/representation.py", "format/canonical.py",
                 "format/bps_basis.py", "body/skeleton.py", "body/rotations.py")


def test_the_key_covers_every_module_that_builds_the_cache():
    found = {p.relative_to(cache_module.PACKAGE_ROOT).as_posix() for p in cache_module.module_sources(
        cache_module.CACHE_BUILDERS)}
    assert set(BUILDER_FILES) <= found  # data/text_encoder.py is imported lazily, inside a method
    assert not {f for f in found if f.startswith(("lightning/", "models/", "diffusion/", "synthetic/", "viz/"))}


def _copy_sources(tmp_path):
    root = tmp_path / "mamihoi"
    shutil.copytree(cache_module.PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__", "*.yaml"))
    return root


def _digest(root):
    return cache_module.source_digest(cache_module.module_sources(cache_module.CACHE_BUILDERS, root), root)


@pytest.mark.parametrize("rel", ["data/windows.py", "format/representation.py", "body/skeleton.py"])
def test_changing_a_statement_of_a_builder_changes_the_key(tmp_path, rel):
    root = _copy_sources(tmp_path)
    before = _digest(root)
    assert before == cache_module.code_fingerprint()  # the copy is the installed code
    path = root / rel
    path.write_text(path.read_text() + "\n_EXTRA = 1\n")
    assert _digest(root) != before


def test_comments_docstrings_and_layout_leave_the_key_alone(tmp_path):
    root = _copy_sources(tmp_path)
    before = _digest(root)
    path = root / "data/windows.py"
    text = path.read_text()
    head, body = text.split('"""', 2)[1], text.split('"""', 2)[2]
    path.write_text('"""' + head + ' A reworded docstring."""\n# a new comment\n\n\n' + body)
    assert _digest(root) == before


def test_a_new_import_joins_the_key(tmp_path):
    """A module the builders start importing (here lazily, inside a function) is hashed from then on."""
    root = _copy_sources(tmp_path)
    (root / "data/helper.py").write_text("VALUE = 1\n")
    path = root / "data/windows.py"
    path.write_text(path.read_text() + "\n\ndef _uses_helper():\n    from .helper import VALUE\n    return VALUE\n")
    before = _digest(root)
    assert root / "data/helper.py" in cache_module.module_sources(cache_module.CACHE_BUILDERS, root)
    (root / "data/helper.py").write_text("VALUE = 2\n")
    assert _digest(root) != before


def test_cache_key_includes_the_code(monkeypatch):
    assert cache_module.CACHE_VERSION == cache_module.code_fingerprint()  # the old name, now derived
    key = cache_key({"a": 1})
    monkeypatch.setattr(cache_module, "code_fingerprint", lambda: "another-code-version")
    assert cache_key({"a": 1}) != key
    with pytest.raises(ValueError, match="not a module under"):
        cache_module.module_sources(["mamihoi.data.no_such_module"])
