"""Track CSV integrity (issue 14, bad-input probe): a track file cut short is refused.

The CSV and its sidecar are laid out byte by byte here (csv-module line endings, hashlib's
SHA-256, json), independently of `Track.to_csv`.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from fishtrack.tracks import INTEGRITY_UNVERIFIED, INTEGRITY_VERIFIED, Track, TrackFileError

N_ROWS = 1800
CUT_ROWS = 379
HEADER = ["frame", "time_s", "valid", "x_px", "y_px"]


def _rows(n: int) -> list[bytes]:
    return [f"{i},{i / 30:.6g},{i % 2},{100 + i * 0.5:.6g},{50.25:.6g}\r\n".encode()
            for i in range(n)]


def _csv(n: int) -> bytes:
    return (",".join(HEADER) + "\r\n").encode() + b"".join(_rows(n))


def _sidecar(data: bytes, n: int) -> str:
    return json.dumps({"format": "fishtrack-track", "version": 1, "rows": n,
                       "sha256": hashlib.sha256(data).hexdigest(), "columns": HEADER},
                      indent=1) + "\n"


def _lay_out(folder, n: int = N_ROWS, name: str = "track.csv"):
    data = _csv(n)
    (folder / name).write_bytes(data)
    (folder / (name + ".meta.json")).write_text(_sidecar(data, n))
    return folder / name


def test_file_with_sidecar_reads_and_is_verified(tmp_path):
    tr = Track.read_csv(_lay_out(tmp_path))
    assert len(tr) == N_ROWS
    assert tr.info["integrity"] == INTEGRITY_VERIFIED
    np.testing.assert_array_equal(tr["frame"], np.arange(N_ROWS))
    np.testing.assert_array_equal(tr["valid"], np.arange(N_ROWS) % 2 == 1)


def test_truncated_at_row_boundary_is_refused(tmp_path):
    path = _lay_out(tmp_path)
    lines = path.read_bytes().splitlines(keepends=True)
    cut = b"".join(lines[:1 + CUT_ROWS])  # header and 379 complete rows
    assert cut.endswith(b"\r\n")
    path.write_bytes(cut)
    with pytest.raises(TrackFileError) as err:
        Track.read_csv(path)
    msg = str(err.value)
    assert "track.csv" in msg and f"{CUT_ROWS} rows found, {N_ROWS} declared" in msg \
        and "truncated" in msg, msg


def test_altered_byte_is_refused(tmp_path):
    path = _lay_out(tmp_path, 50)
    data = bytearray(path.read_bytes())
    i = data.index(b"100.5")
    data[i:i + 5] = b"900.5"
    path.write_bytes(bytes(data))
    with pytest.raises(TrackFileError, match="track.csv: checksum mismatch"):
        Track.read_csv(path)


def test_rows_dropped_in_the_middle_are_refused(tmp_path):
    path = _lay_out(tmp_path, 50)
    lines = path.read_bytes().splitlines(keepends=True)
    del lines[10]
    path.write_bytes(b"".join(lines))
    with pytest.raises(TrackFileError, match="49 rows found, 50 declared"):
        Track.read_csv(path)


def test_unreadable_sidecar_is_refused(tmp_path):
    path = _lay_out(tmp_path, 5)
    (tmp_path / "track.csv.meta.json").write_text('{"rows": ')
    with pytest.raises(TrackFileError, match="track.csv.meta.json: unreadable track sidecar"):
        Track.read_csv(path)


def test_file_without_sidecar_reads_with_a_note(tmp_path):
    (tmp_path / "old.csv").write_bytes(_csv(7))
    tr = Track.read_csv(tmp_path / "old.csv")
    assert len(tr) == 7 and tr.info["integrity"] == INTEGRITY_UNVERIFIED


def _track(n: int) -> Track:
    return Track({"frame": np.arange(n), "time_s": np.arange(n) / 30,
                  "valid": np.arange(n) % 2 == 1, "x_px": 100 + np.arange(n) * 0.5,
                  "y_px": np.full(n, 50.25)})


def test_writer_produces_the_laid_out_bytes(tmp_path):
    path = _track(12).to_csv(tmp_path / "t.csv")
    assert path.read_bytes() == _csv(12)
    assert (tmp_path / "t.csv.meta.json").read_text() == _sidecar(_csv(12), 12)
    assert sorted(os.listdir(tmp_path)) == ["t.csv", "t.csv.meta.json"]  # no temp file left


def test_interrupted_write_keeps_the_older_file(tmp_path, monkeypatch):
    old = _lay_out(tmp_path, 5, "t.csv").read_bytes()
    import fishtrack.atomic as atomic

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        _track(3).to_csv(tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == old
    assert os.listdir(tmp_path) == ["t.csv"]  # complete old CSV, read unverified
    assert len(Track.read_csv(tmp_path / "t.csv")) == 5
