"""Atomic writes: the file appears whole or not at all; ``fsync=False`` skips only the flush."""
from __future__ import annotations

import os

import pytest

from opencood_radar.utils import atomic


def _fsync_counter(monkeypatch):
    calls = []
    real = os.fsync
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (calls.append(fd), real(fd))[1])
    return calls


def test_default_fsyncs_and_writes(tmp_path, monkeypatch):
    calls = _fsync_counter(monkeypatch)
    p = tmp_path / "a.txt"
    atomic.atomic_write_text(str(p), "hello")
    assert p.read_text() == "hello" and len(calls) == 1


def test_fsync_false_skips_flush_but_stays_atomic(tmp_path, monkeypatch):
    calls = _fsync_counter(monkeypatch)
    p = tmp_path / "b.bin"
    atomic.atomic_write_bytes(str(p), b"\x00\x01", fsync=False)
    assert p.read_bytes() == b"\x00\x01" and calls == []
    # a failure inside the block leaves the old file and no temporary behind
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(str(p), fsync=False) as tmp:
            open(tmp, "wb").write(b"partial")
            raise RuntimeError("boom")
    assert p.read_bytes() == b"\x00\x01"
    assert sorted(os.listdir(tmp_path)) == ["b.bin"]
