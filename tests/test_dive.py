"""Dive folder format, metadata validation, and streaming video I/O (issue 2, item 5)."""

from __future__ import annotations

import inspect
import json
import math
import shutil
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fishtrack.core.config.camera import CameraIntrinsics, FishPrior, SensorMounting
from fishtrack.dive import (
    DiveError,
    DiveMetadata,
    FrameBatch,
    create_dive_from_video,
    open_dive,
    read_truth_csv,
)
from fishtrack.video import VideoError, VideoReader, VideoWriter

W, H, N, FPS = 64, 48, 20, 25.0


def _known_frames(n: int = N, w: int = W, h: int = H) -> np.ndarray:
    """Frames with random content plus the frame index burnt into a corner block."""
    rng = np.random.default_rng(1234)
    frames = rng.integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)
    frames[:, :4, :4, :] = (np.arange(n, dtype=np.uint8) * 7)[:, None, None, None]
    return frames


@pytest.fixture(scope="session")
def known_video(tmp_path_factory) -> tuple[Path, np.ndarray]:
    frames = _known_frames()
    path = tmp_path_factory.mktemp("video") / "known.mkv"
    with VideoWriter(path, FPS, (W, H)) as writer:
        for f in frames:
            writer.write(f)
    assert writer.lossless, "this OpenCV build should write HuffYUV or FFV1"
    return path, frames


@pytest.fixture()
def known_dive(tmp_path, known_video) -> Path:
    video, _ = known_video
    shutil.copy(video, tmp_path / "video.mkv")
    meta = DiveMetadata(video="video.mkv", camera=CameraIntrinsics(W, H, 60.0, 31.5, 23.5),
                        fps=FPS, n_frames=N)
    meta.save(tmp_path)
    return tmp_path


# ----------------------------------------------------------------------------- camera config


def test_camera_from_fov_matches_pinhole_formula():
    cam = CameraIntrinsics.from_fov(320, 240, math.radians(60.0))
    assert cam.focal_px == pytest.approx(160.0 / math.tan(math.radians(30.0)), rel=1e-12)
    assert (cam.cx, cam.cy) == (159.5, 119.5)
    pts = np.array([[1.0, 0.2, -0.1], [2.0, -0.5, 0.3]])
    uv = cam.project(pts)
    np.testing.assert_allclose(uv[:, 0], cam.cx + cam.focal_px * pts[:, 1] / pts[:, 0])
    np.testing.assert_allclose(uv[:, 1], cam.cy + cam.focal_px * pts[:, 2] / pts[:, 0])


def test_fish_prior_thesis_values():
    fish = FishPrior()
    assert fish.length_m == 0.30 and fish.tail_length_m == 0.09
    assert fish.tail_length_var_m2 == pytest.approx(0.5e-4)      # 0.5 cm²
    assert fish.body_line_width_m == 0.007
    assert fish.body_line_width_var_m2 == pytest.approx(0.05e-4)  # 0.05 cm²
    with pytest.raises(ValueError):
        FishPrior(length_m=-1.0)


# ----------------------------------------------------------------------------- video I/O


def test_lossless_writer_round_trips_exactly(known_video):
    path, frames = known_video
    reader = VideoReader(path)
    assert (reader.width, reader.height, reader.n_frames) == (W, H, N)
    assert reader.fps == pytest.approx(FPS)
    got = list(reader.frames())
    assert [i for i, _ in got] == list(range(N))
    np.testing.assert_array_equal(np.stack([f for _, f in got]), frames)
    assert reader.problems == []


def test_writer_is_lossless_huffyuv_and_refuses_odd_sides(tmp_path):
    """HuffYUV (fast to decode), every decoded pixel the written one; an odd side, which
    OpenCV's writers crop by one pixel without an error, is refused by name."""
    frames = np.random.default_rng(7).integers(0, 256, (5, 48, 64, 3), dtype=np.uint8)
    path = tmp_path / "v.mkv"
    with VideoWriter(path, FPS, (64, 48)) as writer:
        for f in frames:
            writer.write(f)
    assert (writer.fourcc, writer.lossless) == ("HFYU", True)
    # Decoded by plain OpenCV, not our reader: BGR, so compare reversed channels.
    cap = cv2.VideoCapture(str(path))
    got = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        got.append(bgr[..., ::-1])
    cap.release()
    np.testing.assert_array_equal(np.stack(got), frames)
    for size in ((65, 48), (64, 47)):
        with pytest.raises(VideoError, match=rf"odd.mkv: frame size {size[0]}x{size[1]} has an odd side"):
            VideoWriter(tmp_path / "odd.mkv", FPS, size)


