"""``fishtrack track VIDEO --box ... --out DIR`` on videos and image folders the tests write.

The scene: a smooth random background with a 40x30 patch of fine random texture (the
"fish") moving 3 px right and 1 px down per frame, so its true box in every frame is known
exactly. Videos are written with ``cv2.VideoWriter`` (FFV1, lossless, for the tracked runs;
MJPG AVI where bytes are damaged), image folders with ``cv2.imwrite``. Ranges are checked
against D = d·L/l computed here in float64; checksums against ``hashlib``; videos by reading
them back with ``cv2.VideoCapture``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from fishtrack.cli import main
from fishtrack.core.config.fusion import FusionConfig
from fishtrack.core.config.track_output import TrackOutputConfig, VideoCodec
from fishtrack.video_tracking import CSV_COLUMNS, open_annotated_video, track_video

W, H, N, FPS = 160, 120, 12, 10.0
BOX0 = (30, 40, 40, 30)
FOCAL, FISH_L = 200.0, 0.25


def _true_box(i: int) -> tuple[int, int, int, int]:
    return (BOX0[0] + 3 * i, BOX0[1] + i, BOX0[2], BOX0[3])


def _frames(n: int = N) -> list[np.ndarray]:
    """RGB frames of the scene."""
    rng = np.random.default_rng(1)
    bg = cv2.GaussianBlur((rng.random((H, W, 3)) * 255).astype(np.uint8), (0, 0), 3)
    bg = cv2.normalize(bg, None, 0, 255, cv2.NORM_MINMAX)
    tex = (rng.random((BOX0[3], BOX0[2], 3)) * 255).astype(np.uint8)
    out = []
    for i in range(n):
        f = bg.copy()
        x, y, w, h = _true_box(i)
        f[y:y + h, x:x + w] = tex
        out.append(f)
    return out


def _write_video(path: Path, fourcc: str, n: int = N) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (W, H))
    assert writer.isOpened(), f"this OpenCV cannot write {fourcc}"
    for f in _frames(n):
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def _read_csv(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], [dict(zip(rows[0], r)) for r in rows[1:]]


def _num(cell: str) -> float:
    return float(cell) if cell else math.nan


def _count_frames(path: Path) -> tuple[int, tuple[int, int] | None]:
    cap = cv2.VideoCapture(str(path))
    n, shape = 0, None
    while True:
        ok, f = cap.read()
        if not ok:
            break
        n, shape = n + 1, f.shape[:2]
    cap.release()
    return n, shape


def _track(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = main(["track", *map(str, argv)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


# --------------------------------------------------------------------------- a video


@pytest.fixture(scope="module")
def video_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("video")
    video = _write_video(tmp / "fish.mkv", "FFV1")
    out = tmp / "out"
    rc = main(["track", str(video), "--box", *map(str, BOX0), "--out", str(out), "--quiet",
               "--focal-px", str(FOCAL), "--fish-length-m", str(FISH_L)])
    return rc, video, out


def test_video_csv_columns_rows_and_boxes(video_run):
    rc, _, out = video_run
    assert rc == 0
    header, rows = _read_csv(out / "track.csv")
    assert tuple(header) == CSV_COLUMNS
    assert [int(r["frame"]) for r in rows] == list(range(N))
    np.testing.assert_allclose([float(r["time_s"]) for r in rows], np.arange(N) / FPS)
    assert all(r["decoded"] == "1" for r in rows)
    assert all(r["state"] in ("tracking", "lost", "reacquired") for r in rows)
    assert all(0.0 <= float(r["confidence"]) <= 1.0 for r in rows)
    assert [_num(rows[0][k]) for k in "xywh"] == list(BOX0)
    for r in rows:  # a lost frame has no box, never a stale one
        assert (r["ok"] == "1") == (r["x"] != "") == (r["range_m"] != "")
    # the frames reach the tracker in order and intact: on this clean lossless scene the box
    # centre lies inside the true box in most frames
    inside = 0
    for r in rows:
        if r["ok"] == "1":
            cx, cy = _num(r["x"]) + _num(r["w"]) / 2, _num(r["y"]) + _num(r["h"]) / 2
            x, y, w, h = _true_box(int(r["frame"]))
            inside += x <= cx <= x + w and y <= cy <= y + h
    assert inside >= 0.8 * N


def test_video_range_is_focal_times_length_over_box_length(video_run):
    _, _, out = video_run
    _, rows = _read_csv(out / "track.csv")
    w0, h0 = BOX0[2], BOX0[3]
    for r in rows:
        if r["ok"] == "1":
            length_px = max(w0, h0) * _num(r["w"]) / w0  # side-on fish: its longer side
            assert _num(r["range_m"]) == pytest.approx(FOCAL * FISH_L / length_px, rel=1e-5)
    # frame 0 (the box as drawn, no scale uncertainty yet): sd² = D² ((σ_L/L)² + (σ_l/l)²),
    # σ_L/L the §5.4 spread (0.5 cm² on 9 cm), σ_l the box's pixel sd of the SIFT path
    d = FOCAL * FISH_L / max(w0, h0)
    rel_prior = math.sqrt(0.5e-4) / 0.09
    sd_px = FusionConfig.sift_tracking().tail_length_sd_px
    assert _num(rows[0]["range_sd_m"]) == pytest.approx(
        d * math.sqrt(rel_prior ** 2 + (sd_px / max(w0, h0)) ** 2), rel=1e-5)


def test_video_summary_json(video_run):
    _, video, out = video_run
    s = json.loads((out / "summary.json").read_text())
    assert s["input"]["sha256"] == hashlib.sha256(video.read_bytes()).hexdigest()
    assert s["input"]["size_bytes"] == video.stat().st_size
    assert (s["input"]["width"], s["input"]["height"], s["input"]["kind"]) == (W, H, "video")
    st = s["settings"]
    assert st["camera"]["focal_px"] == FOCAL and st["camera"]["source"] == "--focal-px"
    assert st["camera"]["hfov_deg"] == pytest.approx(math.degrees(2 * math.atan(W / 2 / FOCAL)))
    assert st["fish"]["length_m"] == FISH_L and st["fish"]["source"] == "--fish-length-m"
    assert st["fish"]["length_sd_m"] == pytest.approx(FISH_L * math.sqrt(0.5e-4) / 0.09)
    assert (st["backend"], st["color"], st["box_xywh"]) == ("jax", "rgb", list(BOX0))
    assert st["fps"] == FPS and st["fps_source"] == "container"
    _, rows = _read_csv(out / "track.csv")
    f = s["frames"]
    assert f["processed"] == N and f["tracked"] == sum(r["ok"] == "1" for r in rows)
    lost = [int(r["frame"]) for r in rows if r["ok"] == "0"]
    assert f["first_lost"] == (lost[0] if lost else None)
    assert sum(b - a + 1 for a, b in f["lost_stretches"]) == len(lost) == f["lost"]
    assert f["not_decoded"] == 0 and s["problems"] == []
    assert (out / "summary.png").stat().st_size > 0
    assert cv2.imread(str(out / "summary.png")) is not None


def test_video_annotated_video_reads_back(video_run):
    _, _, out = video_run
    v = json.loads((out / "summary.json").read_text())["outputs"]["video"]
    path = out / v["path"]
    assert v["frames"] == N
    if v["codec"] == "png":
        assert len(list(path.glob("frame_*.png"))) == N
        return
    n, shape = _count_frames(path)
    assert n == N and shape == (2 * H, 2 * W)  # small frames are drawn at 2x
    assert v["browser_playable"] == (path.suffix in (".mp4", ".webm"))
    assert not list(out.glob(".probe_*"))  # probe files are cleaned up


def test_video_prints_the_settings_used(tmp_path, capsys):
    video = _write_video(tmp_path / "fish.mkv", "FFV1", n=3)
    rc, out, _ = _track([video, "--box", *BOX0, "--out", tmp_path / "o", "--quiet",
                         "--no-video"], capsys)
    assert rc == 0
    focal = (W / 2) / math.tan(math.radians(30.0))
    assert f"focal length {focal:.1f} px = 60.0 deg" in out and "default" in out
    assert "fish length prior: 0.300 m" in out
    assert "tracked" in out and "of 3 frames" in out
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["settings"]["camera"]["source"].startswith("default")
    assert s["outputs"]["video"] is None


# --------------------------------------------------------------------------- an image folder


def test_image_folder_sorted_naturally_with_range(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(_frames()):
        cv2.imwrite(str(folder / f"img{i}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    (folder / "notes.txt").write_text("not an image")
    rc, out, _ = _track([folder, "--box", *_true_box(2), "--start", 2, "--stop", 11,
                         "--out", tmp_path / "o", "--quiet", "--no-video", "--hfov-deg", 70],
                        capsys)
    assert rc == 0, out
    _, rows = _read_csv(tmp_path / "o" / "track.csv")
    assert [int(r["frame"]) for r in rows] == list(range(2, 11))
    assert all(r["time_s"] == "" for r in rows)  # an image folder has no frame rate
    # lexical order would put img10 right after img1 (a jump of 27 px); natural order tracks
    ok = [r for r in rows if r["ok"] == "1"]
    assert len(ok) >= 7
    for r in ok:
        assert abs(_num(r["x"]) - _true_box(int(r["frame"]))[0]) < 6
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["input"]["kind"] == "images" and s["input"]["frames_declared"] == N
    assert s["settings"]["camera"]["focal_px"] == pytest.approx((W / 2) / math.tan(math.radians(35)))
    assert s["settings"]["fps_source"].startswith("unknown")
    digest = hashlib.sha256()
    for i in range(N):
        digest.update(f"img{i}.png".encode() + b"\0" + (folder / f"img{i}.png").read_bytes())
    # the checksum covers the images in reading (natural) order, names and bytes
    names = sorted((p.name for p in folder.glob("*.png")),
                   key=lambda n: int(n[3:-4]))
    assert names == [f"img{i}.png" for i in range(N)]
    assert s["input"]["sha256"] == digest.hexdigest()


# --------------------------------------------------------------------------- the codec fallback


def test_fallback_codec_chain_and_png_frames(tmp_path):
    red = np.zeros((48, 64, 3), np.uint8)
    red[..., 0] = 255  # RGB red
    missing = VideoCodec("ZZZZ", ".mp4", True)  # no such codec: fails its probe
    video = open_annotated_video(tmp_path, 10.0, (64, 48),
                                 codecs=(missing, VideoCodec("MJPG", ".avi", False)))
    for i in range(3):
        video.write(red, i)
    video.close()
    assert (video.codec, video.browser_playable, video.tried) == ("MJPG", False, ["ZZZZ"])
    assert video.path == tmp_path / "annotated.avi"
    assert _count_frames(video.path) == (3, (48, 64))
    cap = cv2.VideoCapture(str(video.path))
    _, bgr = cap.read()
    assert bgr[..., 2].mean() > 200 and bgr[..., 0].mean() < 50  # still red after RGB→BGR
    frames = open_annotated_video(tmp_path, 10.0, (64, 48), codecs=(missing,), stem="b")
    frames.write(red, 7)
    frames.close()
    assert (frames.codec, frames.browser_playable) == ("png", False)
    png = cv2.imread(str(tmp_path / "b_frames" / "frame_000007.png"))
    assert png.shape == (48, 64, 3) and png[..., 2].min() == 255 and png[..., 0].max() == 0
    assert not list(tmp_path.glob(".probe_*"))


@pytest.fixture
def cli_executables(monkeypatch):
    """The library call (``track_video``) with the compiled-executable folder that ``main``
    gives ``fishtrack track`` in this test run (``fishtrack.cli._use_compile_cache``: inside
    the run's JAX cache folder): it loads the SIFT programs ``video_run`` compiled instead of
    compiling them a second time (one program, ≈ 12 CPU-s on the 2-core machine)."""
    jax_dir = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if jax_dir and os.environ.get("FISHTRACK_COMPILE_CACHE", "1") != "0":
        monkeypatch.setenv("FISHTRACK_EXECUTABLE_CACHE_DIR", os.path.join(jax_dir, "fishtrack-executables"))


def test_track_falls_back_to_png_frames(tmp_path, cli_executables):
    video = _write_video(tmp_path / "fish.mkv", "FFV1", n=3)
    cfg = TrackOutputConfig(codecs=(VideoCodec("ZZZZ", ".mp4", True),))
    s = track_video(video, tmp_path / "o", {"box": BOX0}, show_progress=False, config=cfg,
                    log=lambda *_: None)
    v = s["outputs"]["video"]
    assert (v["codec"], v["browser_playable"], v["codecs_failed"]) == ("png", False, ["ZZZZ"])
    pngs = sorted((tmp_path / "o" / v["path"]).glob("frame_*.png"))
    assert [p.name for p in pngs] == [f"frame_{i:06d}.png" for i in range(3)]


def test_failure_mid_run_keeps_the_track_so_far(tmp_path, monkeypatch, cli_executables):
    from fishtrack import video_tracking as track_cli

    video = _write_video(tmp_path / "fish.mkv", "FFV1", n=8)
    real_update, calls = track_cli._Tracker.update, []

    def failing_update(self, frame):
        calls.append(1)
        if len(calls) == 4:  # frame 4
            raise RuntimeError("simulated failure")
        return real_update(self, frame)

    monkeypatch.setattr(track_cli._Tracker, "update", failing_update)
    with pytest.raises(RuntimeError, match="simulated failure"):
        track_video(video, tmp_path / "o", {"box": BOX0}, show_progress=False,
                    log=lambda *_: None)
    _, rows = _read_csv(tmp_path / "o" / "track.csv")
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["frames"]["processed"] == 4
    assert s["problems"] == ["stopped after frame 3: RuntimeError: simulated failure"]


# --------------------------------------------------------------------------- damaged videos


def _riff_chunks(data: bytes, start: int = 0, end: int | None = None) -> list[tuple[bytes, int, int]]:
    """(fourcc, data offset, size) of every RIFF chunk, depth first (AVI layout)."""
    end = len(data) if end is None else end
    out, pos = [], start
    while pos + 8 <= end:
        cid, size = data[pos:pos + 4], struct.unpack_from("<I", data, pos + 4)[0]
        out.append((cid, pos + 8, size))
        if cid in (b"RIFF", b"LIST"):
            out += _riff_chunks(data, pos + 12, pos + 8 + size)
        pos += 8 + size + (size & 1)
    return out


def test_damaged_frame_is_reported_and_tracking_goes_on(tmp_path, capsys):
    path = _write_video(tmp_path / "damaged.avi", "MJPG")
    data = bytearray(path.read_bytes())
    video = [(off, size) for cid, off, size in _riff_chunks(bytes(data)) if cid in (b"00dc", b"00db")]
    assert len(video) == N
    off, size = video[5]
    data[off:off + size] = bytes(size)  # frame 5's JPEG bytes destroyed
    path.write_bytes(bytes(data))
    rc, out, err = _track([path, "--box", *BOX0, "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 0
    _, rows = _read_csv(tmp_path / "o" / "track.csv")
    assert [int(r["frame"]) for r in rows] == list(range(N))
    assert [int(r["frame"]) for r in rows if r["decoded"] == "0"] == [5]
    assert rows[5]["state"] == "not_decoded" and rows[5]["ok"] == "0"
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["frames"]["not_decoded"] == 1 and s["frames"]["not_decoded_stretches"] == [[5, 5]]
    assert len(s["problems"]) == 1 and "frame 5:" in s["problems"][0]
    assert "1 frame(s) not decoded" in out and "frame 5:" in err
    assert s["outputs"]["video"]["frames"] == N  # the lost frame is drawn as a gray card


def test_truncated_video_keeps_what_decodes(tmp_path, capsys):
    path = _write_video(tmp_path / "cut.avi", "MJPG")
    data = path.read_bytes()
    video = [(off, size) for cid, off, size in _riff_chunks(data) if cid in (b"00dc", b"00db")]
    path.write_bytes(data[:video[8][0] + 10])  # the file ends inside frame 8
    rc, _, err = _track([path, "--box", *BOX0, "--out", tmp_path / "o", "--quiet",
                         "--no-video"], capsys)
    assert rc == 0
    _, rows = _read_csv(tmp_path / "o" / "track.csv")
    assert [int(r["frame"]) for r in rows] == list(range(8))
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["frames"]["processed"] == 8 and s["input"]["frames_declared"] == N
    assert any("frame 8: video ends early" in p for p in s["problems"])
    assert "video ends early" in err


# --------------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    return _write_video(tmp_path_factory.mktemp("bad") / "fish.mkv", "FFV1")


@pytest.mark.parametrize("extra, message", [
    (["--box", "150", "40", "40", "30"], "--box 150 40 40 30: the box lies outside frame 0, "
                                         "which is 160x120 (its centre (170, 55)"),
    (["--box", "-30", "40", "20", "30"], "the box lies outside frame 0"),
    (["--box", "30", "110", "40", "30"], "the box lies outside frame 0"),
    (["--box", "30", "40", "0", "30"], "--box 30 40 0 30: width and height must be positive"),
    (["--box", *map(str, BOX0), "--start", "5", "--stop", "3"],
     "--stop 3 must be after --start 5"),
    (["--box", *map(str, BOX0), "--start", "4", "--stop", "4"], "--stop 4 must be after --start 4"),
    (["--box", *map(str, BOX0), "--start", "40"], "--start 40: "),
    (["--box", *map(str, BOX0), "--fish-length-m", "-1"], "--fish-length-m -1"),
    (["--box", *map(str, BOX0), "--hfov-deg", "190"], "--hfov-deg 190"),
])
def test_bad_options_are_refused_before_anything_is_written(small_video, tmp_path, capsys,
                                                            extra, message):
    rc, _, err = _track([small_video, "--out", tmp_path / "o", "--quiet", *extra], capsys)
    assert rc == 1
    assert message in err, err
    assert not (tmp_path / "o").exists()


def test_box_without_features_is_refused(tmp_path, capsys):
    path = tmp_path / "flat.mkv"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (W, H))
    for _ in range(3):
        writer.write(np.full((H, W, 3), 128, np.uint8))  # uniform gray: no keypoint anywhere
    writer.release()
    rc, _, err = _track([path, "--box", *BOX0, "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 1 and "keypoint" in err.lower() and "frame 0" in err, err
    assert not (tmp_path / "o" / "track.csv").exists()


def test_missing_path(tmp_path, capsys):
    rc, _, err = _track([tmp_path / "nope.mp4", "--box", *BOX0, "--out", tmp_path / "o"], capsys)
    assert rc == 1 and f"{tmp_path / 'nope.mp4'}: no such file or folder" in err


def test_not_a_video(tmp_path, capsys):
    fake = tmp_path / "fish.mp4"
    fake.write_text("this is not a video\n" * 50)
    rc, _, err = _track([fake, "--box", *BOX0, "--out", tmp_path / "o"], capsys)
    assert rc == 1 and str(fake) in err and "OpenCV cannot open this file as a video" in err


def test_folder_without_images(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc, _, err = _track([tmp_path / "empty", "--box", *BOX0, "--out", tmp_path / "o"], capsys)
    assert rc == 1 and "folder holds no images" in err


def test_help_names_every_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["track", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    for option in ("--box", "--start", "--stop", "--out", "--backend", "--focal-px", "--hfov-deg",
                   "--fish-length-m", "--fish-length-sd-m", "--fps", "--no-video", "--quiet"):
        assert option in out


def test_focal_and_hfov_are_exclusive(small_video, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["track", str(small_video), "--box", *map(str, BOX0), "--out", str(tmp_path),
              "--focal-px", "100", "--hfov-deg", "60"])
    assert "not allowed with argument" in capsys.readouterr().err


# --------------------------------------------------------------------------- fishtrack run


def test_run_on_a_missing_video_names_it(tmp_path, capsys):
    # a plain video is a recording for `run` now (issue 14; tests/test_batch_run.py runs one),
    # so no hint to `fishtrack track`; a path that does not exist is named
    missing = tmp_path / "absent.mp4"
    rc = main(["run", str(missing), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and f"{missing}: no such dive folder or file" in err


def test_run_gabor_refuses_init_box(tmp_path, capsys):
    rc = main(["run", str(tmp_path / "dive"), "--out", str(tmp_path / "o"),
               "--init-box", "1", "2", "3", "4"])
    err = capsys.readouterr().err
    assert rc == 1 and "--init-box is used by --method sift only" in err


# --------------------------------------------------------------------------- real footage


# shared/ lies beside the clone (tests/conftest.py's SHARED)
AQUARIUM = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "footage" / "aquarium"


@pytest.mark.slow
def test_real_aquarium_clip_short_stretch(tmp_path, capsys):
    clip = AQUARIUM / "aquarium_640x360.mp4"
    if not clip.is_file():
        pytest.skip(f"field data not present: {clip} (shared/ lies beside the clone)")
    with (AQUARIUM / "detections.csv").open() as fh:
        first = next(r for r in csv.DictReader(fh) if r["frame"] == "10")
    x0, y0, x1, y1 = (float(first[k]) for k in ("x0", "y0", "x1", "y1"))
    box = [round(x0, 1), round(y0, 1), round(x1 - x0, 1), round(y1 - y0, 1)]
    rc, out, _ = _track([clip, "--box", *box, "--start", 10, "--stop", 40,
                         "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 0
    _, rows = _read_csv(tmp_path / "o" / "track.csv")
    assert [int(r["frame"]) for r in rows] == list(range(10, 40))
    np.testing.assert_allclose([float(r["time_s"]) for r in rows],
                               np.arange(10, 40) / 29.92, atol=2e-3)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["input"]["sha256"] == hashlib.sha256(clip.read_bytes()).hexdigest()
    assert (s["input"]["width"], s["input"]["height"]) == (640, 360)
    assert s["frames"]["processed"] == 30 and s["problems"] == []
    v = s["outputs"]["video"]
    n, shape = _count_frames(tmp_path / "o" / v["path"]) if v["codec"] != "png" else (30, None)
    assert n == 30 and shape in (None, (360, 640))
