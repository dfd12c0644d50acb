"""bbt.apps.files.atomic_write: the target holds the old content or all of the new one."""

from __future__ import annotations

import os
import stat

import pytest

from bbt.apps import files
from bbt.apps.files import atomic_write


def test_writes_text_and_bytes_and_creates_folders(tmp_path):
    f = tmp_path / "a" / "b" / "out.json"
    atomic_write(f, "héllo\r\nworld\n")
    assert f.read_bytes() == "héllo\r\nworld\n".encode()    # UTF-8, no newline translation
    atomic_write(f, b"\x00\x01raw")
    assert f.read_bytes() == b"\x00\x01raw"
    assert sorted(p.name for p in f.parent.iterdir()) == ["out.json"]


def test_respects_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "x.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x.txt").stat().st_mode) == 0o640


class _Boom(Exception):
    pass


def test_failure_while_writing_keeps_old_content_and_no_temp_file(tmp_path, monkeypatch):
    f = tmp_path / "out.txt"
    f.write_text("old")
    real_fsync = os.fsync
    seen = []

    def failing_fsync(fd):
        # the new data are (partly) in the temporary file, not in the target
        seen.append(sorted(p.name for p in tmp_path.iterdir()))
        assert f.read_text() == "old"
        raise _Boom

    monkeypatch.setattr(files.os, "fsync", failing_fsync)
    with pytest.raises(_Boom):
        atomic_write(f, "new content " * 1000)
    monkeypatch.setattr(files.os, "fsync", real_fsync)
    assert len(seen) == 1 and len(seen[0]) == 2              # target + its temporary file
    assert f.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_failure_in_replace_cleans_up(tmp_path, monkeypatch):
    f = tmp_path / "out.txt"
    f.write_text("old")

    def failing_replace(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(files.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk on fire"):
        atomic_write(f, "new")
    assert f.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_bad_data_type_leaves_nothing(tmp_path):
    with pytest.raises(TypeError):
        atomic_write(tmp_path / "out.txt", 3)
    assert list(tmp_path.iterdir()) == []