def test_reader_converts_bgr_to_rgb(tmp_path):
    # Write with OpenCV directly (BGR): pure red in RGB must come back as (255, 0, 0).
    path = tmp_path / "red.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, (32, 16))
    bgr = np.zeros((16, 32, 3), np.uint8)
    bgr[..., 2] = 255
    w.write(bgr)
    w.release()
    (_, frame), = list(VideoReader(path).frames())
    assert tuple(frame[0, 0]) == (255, 0, 0)


def test_writer_rejects_bad_frames(tmp_path):
    with VideoWriter(tmp_path / "x.mkv", 10, (32, 16)) as w:
        with pytest.raises(ValueError, match="shape"):
            w.write(np.zeros((16, 31, 3), np.uint8))
        with pytest.raises(ValueError, match="uint8"):
            w.write(np.zeros((16, 32, 3), np.float32))
        w.write(np.zeros((16, 32), np.uint8))  # gray is accepted
    with pytest.raises(ValueError):
        VideoWriter(tmp_path / "y.mkv", 0, (32, 16))


def test_garbage_file_raises_video_error_naming_file(tmp_path):
    path = tmp_path / "garbage.mkv"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(VideoError, match="garbage.mkv"):
        VideoReader(path)
    with pytest.raises(VideoError, match="nothere.mkv"):
        VideoReader(tmp_path / "nothere.mkv")
    assert issubclass(VideoError, ValueError)


def test_truncated_video_delivers_earlier_frames(tmp_path, known_video):
    src, frames = known_video
    data = src.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: len(data) // 2])
    out = create_dive_from_video(cut, tmp_path / "dive", focal_px=60.0)
    dive = open_dive(out)
    delivered = [b for b in dive.frames(batch_size=4)]
    index = np.concatenate([b.index for b in delivered])
    ok = np.concatenate([b.ok for b in delivered])
    got = np.concatenate([b.frames for b in delivered])
    assert 0 < ok.sum() < N
    np.testing.assert_array_equal(index, np.arange(len(index)))
    np.testing.assert_array_equal(got[ok], frames[index[ok]])
    assert any("frame" in p and "cut.mkv" in p for p in dive.problems), dive.problems


def test_corrupt_middle_reports_frames_and_keeps_reading(tmp_path, known_video):
    src, frames = known_video
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 3000] = bytes(3000)
    bad = tmp_path / "bad.mkv"
    bad.write_bytes(bytes(data))
    reader = VideoReader(bad)
    got = list(reader.frames())
    decoded = [(i, f) for i, f in got if f is not None]
    # Frames after the damage are delivered, each under its own index.
    assert decoded[-1][0] == N - 1
    missing = {i for i, f in got if f is None}
    assert missing and len(decoded) < N
    wrong = [i for i, f in decoded if not np.array_equal(f, frames[i])]
    # FFmpeg may conceal one damaged frame (it returns it with no error, so no reader can
    # tell); anything else that decodes must be exact and under its own index.
    assert len(wrong) <= 1 and all(i + 1 in missing or i - 1 in missing for i in wrong), wrong
    assert any("frame" in p and "bad.mkv" in p for p in reader.problems)
    # The undecodable ones are reported as None, in order.
    assert [i for i, _ in got] == list(range(N))


# ----------------------------------------------------------------------------- metadata


