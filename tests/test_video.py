"""VideoReader on lossy (MJPG) AVI files: damaged frames, containers that declare no frame
count, and seeks that land on the wrong frame. Frames are smooth and distinct, so each
delivered frame is identified by its closest original (exact truth, through a lossy codec)."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from fishtrack.video import VideoReader

W, H, N, FPS = 64, 48, 30, 25.0
DAMAGED = 12  # index of the frame whose JPEG bytes are destroyed


def _frames() -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([np.stack([np.sin(xx / 6 + i * 0.7) * 100 + 128,
                               np.cos(yy / 5 + i * 0.3) * 100 + 128,
                               np.full((H, W), i * 8.0)], -1).astype(np.uint8)
                     for i in range(N)])


FRAMES = _frames()


def _identify(frame: np.ndarray) -> int:
    err = np.abs(FRAMES.astype(int) - frame.astype(int)).mean(axis=(1, 2, 3))
    return int(np.argmin(err))


def _riff_chunks(data: bytes, start: int = 0, end: int | None = None) -> list[tuple[bytes, int, int]]:
    """(fourcc, offset of the chunk's data, data size) of every chunk, depth first.

    RIFF and LIST chunks are entered (their 4-byte form type is skipped); chunks are padded
    to even sizes.
    """
    end = len(data) if end is None else end
    out = []
    pos = start
    while pos + 8 <= end:
        cid = data[pos:pos + 4]
        size = struct.unpack_from("<I", data, pos + 4)[0]
        out.append((cid, pos + 8, size))
        if cid in (b"RIFF", b"LIST"):
            out += _riff_chunks(data, pos + 12, pos + 8 + size)
        pos += 8 + size + (size & 1)
    return out


def _write_mjpg(path: Path) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert writer.isOpened()
    for f in FRAMES:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()


def _make_avi(path: Path, *, zero_count: bool, damage: bool) -> Path:
    """An MJPG AVI of FRAMES, optionally with its declared frame counts zeroed (avih
    dwTotalFrames, the video strh dwLength, OpenDML dmlh dwTotalFrames) and/or frame
    DAMAGED's JPEG data cut after its first quarter."""
    _write_mjpg(path)
    data = bytearray(path.read_bytes())
    chunks = _riff_chunks(bytes(data))
    if zero_count:
        for cid, off, _ in chunks:
            if cid == b"avih":
                struct.pack_into("<I", data, off + 16, 0)      # dwTotalFrames
            elif cid == b"strh" and data[off:off + 4] == b"vids":
                struct.pack_into("<I", data, off + 32, 0)      # dwLength
            elif cid == b"dmlh":
                struct.pack_into("<I", data, off, 0)           # dwTotalFrames
    if damage:
        video = [(off, size) for cid, off, size in chunks if cid in (b"00dc", b"00db")]
        assert len(video) == N
        off, size = video[DAMAGED]
        data[off + size // 4: off + size] = bytes(size - size // 4)
    path.write_bytes(bytes(data))
    return path


def _check_own_frames(got):
    for i, f in got:
        if f is not None:
            assert _identify(f) == i, f"frame delivered as {i} is frame {_identify(f)}"


def test_zeroed_count_is_what_opencv_reports(tmp_path):
    path = _make_avi(tmp_path / "nocount.avi", zero_count=True, damage=False)
    cap = cv2.VideoCapture(str(path))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 0      # the case the reader must survive
    cap.release()
    reader = VideoReader(path)
    assert reader.n_frames == 0
    got = list(reader.frames())
    assert [i for i, _ in got] == list(range(N))
    _check_own_frames(got)
    assert reader.problems == []


@pytest.mark.parametrize("zero_count", [True, False])
def test_damaged_frame_without_declared_count_keeps_reading(tmp_path, zero_count):
    path = _make_avi(tmp_path / "damaged.avi", zero_count=zero_count, damage=True)
    reader = VideoReader(path)
    got = list(reader.frames())
    # Every frame comes under its own index; only the damaged one is missing.
    assert [i for i, _ in got] == list(range(N))
    assert [i for i, f in got if f is None] == [DAMAGED]
    _check_own_frames(got)
    assert len(reader.problems) == 1
    assert "damaged.avi" in reader.problems[0] and f"frame {DAMAGED}:" in reader.problems[0]


@pytest.mark.parametrize("zero_count", [True, False])
def test_seek_past_damaged_frame_delivers_own_frames(tmp_path, zero_count):
    # OpenCV's seek decodes forward from up to 16 frames before the target and stops at
    # the damaged frame: it lands on frame DAMAGED + 1 whatever the target.
    path = _make_avi(tmp_path / "damaged.avi", zero_count=zero_count, damage=True)
    reader = VideoReader(path)
    for start in (DAMAGED + 2, DAMAGED + 8, N - 3):
        got = list(reader.frames(start=start, stop=start + 3))
        assert [i for i, _ in got] == list(range(start, start + 3))
        assert all(f is not None for _, f in got)
        _check_own_frames(got)
    assert reader.problems == []
    # A range over the damage reports that frame, as damage, and nothing else.
    got = list(reader.frames(start=DAMAGED - 1, stop=DAMAGED + 2))
    assert [i for i, _ in got] == [DAMAGED - 1, DAMAGED, DAMAGED + 1]
    assert got[1][1] is None
    _check_own_frames(got)
    assert len(reader.problems) == 1 and f"frame {DAMAGED}:" in reader.problems[0]


def test_seek_that_overshoots_is_not_reported_as_damage(tmp_path, monkeypatch):
    # A backend whose seek lands late (as inexact seeks in long-GOP codecs can): the frames
    # it jumped over are intact and must be delivered, not reported as a damaged stretch.
    path = _make_avi(tmp_path / "clean.avi", zero_count=False, damage=False)
    reader = VideoReader(path)

    real_capture = cv2.VideoCapture

    class LateSeek:  # a wrapper: subclassing cv2.VideoCapture segfaults at exit
        def __init__(self, *args):
            self._cap = real_capture(*args)

        def set(self, prop, value):
            if prop == cv2.CAP_PROP_POS_FRAMES:
                value += 4
            return self._cap.set(prop, value)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    monkeypatch.setattr(cv2, "VideoCapture", LateSeek)
    got = list(reader.frames(start=10, stop=16))
    assert [i for i, _ in got] == list(range(10, 16))
    assert all(f is not None for _, f in got)
    _check_own_frames(got)
    assert reader.problems == []


def test_frame_crc32_equals_zlib_of_the_frames_bytes():
    """The checksum reads the array's buffer in place: the same value as zlib over ``tobytes``
    (C order, uint8), for contiguous, strided, transposed, other-dtype and empty frames."""
    import zlib

    from fishtrack.video import frame_crc32

    rng = np.random.default_rng(5)
    frame = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    for a in (frame, frame[:, ::2], frame.transpose(1, 0, 2), frame.astype(np.int64),
              np.zeros((0, 4, 3), np.uint8)):
        want = zlib.crc32(np.ascontiguousarray(a, dtype=np.uint8).tobytes()) & 0xFFFFFFFF
        assert frame_crc32(a) == want
