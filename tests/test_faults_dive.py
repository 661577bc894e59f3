"""Bad dive input (issue 14, "Faults found by a bad-input probe"): each is found when the dive
is opened or read, with the file, key and frames named; nothing is silently altered.

Videos are written with OpenCV here; checksum files are laid out with zlib in the test; the
corrupted video's damage is measured by decoding it with plain ``cv2.VideoCapture``.
"""

from __future__ import annotations

import json
import warnings
import math
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from fishtrack.dive import DiveError, create_dive_from_video, open_dive
from fishtrack.video import VideoWriter

W, H, N, FPS = 64, 48, 30, 30.0


def _frames(n: int = N) -> np.ndarray:
    rng = np.random.default_rng(7)
    return (rng.integers(0, 8, size=(n, H, W, 3), dtype=np.uint8) * 32).astype(np.uint8)


def _crc_lines(frames: np.ndarray) -> str:
    return "".join(f"{zlib.crc32(np.ascontiguousarray(f).tobytes()) & 0xFFFFFFFF:08x}\n"
                   for f in frames)


@pytest.fixture(scope="module")
def video_file(tmp_path_factory) -> tuple[Path, np.ndarray]:
    frames = _frames()
    path = tmp_path_factory.mktemp("v") / "video.mkv"
    with VideoWriter(path, FPS, (W, H)) as w:
        for f in frames:
            w.write(f)
    assert w.lossless
    return path, frames


def _dive(folder: Path, video: Path, **changes) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "video.mkv").write_bytes(video.read_bytes())
    obj = {"format": "fishtrack-dive", "version": 1, "video": "video.mkv", "width": W,
           "height": H, "fps": FPS, "n_frames": N,
           "camera": {"focal_px": 55.4, "cx": 31.5, "cy": 23.5}}
    for key, value in changes.items():
        if "." in key:
            outer, inner = key.split(".")
            obj.setdefault(outer, {})[inner] = value
        else:
            obj[key] = value
    (folder / "metadata.json").write_text(json.dumps(obj))
    return folder


def _read_all(dive):
    batches = list(dive.frames(8))
    return (np.concatenate([b.index for b in batches]), np.concatenate([b.ok for b in batches]),
            np.concatenate([b.frames for b in batches]))


# ------------------------------------------------------------------ metadata, before frame 0

@pytest.mark.parametrize("key, value, expect", [
    ("sonar.time_offset_s", "abc", "'sonar.time_offset_s' must be a finite number, got 'abc'"),
    ("fps", 1e-300, "'fps' is 1e-300 Hz, outside"),
    ("fps", 1e300, "'fps' is 1e+300 Hz, outside"),
    ("fps", 0, "'fps' must be positive"),
    ("fps", -30.0, "'fps' must be positive"),
    ("fps", "nan", "'fps' must be a finite number"),
    ("camera.cx", 1e9, "'camera.cx' is 1000000000.0, more than 1 image size"),
    ("camera.cy", -500.0, "'camera.cy' is -500.0"),
    ("camera.focal_px", 0.0, "'camera.focal_px' must be positive"),
    ("camera.focal_px", -5.0, "'camera.focal_px' must be positive"),
    ("camera.focal_px", 1e12, "'camera.focal_px' is 1000000000000.0, more than"),
    ("truth", "truth.csv", "key 'truth': file"),
    ("sonar_truth", "st.csv", "key 'sonar_truth': file"),
    ("sonar.capture", "sonar.ftsonar", "key 'sonar.capture': file"),
    ("video_crc32", "crc.txt", "key 'video_crc32': file"),
    ("synthetic.masks", "truth_masks.npz", "key 'synthetic.masks': file"),
    ("synthetic.masks", 3, "key 'synthetic.masks' must be a file name or null, got 3"),
])
def test_bad_metadata_refused_on_opening(tmp_path, video_file, key, value, expect):
    if value == "nan":
        value = math.nan  # json.dumps writes NaN, which Python's json reads back
    folder = _dive(tmp_path / "d", video_file[0], **{key: value})
    with pytest.raises(DiveError) as err:
        open_dive(folder)
    msg = str(err.value)
    assert str(folder / "metadata.json") in msg
    assert expect in msg, msg


def test_truth_shorter_than_video_is_an_error_naming_frames(tmp_path, video_file):
    folder = _dive(tmp_path / "d", video_file[0], truth="truth.csv")
    rows = "".join(f"{i},{i / FPS},1,10,10\n" for i in range(25))
    (folder / "truth.csv").write_text("frame,time_s,visible,x_px,y_px\n" + rows)
    with pytest.raises(DiveError) as err:
        open_dive(folder)
    msg = str(err.value)
    assert "truth.csv has 25 rows but the video has 30 frames: 5 frames (25-29) lack truth" in msg
    (folder / "truth.csv").write_text("frame,time_s,visible,x_px,y_px\n" + rows +
                                      "".join(f"{i},{i / FPS},1,10,10\n" for i in range(25, 30)))
    assert len(open_dive(folder).truth) == N