def test_metadata_round_trip(tmp_path):
    meta = DiveMetadata(
        video="v.avi", camera=CameraIntrinsics(640, 480, 554.0, 320.1, 240.2), fps=20.0,
        n_frames=99, camera_mounting=SensorMounting((0.3, 0.01, 0.02), (0.0, 0.1, 0.0)),
        sonar_mounting=SensorMounting((0.1, 0.0, -0.2)),
        fish=FishPrior(length_m=0.35), sonar={"capture": "sonar.ftsonar", "range_m": 5.0},
        truth="truth.csv", sonar_truth="sonar_truth.csv",
        synthetic={"scenario": "murky", "seed": 3, "seconds": 2.0},
    )
    path = meta.save(tmp_path)
    assert path.name == "metadata.json"
    raw = json.loads(path.read_text())
    assert raw["format"] == "fishtrack-dive" and raw["version"] == 1
    assert raw["camera"] == {"focal_px": 554.0, "cx": 320.1, "cy": 240.2}
    assert raw["mounting"]["camera"]["translation_m"] == [0.3, 0.01, 0.02]
    assert DiveMetadata.load(path) == meta
    assert DiveMetadata.load(tmp_path) == meta


def test_missing_metadata_names_the_file(tmp_path):
    with pytest.raises(DiveError, match="metadata.json"):
        open_dive(tmp_path)
    with pytest.raises(DiveError, match="not found"):
        open_dive(tmp_path / "no_such_dive")


def test_invalid_json_names_file_and_line(tmp_path):
    (tmp_path / "metadata.json").write_text('{\n  "video": "v.mkv",\n  "fps": ,\n}\n')
    with pytest.raises(DiveError, match=r"metadata\.json: line 3"):
        open_dive(tmp_path)


_GOOD = {"video": "video.mkv", "width": W, "height": H, "fps": FPS,
         "camera": {"focal_px": 60.0}}


@pytest.mark.parametrize("key", ["video", "width", "height", "fps", "camera", "camera.focal_px"])
def test_missing_key_names_file_and_key(tmp_path, key):
    obj = json.loads(json.dumps(_GOOD))
    if "." in key:
        outer, inner = key.split(".")
        del obj[outer][inner]
    else:
        del obj[key]
    (tmp_path / "metadata.json").write_text(json.dumps(obj))
    with pytest.raises(DiveError) as info:
        DiveMetadata.load(tmp_path)
    assert "metadata.json" in str(info.value) and f"'{key}'" in str(info.value)


@pytest.mark.parametrize("key,value", [
    ("fps", "fast"), ("fps", -3), ("width", 12.5), ("format", "avi"), ("version", 7),
    ("camera", {"focal_px": float("nan")}), ("mounting", {"camera": {"translation_m": [1, 2]}}),
    ("fish", {"length_cm": 30}), ("truth", 5),
])
def test_malformed_value_names_key(tmp_path, key, value):
    obj = dict(_GOOD, **{key: value})
    (tmp_path / "metadata.json").write_text(json.dumps(obj))
    with pytest.raises(DiveError) as info:
        DiveMetadata.load(tmp_path)
    assert "metadata.json" in str(info.value) and key in str(info.value)


def test_video_missing_or_wrong_size(tmp_path, known_video):
    (tmp_path / "metadata.json").write_text(json.dumps(_GOOD))
    with pytest.raises(DiveError, match="'video'"):
        open_dive(tmp_path)
    shutil.copy(known_video[0], tmp_path / "video.mkv")
    (tmp_path / "metadata.json").write_text(json.dumps(dict(_GOOD, width=W + 2)))
    with pytest.raises(DiveError, match="width"):
        open_dive(tmp_path)


def test_garbage_video_in_dive(tmp_path):
    (tmp_path / "video.mkv").write_bytes(b"not a video at all" * 100)
    (tmp_path / "metadata.json").write_text(json.dumps(_GOOD))
    with pytest.raises(VideoError, match="video.mkv"):
        open_dive(tmp_path)


# ----------------------------------------------------------------------------- dives


def test_hand_written_metadata_for_plain_video(tmp_path, known_video):
    video, frames = known_video
    shutil.copy(video, tmp_path / "my_clip.mkv")
    (tmp_path / "metadata.json").write_text(
        '{"video": "my_clip.mkv", "width": 64, "height": 48, "fps": 25,\n'
        ' "camera": {"focal_px": 58.0}}\n')
    dive = open_dive(tmp_path)
    meta = dive.metadata
    assert meta.camera.cx == (W - 1) / 2 and meta.camera.cy == (H - 1) / 2
    assert meta.fish == FishPrior() and meta.n_frames is None
    assert dive.n_frames == N
    assert dive.truth is None and dive.sonar_truth is None and dive.sonar_capture_path is None
    got = np.concatenate([b.frames for b in dive.frames(batch_size=8)])
    np.testing.assert_array_equal(got, frames)
    assert dive.problems == []


