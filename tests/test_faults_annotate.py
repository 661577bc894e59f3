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
    real_write = VideoWriter.write

    def write_then_die(self, frame):
        if self.n_written == 5:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the video
        real_write(self, frame)

    monkeypatch.setattr(VideoWriter, "write", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        annotate_video(dive, track, out / "annotated.mp4", show_progress=False)
    assert not (out / "annotated.mp4").exists()
    assert os.listdir(out) == []  # no temporary file left either
