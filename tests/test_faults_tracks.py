"""Track CSV integrity (issue 14, bad-input probe): a track file cut short is refused.

The files are laid out byte by byte here (header line, rows, closing line with hashlib's
SHA-256), independently of `Track.to_csv`.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from fishtrack.tracks import INTEGRITY_UNVERIFIED, INTEGRITY_VERIFIED, Track, TrackFileError

N_ROWS = 1800
CUT_ROWS = 379


def _rows(n: int) -> list[bytes]:
    return [f"{i},{i / 30:.6g},{i % 2},{100 + i * 0.5:.6g},{50.25:.6g}\n".encode()
            for i in range(n)]


def _framed(n: int) -> bytes:
    body = f"# fishtrack-track rows={n}\n".encode() + b"frame,time_s,valid,x_px,y_px\n" \
        + b"".join(_rows(n))
    return body + f"# end rows={n} sha256={hashlib.sha256(body).hexdigest()}\n".encode()


def test_framed_file_reads_and_is_verified(tmp_path):
    (tmp_path / "t.csv").write_bytes(_framed(N_ROWS))
    tr = Track.read_csv(tmp_path / "t.csv")
    assert len(tr) == N_ROWS
    assert tr.info["integrity"] == INTEGRITY_VERIFIED
    np.testing.assert_array_equal(tr["frame"], np.arange(N_ROWS))
    np.testing.assert_array_equal(tr["valid"], np.arange(N_ROWS) % 2 == 1)


def test_truncated_at_row_boundary_is_refused(tmp_path):
    data = _framed(N_ROWS)
    lines = data.splitlines(keepends=True)
    cut = b"".join(lines[:2 + CUT_ROWS])  # first line, header, 379 complete rows
    assert cut.endswith(b"\n")
    (tmp_path / "track.csv").write_bytes(cut)
    with pytest.raises(TrackFileError) as err:
        Track.read_csv(tmp_path / "track.csv")
    msg = str(err.value)
    assert "track.csv" in msg and f"{CUT_ROWS} rows found" in msg and f"{N_ROWS} declared" in msg


def test_altered_byte_is_refused(tmp_path):
    data = bytearray(_framed(50))
    i = data.index(b"100.5")
    data[i:i + 5] = b"900.5"
    (tmp_path / "t.csv").write_bytes(bytes(data))
    with pytest.raises(TrackFileError, match="t.csv: checksum mismatch"):
        Track.read_csv(tmp_path / "t.csv")


def test_rows_dropped_in_the_middle_are_refused(tmp_path):
    lines = _framed(50).splitlines(keepends=True)
    del lines[10]
    (tmp_path / "t.csv").write_bytes(b"".join(lines))
    with pytest.raises(TrackFileError, match="49 rows found, 50 declared"):
        Track.read_csv(tmp_path / "t.csv")


def test_unframed_file_reads_with_a_note(tmp_path):
    (tmp_path / "old.csv").write_bytes(b"frame,time_s,valid,x_px,y_px\n" + b"".join(_rows(7)))
    tr = Track.read_csv(tmp_path / "old.csv")
    assert len(tr) == 7 and tr.info["integrity"] == INTEGRITY_UNVERIFIED


def test_writer_produces_the_framed_layout(tmp_path):
    n = 12
    cols = {"frame": np.arange(n), "time_s": np.arange(n) / 30, "valid": np.arange(n) % 2 == 1,
            "x_px": 100 + np.arange(n) * 0.5, "y_px": np.full(n, 50.25)}
    path = Track(cols).to_csv(tmp_path / "t.csv")
    assert path.read_bytes() == _framed(n)
    assert os.listdir(tmp_path) == ["t.csv"]  # no temporary file left


def test_interrupted_write_keeps_the_older_file(tmp_path, monkeypatch):
    old = _framed(5)
    (tmp_path / "t.csv").write_bytes(old)
    import fishtrack.atomic as atomic

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(atomic.os, "replace", killed)
    cols = {"frame": np.arange(3), "time_s": np.zeros(3), "valid": np.ones(3, bool),
            "x_px": np.zeros(3), "y_px": np.zeros(3)}
    with pytest.raises(KeyboardInterrupt):
        Track(cols).to_csv(tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == old
    assert os.listdir(tmp_path) == ["t.csv"]