def test_create_dive_from_video(tmp_path, known_video):
    video, frames = known_video
    out = create_dive_from_video(video, tmp_path / "elsewhere" / "dive", hfov_deg=50.0)
    dive = open_dive(out)
    assert dive.metadata.camera.focal_px == pytest.approx(32.0 / math.tan(math.radians(25.0)))
    assert dive.metadata.fps == pytest.approx(FPS)
    assert dive.video_path.resolve() == video.resolve()
    assert not Path(dive.metadata.video).is_absolute()
    times, got = next(iter(dive.frames(batch_size=N)))
    np.testing.assert_array_equal(got, frames)


def test_frames_batching_exact(known_dive, known_video):
    _, frames = known_video
    dive = open_dive(known_dive)
    batches = list(dive.frames(batch_size=6))
    assert [len(b) for b in batches] == [6, 6, 6, 2]
    b0 = batches[0]
    assert isinstance(b0, FrameBatch)
    times, imgs = b0                      # unpacks as (times, frames)
    assert imgs.dtype == np.uint8 and imgs.shape == (6, H, W, 3)
    assert times.dtype == np.float64 and b0.index.dtype == np.int64 and b0.ok.dtype == bool
    index = np.concatenate([b.index for b in batches])
    np.testing.assert_array_equal(index, np.arange(N))
    np.testing.assert_allclose(np.concatenate([b.times for b in batches]), np.arange(N) / FPS)
    np.testing.assert_array_equal(np.concatenate([b.frames for b in batches]), frames)
    assert all(b.ok.all() for b in batches)
    with pytest.raises(ValueError):
        next(dive.frames(batch_size=0))


def test_batches_in_their_own_mapping_hold_the_decoded_frames(known_dive, known_video,
                                                               monkeypatch):
    """A batch of at least ``MAPPED_BATCH_BYTES`` is stacked into an anonymous mmap of its own
    (off malloc's arenas, docs/batch.md round 18): the same frames as the written ones, a
    writable C-contiguous uint8 array; a smaller batch is a plain ``np.stack``."""
    import mmap

    import fishtrack.dive as dive_mod

    _, frames = known_video
    dive = open_dive(known_dive)
    monkeypatch.setattr(dive_mod, "MAPPED_BATCH_BYTES", 6 * H * W * 3)  # 6-frame batches
    batches = list(dive.frames(batch_size=6))
    assert [len(b) for b in batches] == [6, 6, 6, 2]

    def mapped(a):
        while a is not None and not isinstance(a, mmap.mmap):
            a = getattr(a, "base", None) if isinstance(a, np.ndarray) else getattr(a, "obj", None)
        return a is not None

    assert [mapped(b.frames) for b in batches] == [True, True, True, False]
    for b in batches:
        assert b.frames.dtype == np.uint8 and b.frames.flags.c_contiguous
        assert b.frames.flags.writeable
    np.testing.assert_array_equal(np.concatenate([b.frames for b in batches]), frames)
    monkeypatch.setattr(dive_mod, "MAPPED_BATCH_BYTES", 1 << 62)  # never mapped: same frames
    plain = list(dive.frames(batch_size=6))
    assert not any(mapped(b.frames) for b in plain)
    for a, b in zip(batches, plain):
        np.testing.assert_array_equal(a.frames, b.frames)


def test_frames_start_stop(known_dive, known_video):
    _, frames = known_video
    dive = open_dive(known_dive)
    batches = list(dive.frames(batch_size=3, start=5, stop=13))
    index = np.concatenate([b.index for b in batches])
    np.testing.assert_array_equal(index, np.arange(5, 13))
    np.testing.assert_array_equal(np.concatenate([b.frames for b in batches]), frames[5:13])


