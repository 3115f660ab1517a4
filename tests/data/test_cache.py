"""Keyed atomic caches: round trip, key changes, stale entries, corrupt files, touched inputs."""

from __future__ import annotations

import os

import pytest
import torch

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
