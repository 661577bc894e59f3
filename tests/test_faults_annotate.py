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

    def prepare_then_die(self, frame, index=None, **kw):
        if index == 5:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the video
        return real_prepare(self, frame, index, **kw)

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


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_drawing_in_bgr_equals_the_rgb_drawing_converted(scale):
    """annotate_video draws on the BGR frame with the colours swapped, instead of drawing in
    RGB and converting the (2x) frame: the pixels must be the same, bit for bit, for every
    element drawn (truth cross, tail and body lines, square, arrow, box, anti-aliased caption)."""
    from fishtrack.report import _draw_frame

    rng = np.random.default_rng(2)
    h, w = int(H * scale), int(W * scale)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    cols = {"valid": np.array([True]), "x_px": np.array([30.2]), "y_px": np.array([20.7]),
            "tail_x0": np.array([5.0]), "tail_y0": np.array([6.0]), "tail_x1": np.array([25.0]),
            "tail_y1": np.array([18.0]), "body_x0": np.array([25.0]), "body_y0": np.array([18.0]),
            "body_x1": np.array([50.0]), "body_y1": np.array([30.0]),
            "orientation_rad": np.array([0.4]), "box_x": np.array([10.0]), "box_y": np.array([8.0]),
            "box_w": np.array([30.0]), "box_h": np.array([20.0]), "state_valid": np.array([True]),
            "range_m": np.array([1.23]), "range_m_sd": np.array([0.05]),
            "bearing_rad": np.array([-0.1]), "depth_m": np.array([0.2])}
    truth = {"visible": np.array([True]), "x_px": np.array([31.0]), "y_px": np.array([22.0])}
    a = rgb.copy()
    _draw_frame(a, 0, 0, scale, cols, truth, 10.0, True, bgr=False)
    b = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    _draw_frame(b, 0, 0, scale, cols, truth, 10.0, True, bgr=True)
    assert not np.array_equal(a, rgb)  # something was drawn
    np.testing.assert_array_equal(b, cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    # the 2x enlargement (nearest) commutes with the channel swap
    small = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        cv2.resize(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST),
        cv2.cvtColor(cv2.resize(small, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST), cv2.COLOR_RGB2BGR))