def test_sonar_offset_keyword_replaces_the_metadata(tmp_path, video_file):
    folder = _dive(tmp_path / "d", video_file[0], **{"sonar.time_offset_s": 5.0})
    assert open_dive(folder).metadata.sonar_time_offset_s == 5.0
    dive = open_dive(folder, sonar_offset_s=1.8e9)
    assert dive.metadata.sonar_time_offset_s == 1.8e9
    assert "sonar_offset_s" in dive.metadata.sonar["time_offset_source"]
    with pytest.raises(DiveError, match="sonar_offset_s"):
        open_dive(folder, sonar_offset_s=math.inf)


# ------------------------------------------------------------------ not a recording

def test_missing_path_and_non_recordings(tmp_path, video_file):
    with pytest.raises(DiveError, match=r"nope: not found \(no such file or folder\)"):
        open_dive(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DiveError, match="empty: not a recording: the folder has no metadata.json"):
        open_dive(tmp_path / "empty")
    with pytest.raises(DiveError, match="video.mkv: is a file, not a dive folder"):
        open_dive(video_file[0])


# ------------------------------------------------------------------ video integrity

def test_flipped_bytes_never_alter_frames_silently(tmp_path):
    from fishtrack.synth import make_dive

    folder = make_dive(tmp_path / "d", seconds=2.0, size=(64, 48), sonar=False)
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["video_crc32"] == "video_crc32.txt"
    video = folder / meta["video"]
    clean = _decode(video)
    assert len(clean) == 60
    data = bytearray(video.read_bytes())
    rng = np.random.default_rng(3)
    for pos in rng.integers(len(data) // 5, 4 * len(data) // 5, size=20):
        data[pos] ^= 0xA5
    video.write_bytes(bytes(data))
    damaged = _decode(video)
    # Reference: which frames plain OpenCV decodes differently (or not at all).
    altered = {i for i in range(60) if i >= len(damaged) or damaged[i] is None
               or not np.array_equal(damaged[i], clean[i])}
    assert altered, "the flips should damage some frames"
    dive = open_dive(folder)
    index, ok, frames = _read_all(dive)
    bad = set(range(60)) - set(index[ok].tolist())
    assert altered <= bad, (sorted(altered), sorted(bad), dive.problems)
    for i in index[ok]:
        np.testing.assert_array_equal(frames[list(index).index(i)], clean[i][..., ::-1])
    assert any("video.mkv: frames" in p and "CRC-32 mismatch" in p for p in dive.problems), \
        dive.problems


def test_intra_only_damage_stays_in_its_frame(tmp_path, video_file):
    """One flipped byte in the dive video's data damages one frame (HuffYUV is intra-only;
    FFV1 at its default GOP of 12 let it spread)."""
    src, frames = video_file
    data = bytearray(src.read_bytes())
    sizes = []
    for pos in (len(data) // 3, len(data) // 2, 2 * len(data) // 3):
        trial = bytearray(data)
        trial[pos] ^= 0xFF
        (tmp_path / "x.mkv").write_bytes(bytes(trial))
        got = _decode(tmp_path / "x.mkv")
        sizes.append(sum(1 for i in range(N) if i >= len(got) or got[i] is None
                         or not np.array_equal(got[i][..., ::-1], frames[i])))
    assert max(sizes) <= 1, sizes


def test_crc_file_laid_out_by_hand_is_checked(tmp_path, video_file):
    src, frames = video_file
    folder = _dive(tmp_path / "d", src, video_crc32="crc.txt")
    lines = _crc_lines(frames).splitlines(keepends=True)
    for i in (4, 5, 6, 17):  # pretend these frames were written differently
        lines[i] = f"{(int(lines[i], 16) ^ 1):08x}\n"
    (folder / "crc.txt").write_text("".join(lines))
    dive = open_dive(folder)
    index, ok, _ = _read_all(dive)
    np.testing.assert_array_equal(index[~ok], [4, 5, 6, 17])
    assert any("video.mkv: frames 4-6, 17 (4 frames): decoded to other pixels" in p
               for p in dive.problems), dive.problems
    (folder / "crc.txt").write_text("".join(lines[:-1]))
    with pytest.raises(DiveError, match="crc.txt has 29 checksums for 30 frames"):
        open_dive(folder)


def test_still_image_as_300_frame_video_reports_the_missing_frames(tmp_path):
    folder = tmp_path / "d"
    folder.mkdir()
    cv2.imwrite(str(folder / "still.png"), _frames(1)[0])
    (folder / "metadata.json").write_text(json.dumps(
        {"video": "still.png", "width": W, "height": H, "fps": 30.0, "n_frames": 300,
         "camera": {"focal_px": 55.4}}))
    dive = open_dive(folder)
    index, ok, _ = _read_all(dive)
    assert list(index) == [0] and ok.all()
    assert any("still.png: frames 1-299: 299 of 300 declared frames missing" in p
               for p in dive.problems), dive.problems


def test_truncated_video_reports_frames_lost_and_where(tmp_path, video_file):
    src, frames = video_file
    folder = _dive(tmp_path / "d", src)
    data = (folder / "video.mkv").read_bytes()
    (folder / "video.mkv").write_bytes(data[: len(data) * 6 // 10])
    dive = open_dive(folder)
    index, ok, got = _read_all(dive)
    k = len(index)
    assert 0 < k < N
    np.testing.assert_array_equal(got[ok], frames[index[ok]])
    assert any(f"frames {k}-{N - 1} ({N - k} of {N} declared frames)" in p
               for p in dive.problems), dive.problems


def _decode(path: Path) -> list[np.ndarray | None]:
    cap = cv2.VideoCapture(str(path))
    out: list[np.ndarray | None] = []
    fails = 0
    while fails < 4:
        ok, f = cap.read()
        if not ok:
            fails += 1
            continue
        fails = 0
        out.append(f)
    cap.release()
    return out


# ------------------------------------------------------------------ clocks

class _Ping:
    def __init__(self, t):
        self.time_s = t


def test_sonar_clock_mismatch_is_reported(tmp_path, video_file):
    folder = _dive(tmp_path / "d", video_file[0], **{"sonar.capture": "s.ftsonar"})
    (folder / "s.ftsonar").write_bytes(b"not read: pings passed in")
    dive = open_dive(folder, check_sonar_clock=False)
    stamps = [1.8e9 + 0.25 * i for i in range(8)]  # wall-clock stamps, offset 0 in metadata
    lines = dive.check_sonar_clock([_Ping(t) for t in stamps])
    assert len(lines) == 1 and lines[0] in dive.problems
    assert "s.ftsonar: the sonar pings do not overlap the video: the pings span video time " \
        "1800000000.0 to 1800000001.8 s, the video 0-1.0 s" in lines[0], lines[0]
    assert "sonar_offset_s=1800000000.000" in lines[0]
    fixed = open_dive(folder, sonar_offset_s=1.8e9, check_sonar_clock=False)
    assert fixed.check_sonar_clock([_Ping(t) for t in stamps]) == []
    later = open_dive(folder, sonar_offset_s=1.8e9 - 10.0, check_sonar_clock=False)
    assert later.check_sonar_clock([_Ping(t) for t in stamps]) != []
    # A capture much longer than the video, covering it, is not a mismatch.
    long_capture = [1.8e9 - 600.0 + 0.25 * i for i in range(4800)]
    assert fixed.check_sonar_clock([_Ping(t) for t in long_capture]) == []


def test_unreadable_capture_is_a_problem_line_on_opening(tmp_path, video_file):
    folder = _dive(tmp_path / "d", video_file[0], **{"sonar.capture": "s.bin"})
    (folder / "s.bin").write_bytes(b"garbage")
    dive = open_dive(folder)
    assert any("s.bin: sonar clock not checked" in p for p in dive.problems), dive.problems


def test_create_dive_from_video_refuses_an_implausible_rate(tmp_path, video_file):
    with pytest.raises(DiveError, match=r"video.mkv: .*'fps' is 5000.0 Hz, outside .*pass fps="):
        create_dive_from_video(video_file[0], tmp_path / "d", fps=5000.0)
    assert not (tmp_path / "d" / "metadata.json").exists()


def test_real_capture_with_wrong_clock_is_reported(tmp_path):
    from conftest import SHARED, require_shared

    video = require_shared(SHARED / "data" / "footage" / "aquarium" / "aquarium_640x360.mp4")
    capture = require_shared(SHARED / "data" / "seanet" / "micron_v4log_first12.V4LOG")
    # Offset 0 claims the capture is stamped in video time; SeaNet stamps clock time.
    folder = create_dive_from_video(video, tmp_path / "d", sonar_capture=capture,
                                    sonar_time_offset_s=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the first-12 log's damage warnings: not tested here
        dive = open_dive(folder)
        clock = [p for p in dive.problems if "clocks disagree" in p]
        assert len(clock) == 1 and "micron_v4log_first12.V4LOG" in clock[0], dive.problems
        suggested = float(clock[0].rsplit("sonar_offset_s=", 1)[1])
        assert suggested > 1e8  # a clock reading, as SeaNet stamps
        fixed = open_dive(folder, sonar_offset_s=suggested)
    assert not [p for p in fixed.problems if "clocks disagree" in p], fixed.problems