def test_frames_stream_lazily(tmp_path):
    # 120 frames of 160×120 RGB = 6.9 MB; reading in batches of 4 must never hold more
    # than a small part of it.
    n, w, h = 120, 160, 120
    rng = np.random.default_rng(5)
    base = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    with VideoWriter(tmp_path / "video.mkv", 30.0, (w, h)) as writer:
        for i in range(n):
            writer.write(np.roll(base, i, axis=1))
    DiveMetadata(video="video.mkv", camera=CameraIntrinsics.default(w, h), fps=30.0).save(
        tmp_path)
    dive = open_dive(tmp_path)
    gen = dive.frames(batch_size=4)
    assert inspect.isgenerator(gen)
    tracemalloc.start()
    try:
        count = 0
        for batch in gen:
            count += len(batch)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == n
    total = n * w * h * 3
    assert peak < total / 8, f"peak {peak} bytes while streaming a {total}-byte video"


def test_n_frames_mismatch_is_a_problem(tmp_path, known_video):
    shutil.copy(known_video[0], tmp_path / "video.mkv")
    (tmp_path / "metadata.json").write_text(json.dumps(dict(_GOOD, n_frames=N + 5)))
    dive = open_dive(tmp_path)
    assert dive.n_frames == N + 5
    assert any("n_frames" in p for p in dive.problems)


def test_truth_csv_reader(tmp_path):
    p = tmp_path / "truth.csv"
    p.write_text("frame,time_s,visible,x_px\n0,0.0,1,10.5\n1,0.1,0,\n")
    t = read_truth_csv(p)
    assert t["frame"].dtype == np.int64 and t["visible"].dtype == bool
    np.testing.assert_array_equal(t["visible"], [True, False])
    assert t["x_px"][0] == 10.5 and math.isnan(t["x_px"][1])
    p.write_text("frame,time_s\n0,0.0\n1,abc\n")
    with pytest.raises(DiveError, match="line 3"):
        read_truth_csv(p)
    p.write_text("frame,time_s\n0\n")
    with pytest.raises(DiveError, match="line 2"):
        read_truth_csv(p)


@pytest.mark.parametrize("name,fourcc", [("clip.mp4", "mp4v"), ("clip.avi", "MJPG")])
def test_lossy_containers_index_and_seek(tmp_path, name, fourcc):
    # Smooth, distinct frames stay identifiable through a lossy codec: each delivered frame
    # must be closest to the original of its own index, also after seeking.
    h, w, n = 48, 64, 30
    yy, xx = np.mgrid[0:h, 0:w]
    frames = np.stack([np.stack([np.sin(xx / 6 + i * 0.7) * 100 + 128,
                                 np.cos(yy / 5 + i * 0.3) * 100 + 128,
                                 np.full((h, w), i * 8.0)], -1).astype(np.uint8)
                       for i in range(n)])
    path = tmp_path / name
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, (w, h))
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    reader = VideoReader(path)
    for start in (0, 10, 17):
        got = list(reader.frames(start=start, stop=start + 5))
        assert [i for i, _ in got] == list(range(start, start + 5))
        for i, f in got:
            err = np.abs(frames.astype(int) - f.astype(int)).mean(axis=(1, 2, 3))
            assert int(np.argmin(err)) == i
    assert reader.problems == []


def test_dive_marks_undecodable_frames_not_ok(tmp_path, known_video):
    src, frames = known_video
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 3000] = bytes(3000)
    (tmp_path / "video.mkv").write_bytes(bytes(data))
    (tmp_path / "metadata.json").write_text(json.dumps(_GOOD))
    dive = open_dive(tmp_path)
    for _ in range(2):  # a second pass reports the same damage once
        batches = list(dive.frames(batch_size=7))
    index = np.concatenate([b.index for b in batches])
    ok = np.concatenate([b.ok for b in batches])
    got = np.concatenate([b.frames for b in batches])
    np.testing.assert_array_equal(index, np.arange(N))
    assert 0 < (~ok).sum() < N
    assert not got[~ok].any()                      # undecodable frames come as zeros
    np.testing.assert_array_equal(got[:5], frames[:5])
    np.testing.assert_array_equal(got[-3:], frames[-3:])
    assert len(dive.problems) == len(set(dive.problems)) >= 1


_JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 10**6) | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=8,
)
_KEYS = ["format", "version", "video", "width", "height", "fps", "n_frames", "camera",
         "mounting", "fish", "sonar", "truth", "sonar_truth", "synthetic"]


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(_KEYS + ["camera.focal_px", "camera.cx", "mounting.camera",
                                     "fish.length_m", "sonar.capture"]),
       value=_JSON_VALUES)
def test_fuzzed_metadata_gives_dive_error_or_valid_metadata(key, value):
    # Any value anywhere: either valid metadata or a DiveError naming the file — never a
    # TypeError, KeyError or AttributeError from deep inside.
    obj = json.loads(json.dumps(_GOOD))
    if "." in key:
        outer, inner = key.split(".")
        if not isinstance(obj.get(outer), dict):
            obj[outer] = {}
        obj[outer][inner] = value
    else:
        obj[key] = value
    try:
        meta = DiveMetadata.from_dict(obj, "fuzz/metadata.json")
    except DiveError as exc:
        assert "fuzz/metadata.json" in str(exc)
    else:
        assert meta.fps > 0 and meta.camera.focal_px > 0
        DiveMetadata.from_dict(json.loads(json.dumps(meta.to_dict())), "again.json")


# --------------------------------------------------------------------------- sonar clock
def _posix_capture(path: Path, t0: float) -> Path:
    from fishtrack.sonar import CaptureWriter, codec
    from fishtrack.sonar.capture import RX

    with CaptureWriter(path) as w:
        for k in range(3):
            w.write(t0 + 0.1 * k, RX, codec.encode_packet(codec.encode_head_data(bins=np.zeros(20), bearing=3200 + 16 * k)))
    return path


def test_create_dive_sets_the_sonar_clock_offset(tmp_path, known_video):
    video, _ = known_video
    cap = _posix_capture(tmp_path / "rec.ftsonar", 1_797_768_000.25)
    # nothing given: a clock-stamped capture's first ping (the video assumed to start with it)
    dive = open_dive(create_dive_from_video(video, tmp_path / "a", sonar_capture=cap))
    assert dive.metadata.sonar_time_offset_s == 1_797_768_000.25
    assert "assumed" in dive.metadata.sonar["time_offset_source"]
    assert json.loads((tmp_path / "a" / "metadata.json").read_text())["sonar"]["time_offset_s"] == 1_797_768_000.25
    # the video's start given on the POSIX clock, or the offset itself
    dive = open_dive(create_dive_from_video(video, tmp_path / "b", sonar_capture=cap, video_start_unix=1_797_767_990.0))
    assert dive.metadata.sonar_time_offset_s == 1_797_767_990.0
    dive = open_dive(create_dive_from_video(video, tmp_path / "c", sonar_capture=cap, sonar_time_offset_s=12.5))
    assert dive.metadata.sonar_time_offset_s == 12.5
    # a capture stamped from 0 (like the synthetic dives'): offset 0
    cap0 = _posix_capture(tmp_path / "rec0.ftsonar", 0.0)
    assert open_dive(create_dive_from_video(video, tmp_path / "d", sonar_capture=cap0)).metadata.sonar_time_offset_s == 0.0
    # no key: 0
    assert open_dive(create_dive_from_video(video, tmp_path / "e")).metadata.sonar_time_offset_s == 0.0


@pytest.mark.parametrize("bad", ["soon", None, float("nan"), True])
def test_sonar_time_offset_validated(known_dive, bad):
    meta = json.loads((known_dive / "metadata.json").read_text())
    meta["sonar"] = {"capture": None, "time_offset_s": bad}
    (known_dive / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(DiveError, match=r"metadata\.json: key 'sonar\.time_offset_s' must be a finite number"):
        open_dive(known_dive)


def test_dive_with_a_v4log_capture(known_dive):
    real = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "seanet" / "micron_v4log_first12.V4LOG"
    if not real.exists():
        pytest.skip(f"field data not present: {real}")
    meta = json.loads((known_dive / "metadata.json").read_text())
    meta["sonar"] = {"capture": str(real)}
    (known_dive / "metadata.json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="truncated"):
        pings = open_dive(known_dive).sonar_pings()
    assert len(pings) == 12
