"""fishtrack.atomic: write-then-rename leaves either the old file or the complete new one."""

from __future__ import annotations

import hashlib
import os

import pytest

from fishtrack.atomic import (
    TEMP_SUFFIX,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    sha256_file,
)


class _Boom(RuntimeError):
    pass


def test_write_bytes_and_text(tmp_path):
    p = atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01abc")
    assert p.read_bytes() == b"\x00\x01abc"
    atomic_write_text(tmp_path / "a.bin", "line\r\nnext\n")
    assert (tmp_path / "a.bin").read_bytes() == b"line\r\nnext\n"
    assert sorted(os.listdir(tmp_path)) == ["a.bin"]


def test_failure_inside_context_leaves_no_file(tmp_path):
    target = tmp_path / "track.csv"
    with pytest.raises(_Boom):
        with atomic_path(target) as tmp:
            tmp.write_text("frame,time_s\n0,0\n")
            raise _Boom("killed half way")
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_failure_keeps_older_file(tmp_path):
    target = tmp_path / "track.csv"
    target.write_text("old complete file\n")
    with pytest.raises(_Boom):
        with atomic_path(target) as tmp:
            tmp.write_text("new, half")
            raise _Boom()
    assert target.read_text() == "old complete file\n"
    assert os.listdir(tmp_path) == ["track.csv"]


def test_temp_path_is_beside_target_and_keeps_suffix(tmp_path):
    target = tmp_path / "sub" / "annotated.mp4"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent
        assert tmp.name.startswith(".") and tmp.name.endswith(TEMP_SUFFIX + ".mp4")
        assert not target.exists()
        tmp.write_bytes(b"x")
    assert target.read_bytes() == b"x"


def test_clean_exit_without_writing_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing was written"):
        with atomic_path(tmp_path / "x.txt"):
            pass
    assert os.listdir(tmp_path) == []


def test_sha256_matches_hashlib(tmp_path):
    data = os.urandom(3 * (1 << 20) + 17)  # spans several read chunks
    (tmp_path / "f").write_bytes(data)
    assert sha256_file(tmp_path / "f") == hashlib.sha256(data).hexdigest()
    (tmp_path / "e").write_bytes(b"")
    assert sha256_file(tmp_path / "e") == \
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
