"""annotate_video writes under a temporary name: an interrupted run leaves no annotated.mp4."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from fishtrack.core.config.camera import CameraIntrinsics
from fishtrack.dive import DiveMetadata, open_dive
from fishtrack.report import annotate_video
from fishtrack.tracks import Track
from fishtrack.video import VideoWriter

W, H, N = 64, 48, 12


@pytest.fixture()
def dive_and_track(tmp_path):
    rng = np.random.default_rng(0)
    with VideoWriter(tmp_path / "video.mkv", 10.0, (W, H)) as w:
        for _ in range(N):
            w.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    DiveMetadata(video="video.mkv", camera=CameraIntrinsics(W, H, 55.0, 31.5, 23.5),
                 fps=10.0, n_frames=N).save(tmp_path)
    cols = {"frame": np.arange(N), "time_s": np.arange(N) / 10.0, "valid": np.ones(N, bool),
            "x_px": np.full(N, 30.0), "y_px": np.full(N, 20.0)}
    return open_dive(tmp_path), Track(cols), tmp_path / "out"


def test_complete_run_writes_a_playable_video(dive_and_track):
    dive, track, out = dive_and_track
    path = annotate_video(dive, track, out / "annotated.mp4", show_progress=False)
    cap = cv2.VideoCapture(str(path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N
    cap.release()
    assert os.listdir(out) == ["annotated.mp4"]


def test_interrupted_run_leaves_no_annotated_mp4(dive_and_track, monkeypatch):
    dive, track, out = dive_and_track
    real_prepare = VideoWriter._prepare  # the caller's side of the (background) writer

    def prepare_then_die(self, frame, index=None):
        if index == 5:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the video
        return real_prepare(self, frame, index)

    monkeypatch.setattr(VideoWriter, "_prepare", prepare_then_die)
    with pytest.raises(KeyboardInterrupt):
        annotate_video(dive, track, out / "annotated.mp4", show_progress=False)
    assert not (out / "annotated.mp4").exists()
    assert os.listdir(out) == []  # no temporary file left either


def test_encoding_error_reaches_the_caller_with_the_file_named(dive_and_track, monkeypatch):
    """The encoder runs in a thread of its own (BackgroundVideoWriter): its failure is raised
    by annotate_video, naming annotated.mp4 and the frame, and no file is left."""
    from fishtrack.video import VideoError

    dive, track, out = dive_and_track
    real_append = VideoWriter._append

    def append_then_fail(self, bgr):
        if self.n_written == 7:
            raise OSError("disk full")
        real_append(self, bgr)

    monkeypatch.setattr(VideoWriter, "_append", append_then_fail)
    with pytest.raises(VideoError, match=r"annotated\.mp4: encoding frame 7 failed: disk full"):
        annotate_video(dive, track, out / "annotated.mp4", show_progress=False)
    assert os.listdir(out) == []


def test_background_writer_writes_the_frames_of_a_plain_writer(tmp_path):
    """Same frames, same order, every one encoded once close() returns (lossless HuffYUV/FFV1,
    so the decoded frames are compared exactly)."""
    from fishtrack.video import BackgroundVideoWriter, VideoReader

    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(40)]
    with VideoWriter(tmp_path / "plain.mkv", 10.0, (W, H)) as w:
        for f in frames:
            w.write(f)
    bg = BackgroundVideoWriter(VideoWriter(tmp_path / "bg.mkv", 10.0, (W, H)), depth=2)
    for f in frames:
        bg.write(f)
    bg.close()
    assert bg.n_written == len(frames)
    with pytest.raises(ValueError, match="writer is closed"):
        bg.write(frames[0])
    with BackgroundVideoWriter(VideoWriter(tmp_path / "bad.mkv", 10.0, (W, H))) as bad:
        with pytest.raises(ValueError, match=r"bad\.mkv: frame 0: expected uint8"):
            bad.write(np.zeros((H, W, 3), np.float32))  # checked in the caller's thread
    a = [fb for fb in VideoReader(tmp_path / "plain.mkv")]
    b = [fb for fb in VideoReader(tmp_path / "bg.mkv")]
    assert len(a) == len(b) == len(frames)
    for x, y, f in zip(a, b, frames):
        np.testing.assert_array_equal(np.asarray(y), np.asarray(x))
        np.testing.assert_array_equal(np.asarray(y), f)
