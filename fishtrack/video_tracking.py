"""Follow one fish through a user's own video (the engine of ``fishtrack track VIDEO --box X Y W H``).

No dive folder or metadata file: the input is any video OpenCV reads or a folder of images
(sorted naturally: ``img2.png`` before ``img10.png``), streamed one frame at a time and
converted from OpenCV's BGR to RGB where it is read. The fish is followed by
:class:`fishtrack.SiftTracker` from the box the user drew on the first frame (``--start``).

Written to ``--out``:

* ``track.csv`` — one row per frame: ``frame, time_s, decoded, ok, state, confidence,
  x, y, w, h, range_m, range_sd_m`` (box in pixels, empty where the fish is lost; the
  monocular range D = d·L/l of the box size, :func:`fishtrack.tracker.box_monocular_ranges`),
  ``reason`` (the tracker's word on why a step was not ok). ``state`` is the tracker's
  ``tracking`` / ``lost`` / ``reacquired``, or ``not_decoded`` for a frame the reader could
  not decode (the tracker does not see it).
* ``annotated.mp4`` (H.264) where the OpenCV build has an H.264 encoder, else
  ``annotated.webm`` (VP8, also plays in browsers), else ``annotated.avi`` (Motion JPEG, does
  not play in browsers), else ``annotated_frames/*.png``; each codec is proven by writing
  frames and reading them back, and ``summary.json`` says which one was used.
* ``summary.png`` — the box centre's path, confidence over time with lost stretches shaded,
  the range, and a few annotated thumbnails.
* ``summary.json`` — frames tracked N of M, lost stretches, every setting used (camera focal
  length and where it came from, fish length prior, backend, colour order), the input's size
  and SHA-256, the codec, and every problem met (frames not decoded, and where).

The camera (``--focal-px`` or ``--hfov-deg``) and the fish length (``--fish-length-m``) set
the range; when not given, the library's defaults are used and printed as such.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import pathlib
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .core.config.camera import DEFAULT_HFOV_RAD, CameraIntrinsics, FishPrior
from .core.config.track_output import TrackOutputConfig, VideoCodec
from .progress import progress

__all__ = [
    "TrackInputError",
    "FrameSource",
    "open_frame_source",
    "AnnotatedVideo",
    "open_annotated_video",
    "TrackSettings",
    "track_video",
]

#: Image files a folder input may hold (others, e.g. a README, are ignored).
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"})

#: CSV columns, in order.
CSV_COLUMNS = ("frame", "time_s", "decoded", "ok", "state", "confidence",
               "x", "y", "w", "h", "range_m", "range_sd_m", "reason")

#: The state written for a frame the reader could not decode (the tracker never saw it).
NOT_DECODED = "not_decoded"


class TrackInputError(ValueError):
    """Bad input to ``fishtrack track``; the message names the file, frame or option."""


# --------------------------------------------------------------------------- frame sources


def _natural_key(name: str) -> list:
    """Sort key that orders digit runs by value: ``f2.png`` < ``f10.png``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


@dataclass
class FrameSource:
    """Frames of a video file or an image folder, streamed as RGB uint8.

    Attributes:
        path: the video file or the folder.
        kind: ``"video"`` or ``"images"``.
        width, height: frame size in pixels (of the first frame).
        fps: frames per second from the container (0.0 when unknown, e.g. images).
        n_frames: frames the container declares (images: the file count; 0 = unknown).
        files: the image files in order (``kind == "images"``), else ``[path]``.
        problems: what went wrong while reading (frames not decoded, early end).
    """

    path: pathlib.Path
    kind: str
    width: int
    height: int
    fps: float
    n_frames: int
    files: list[pathlib.Path]
    problems: list[str] = field(default_factory=list)
    _reader: Any = None

    def frames(self, start: int = 0, stop: int | None = None
               ) -> Iterator[tuple[int, np.ndarray | None]]:
        """Yield ``(index, frame)`` for ``start <= index < stop``: (H, W, 3) uint8 RGB, or
        None for a frame that could not be decoded (a line in ``problems`` says which)."""
        if self.kind == "video":
            n_before = len(self._reader.problems)
            try:
                yield from self._reader.frames(start, stop)
            finally:
                for p in self._reader.problems[n_before:]:
                    if p not in self.problems:
                        self.problems.append(p)
            return
        import cv2

        end = len(self.files) if stop is None else min(stop, len(self.files))
        for index in range(start, end):
            file = self.files[index]
            bgr = cv2.imread(str(file), cv2.IMREAD_COLOR)  # gray and RGBA files → 3 channels
            if bgr is None:
                self._problem(f"{file}: frame {index}: cannot decode this image; frame skipped")
                yield index, None
            elif bgr.shape[:2] != (self.height, self.width):
                self._problem(f"{file}: frame {index}: {bgr.shape[1]}x{bgr.shape[0]} image "
                              f"among {self.width}x{self.height} frames; frame skipped")
                yield index, None
            else:
                yield index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)


def open_frame_source(path: str | pathlib.Path) -> FrameSource:
    """Open a video file or a folder of images for streaming.

    Raises:
        TrackInputError: the path does not exist, holds no images, is not a video OpenCV
            can open, or its first frame cannot be decoded (the message names the file).
    """
    import cv2

    from .video import VideoError, VideoReader

    path = pathlib.Path(path)
    if not path.exists():
        raise TrackInputError(f"{path}: no such file or folder")
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.is_file()
                        and p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: _natural_key(p.name))
        if not files:
            raise TrackInputError(f"{path}: folder holds no images "
                                  f"({', '.join(sorted(IMAGE_SUFFIXES))})")
        first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise TrackInputError(f"{files[0]}: frame 0: cannot decode this image")
        return FrameSource(path=path, kind="images", width=int(first.shape[1]),
                           height=int(first.shape[0]), fps=0.0, n_frames=len(files), files=files)
    try:
        reader = VideoReader(path)
    except VideoError as exc:
        raise TrackInputError(str(exc)) from None
    return FrameSource(path=path, kind="video", width=reader.width, height=reader.height,
                       fps=reader.fps, n_frames=reader.n_frames, files=[path], _reader=reader)


def fingerprint(source: FrameSource, *, show_progress: bool = True) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex) of the input: the file, or an image folder's files in
    order (each file's name and bytes), so a result can be tied to exactly what was read."""
    total = sum(f.stat().st_size for f in source.files)
    digest = hashlib.sha256()
    bar = progress(total, "checksum", unit="B", enabled=show_progress)
    bar.unit_scale = True
    for f in source.files:
        if source.kind == "images":
            digest.update(f.name.encode() + b"\0")
        with f.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
                bar.update(len(chunk))
    bar.close()
    return total, digest.hexdigest()


# --------------------------------------------------------------------------- the tracker


class TrackerStep(NamedTuple):
    """One step of the tracker, as ``fishtrack track`` records it."""

    ok: bool
    box: tuple[float, float, float, float] | None
    state: str
    confidence: float
    reason: str
    log_scale_var: float


class _Tracker:
    """:class:`fishtrack.SiftTracker` stepped frame by frame, each step read as a
    :class:`TrackerStep` (its ``state``, ``confidence``, ``reason`` and the scale filter's
    ``log_scale_var``, which the range's sd takes)."""

    def __init__(self, backend: str, color: str):
        from .sift_tracker import SiftTracker

        self._tracker = SiftTracker(backend=backend, color=color)

    def _step(self, ok: bool, box) -> TrackerStep:
        t = self._tracker
        return TrackerStep(bool(ok), None if box is None else tuple(float(v) for v in box),
                           str(t.state), float(t.confidence), str(t.reason),
                           float(t.log_scale_var))

    def init(self, frame: np.ndarray, box, index: int) -> TrackerStep:
        try:
            self._tracker.init(frame, tuple(box))
        except ValueError as exc:  # a box the tracker cannot build a model from
            raise TrackInputError(f"frame {index}: {exc}") from None
        return self._step(True, box)

    def update(self, frame: np.ndarray) -> TrackerStep:
        ok, box = self._tracker.update(frame)
        return self._step(ok, box)


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class TrackSettings:
    """Everything ``fishtrack track`` was asked to do, as written to ``summary.json``.

    Attributes:
        box: (x, y, w, h) of the fish in frame ``start``, pixels.
        start, stop: frame range ``start <= frame < stop`` (stop None: to the end).
        backend: ``"jax"`` or ``"torch"``.
        color: colour order handed to the tracker (always ``"rgb"``: frames are converted
            from OpenCV's BGR where they are read).
        focal_px: the camera's focal length in pixels (eq. 5.8).
        focal_source: how ``focal_px`` was set (``--focal-px``, ``--hfov-deg`` or the default
            field of view).
        hfov_deg: the horizontal field of view matching ``focal_px`` and the frame width.
        fish_length_m, fish_length_sd_m: the fish's body length prior L and its sd.
        fish_source: ``"--fish-length-m"`` or the default.
        fps: frames per second used for time_s (0: unknown, time_s left empty).
        fps_source: ``"--fps"``, ``"container"`` or ``"unknown"``.
        video: write the annotated video.
    """

    box: tuple[float, float, float, float]
    start: int
    stop: int | None
    backend: str
    color: str
    focal_px: float
    focal_source: str
    hfov_deg: float
    fish_length_m: float
    fish_length_sd_m: float
    fish_source: str
    fps: float
    fps_source: str
    video: bool = True

    def fish_prior(self) -> FishPrior:
        """The :class:`FishPrior` whose ``length_m`` is L and whose relative size variance
        (``tail_length_var_m2 / tail_length_m²``, what ``box_monocular_ranges`` takes as the
        body length's) is (sd / L)²."""
        base = FishPrior()
        rel_var = (self.fish_length_sd_m / self.fish_length_m) ** 2
        return FishPrior(length_m=self.fish_length_m, tail_length_m=base.tail_length_m,
                         tail_length_var_m2=rel_var * base.tail_length_m ** 2,
                         body_line_width_m=base.body_line_width_m,
                         body_line_width_var_m2=base.body_line_width_var_m2)

    def to_dict(self) -> dict:
        return {
            "box_xywh": list(self.box), "start": self.start, "stop": self.stop,
            "backend": self.backend, "color": self.color,
            "camera": {"focal_px": self.focal_px, "hfov_deg": self.hfov_deg,
                       "source": self.focal_source},
            "fish": {"length_m": self.fish_length_m, "length_sd_m": self.fish_length_sd_m,
                     "source": self.fish_source},
            "fps": self.fps, "fps_source": self.fps_source, "video": self.video,
        }


def _default_fish_length_sd(length_m: float) -> float:
    """§5.4's relative size sd (σ_t / L_t of the tail prior, 7.9 %) times L."""
    prior = FishPrior()
    return length_m * math.sqrt(prior.tail_length_var_m2) / prior.tail_length_m


def check_box(box, width: int, height: int, frame: int) -> tuple[float, float, float, float]:
    """The box as floats, or a clear error: non-finite, zero or negative size, or its centre
    outside the ``width`` x ``height`` frame (the tracker's rule: a fish entering the frame
    may be partly outside it)."""
    x, y, w, h = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise TrackInputError(f"--box {x:g} {y:g} {w:g} {h:g}: all four numbers must be finite")
    if w <= 0 or h <= 0:
        raise TrackInputError(f"--box {x:g} {y:g} {w:g} {h:g}: width and height must be "
                              f"positive (got a {w:g}x{h:g} box)")
    cx, cy = x + w / 2, y + h / 2
    if not (0 <= cx < width and 0 <= cy < height):
        raise TrackInputError(
            f"--box {x:g} {y:g} {w:g} {h:g}: the box lies outside frame {frame}, which is "
            f"{width}x{height} (its centre ({cx:g}, {cy:g}) must be in the frame)")
    return x, y, w, h


# --------------------------------------------------------------------------- annotated video


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence fd 2 (FFmpeg and OpenCV print to it directly while codecs are tried)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real fd 2: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _probe_pattern(size: tuple[int, int], i: int) -> np.ndarray:
    w, h = size
    ramp = np.add.outer(np.arange(h) * 255 // max(h - 1, 1), np.arange(w) * 255 // max(w - 1, 1))
    return np.repeat(((ramp // 2 + 40 * i) % 256).astype(np.uint8)[..., None], 3, axis=2)


def _codec_works(codec: VideoCodec, path: pathlib.Path, fps: float, size: tuple[int, int],
                 n_frames: int) -> bool:
    """Write ``n_frames`` frames with ``codec`` and read them back: the only proof, since
    OpenCV opens writers whose output nothing can read."""
    import cv2

    with _quiet_stderr():
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec.fourcc), fps, size)
        opened = writer.isOpened()
        if opened:
            for i in range(n_frames):
                writer.write(_probe_pattern(size, i))
        writer.release()
        read = 0
        if opened and path.is_file():
            cap = cv2.VideoCapture(str(path))
            while cap.isOpened():
                ok, frame = cap.read()
                if not ok or frame is None or frame.shape[:2] != (size[1], size[0]):
                    break
                read += 1
            cap.release()
    path.unlink(missing_ok=True)
    return opened and read == n_frames


class AnnotatedVideo:
    """Writer of the annotated video: a browser-playable codec where one works, else the
    fallbacks (see the module docstring). Takes RGB uint8 frames.

    Attributes:
        path: the video file, or the folder of PNG frames.
        codec: the fourcc used, or ``"png"``.
        browser_playable: whether browsers play ``path``.
        tried: the fourccs that failed the probe, in order.
    """

    def __init__(self, path: pathlib.Path, codec: str, browser_playable: bool,
                 tried: list[str], writer: Any):
        self.path, self.codec, self.browser_playable, self.tried = path, codec, browser_playable, tried
        self._writer = writer
        self.n_written = 0

    def write(self, rgb: np.ndarray, index: int) -> None:
        import cv2

        bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
        if self._writer is None:
            cv2.imwrite(str(self.path / f"frame_{index:06d}.png"), bgr)
        else:
            self._writer.write(bgr)
        self.n_written += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def to_dict(self) -> dict:
        return {"path": self.path.name, "codec": self.codec,
                "browser_playable": self.browser_playable, "codecs_failed": self.tried,
                "frames": self.n_written}


def open_annotated_video(out_dir: pathlib.Path, fps: float, size: tuple[int, int], *,
                         codecs: tuple[VideoCodec, ...] | None = None,
                         probe_frames: int | None = None, stem: str = "annotated"
                         ) -> AnnotatedVideo:
    """Open the annotated video in ``out_dir`` with the first codec that survives a
    write-and-read-back probe; PNG frames in ``out_dir/{stem}_frames/`` when none does.

    Args:
        out_dir: existing output folder.
        fps: frame rate, > 0.
        size: (width, height), even numbers (H.264 needs them).
        codecs: codecs to try, in order (default ``TrackOutputConfig().codecs``).
        probe_frames: frames the probe writes (default from the config).
    """
    import cv2

    cfg = TrackOutputConfig()
    codecs = cfg.codecs if codecs is None else codecs
    probe_frames = cfg.probe_frames if probe_frames is None else probe_frames
    tried: list[str] = []
    for codec in codecs:
        probe = out_dir / f".probe_{codec.fourcc}{codec.suffix}"
        if _codec_works(codec, probe, fps, size, probe_frames):
            path = out_dir / f"{stem}{codec.suffix}"
            with _quiet_stderr():
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec.fourcc), fps,
                                         size)
            if writer.isOpened():
                return AnnotatedVideo(path, codec.fourcc, codec.browser_playable, tried, writer)
            writer.release()
        tried.append(codec.fourcc)
    folder = out_dir / f"{stem}_frames"
    folder.mkdir(exist_ok=True)
    return AnnotatedVideo(folder, "png", False, tried, None)


_STATE_RGB = {"tracking": (0, 230, 0), "reacquired": (255, 200, 0), "lost": (255, 40, 40),
              NOT_DECODED: (160, 160, 160)}


def _draw(frame: np.ndarray | None, row: dict, shape: tuple[int, int], scale: int,
          line_px: int) -> np.ndarray:
    """The frame (or a gray card where it did not decode) with the box and a caption."""
    import cv2

    h, w = shape
    out_w, out_h = w * scale + (w * scale) % 2, h * scale + (h * scale) % 2
    img = np.zeros((out_h, out_w, 3), np.uint8)
    if frame is not None:
        img[:h * scale, :w * scale] = (cv2.resize(frame, (w * scale, h * scale),
                                                  interpolation=cv2.INTER_NEAREST)
                                       if scale > 1 else frame)
    color = _STATE_RGB.get(row["state"], (255, 255, 255))
    if row["ok"]:
        x0, y0 = int(round(row["x"] * scale)), int(round(row["y"] * scale))
        x1, y1 = int(round((row["x"] + row["w"]) * scale)), int(round((row["y"] + row["h"]) * scale))
        cv2.rectangle(img, (x0, y0), (x1, y1), color, line_px)
    t = row["time_s"]
    state = row["state"] if row["state"] == "tracking" else row["state"].upper()
    lines = [f"frame {row['frame']}" + (f"  t={t:.2f}s" if math.isfinite(t) else "") + f"  {state}"
             + (f"  conf {row['confidence']:.2f}" if row["decoded"] else "")]
    if math.isfinite(row["range_m"]):
        lines.append(f"range {row['range_m']:.2f} +- {row['range_sd_m']:.2f} m")
    for k, text in enumerate(lines):
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        y = 16 + 16 * k
        cv2.rectangle(img, (3, y - th - 3), (9 + tw, y + base), (0, 0, 0), -1)  # legible anywhere
        cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    return img


# --------------------------------------------------------------------------- outputs


def _runs(mask: np.ndarray, frames: np.ndarray) -> list[list[int]]:
    """[first, last] frame numbers of each run of True in ``mask``."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return []
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [[int(frames[a]), int(frames[b])] for a, b in zip(starts, ends)]


def _fmt(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "" if not math.isfinite(value) else f"{float(value):.6g}"
    return str(value)


def write_track_csv(path: pathlib.Path, rows: list[dict]) -> pathlib.Path:
    """``track.csv``: header ``CSV_COLUMNS``, one line per frame, empty cells for NaN."""
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_COLUMNS)
        for row in rows:
            writer.writerow([_fmt(row[c]) for c in CSV_COLUMNS])
    return path


def _box_ranges(rows: list[dict], settings: TrackSettings, width: int, height: int) -> None:
    """Fill ``range_m`` / ``range_sd_m`` of every row from the box size (eq. 5.10) with
    :func:`fishtrack.tracker.box_monocular_ranges`, the SIFT path's own function."""
    from types import SimpleNamespace

    from .tracker import box_monocular_ranges

    camera = CameraIntrinsics(width, height, settings.focal_px, (width - 1) / 2.0,
                              (height - 1) / 2.0)
    # box_monocular_ranges reads the focal length and fish prior from dive.metadata only.
    scene = SimpleNamespace(metadata=SimpleNamespace(camera=camera, fish=settings.fish_prior()))
    ok = np.array([r["ok"] for r in rows], bool)
    box_w = np.array([r["w"] for r in rows], np.float64)
    log_sd = np.sqrt(np.array([r["_log_scale_var"] for r in rows], np.float64))
    rng, var, _ = box_monocular_ranges(scene, box_w, log_sd, settings.box, ok)
    for r, d, v in zip(rows, np.asarray(rng), np.asarray(var)):
        r["range_m"], r["range_sd_m"] = float(d), float(math.sqrt(v)) if math.isfinite(v) else math.nan


def _thumbnail_frames(frames: list[int], first_lost: int | None, n: int) -> list[int]:
    if not frames:
        return []
    picks = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, n).round().astype(int))]
    if first_lost is not None and first_lost not in picks:
        picks[len(picks) // 2] = first_lost
    return sorted(set(picks))


def plot_summary(path: pathlib.Path, rows: list[dict], thumbnails: list[tuple[int, np.ndarray]],
                 background: np.ndarray | None, title: str, dpi: int) -> pathlib.Path:
    """``summary.png``: box-centre path over the first frame, confidence with lost (red) and
    undecoded (gray) stretches shaded, the monocular range ± sd, and thumbnails."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = np.array([r["frame"] for r in rows])
    ok = np.array([r["ok"] for r in rows], bool)
    decoded = np.array([r["decoded"] for r in rows], bool)
    cx = np.where(ok, [r["x"] + r["w"] / 2 for r in rows], np.nan)
    cy = np.where(ok, [r["y"] + r["h"] / 2 for r in rows], np.nan)
    conf = np.array([r["confidence"] for r in rows], np.float64)
    rng = np.array([r["range_m"] for r in rows], np.float64)
    rsd = np.array([r["range_sd_m"] for r in rows], np.float64)
    state_of = {r["frame"]: r["state"] for r in rows}
    n_thumbs = max(len(thumbnails), 1)
    fig = plt.figure(figsize=(max(12, 2.2 * n_thumbs), 10))
    grid = fig.add_gridspec(3, 2 * n_thumbs, height_ratios=(1.3, 1.0, 0.8))
    ax = fig.add_subplot(grid[0, :n_thumbs])
    if background is not None:
        ax.imshow(background, alpha=0.55)
    sc = ax.scatter(cx, cy, c=frame, s=6, cmap="viridis")
    ax.plot(cx, cy, "-", lw=0.8, color="w", alpha=0.8)
    if background is None:
        ax.invert_yaxis()
    fig.colorbar(sc, ax=ax, label="frame")
    ax.set_title("box centre (on the first frame)")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    for j, (values, label) in enumerate(((conf, "confidence"), (rng, "range (m)"))):
        ax = fig.add_subplot(grid[0, n_thumbs:]) if j == 0 else fig.add_subplot(grid[1, :])
        for a, b in _runs(~ok & decoded, frame):
            ax.axvspan(a - 0.5, b + 0.5, color="red", alpha=0.2, lw=0)
        for a, b in _runs(~decoded, frame):
            ax.axvspan(a - 0.5, b + 0.5, color="0.5", alpha=0.4, lw=0)
        if j == 0:
            ax.plot(frame, conf, ".-", ms=4, color="C0")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title("confidence (red: lost, gray: not decoded)")
        else:
            ax.fill_between(frame, rng - rsd, rng + rsd, color="C1", alpha=0.3, label="± 1 sd")
            ax.errorbar(frame, rng, yerr=rsd, fmt=".", ms=4, lw=0.8, color="C1", alpha=0.8)
            ax.plot(frame, rng, "-", color="C1", label="range from box size")
            ax.legend(loc="best", fontsize=8)
            ax.set_title("monocular range (box size, fish length prior)")
        ax.set_xlabel("frame")
        ax.set_ylabel(label)
        ax.set_xlim(frame[0] - 0.5, frame[-1] + 0.5)
    for k, (index, img) in enumerate(thumbnails):
        ax = fig.add_subplot(grid[2, 2 * k:2 * k + 2])
        ax.imshow(img)
        ax.set_title(f"frame {index}: {state_of.get(index, '')}", fontsize=9)
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the run


def _empty_row(index: int, time_s: float) -> dict:
    return {"frame": index, "time_s": time_s, "decoded": False, "ok": False,
            "state": NOT_DECODED, "confidence": 0.0, "x": math.nan, "y": math.nan,
            "w": math.nan, "h": math.nan, "range_m": math.nan, "range_sd_m": math.nan,
            "reason": "not decoded", "_log_scale_var": 0.0}


def _step_row(index: int, time_s: float, step: TrackerStep) -> dict:
    row = _empty_row(index, time_s)
    row.update(decoded=True, ok=step.ok, state=step.state, reason=step.reason,
               confidence=min(max(step.confidence, 0.0), 1.0), _log_scale_var=step.log_scale_var)
    if step.ok and step.box is not None:  # a lost fish has no box (never a stale one)
        row.update(x=step.box[0], y=step.box[1], w=step.box[2], h=step.box[3])
    return row


def _frames_expected(source: FrameSource, start: int, stop: int | None) -> int | None:
    end = stop if stop is not None else (source.n_frames or None)
    return None if end is None else max(end - start, 0)


def track_video(path: str | pathlib.Path, out: str | pathlib.Path, settings_args: dict, *,
                show_progress: bool = True, config: TrackOutputConfig | None = None,
                log=print) -> dict:
    """Track the fish of a video or image folder and write the outputs (module docstring).

    Args:
        path: video file or image folder.
        out: output folder (created).
        settings_args: ``box``, ``start``, ``stop``, ``backend``, ``focal_px`` or ``hfov_deg``
            (or neither), ``fish_length_m``, ``fish_length_sd_m``, ``fps``, ``video`` (see
            :func:`resolve_settings`).
        show_progress: tqdm bars on stderr.
        config: output settings.
        log: where the settings and results are printed.

    Returns:
        The summary (what ``summary.json`` holds).

    Raises:
        TrackInputError: bad path, range, box or option (before anything is written), or a
            first frame that does not decode or holds too few features.
    """
    cfg = config or TrackOutputConfig()
    out = pathlib.Path(out)
    start, stop = settings_args.get("start", 0), settings_args.get("stop")
    check_range(start, stop)
    source = open_frame_source(path)
    if source.n_frames and start >= source.n_frames:
        raise TrackInputError(f"--start {start}: {source.path} has {source.n_frames} frames "
                              f"(0..{source.n_frames - 1})")
    settings = resolve_settings(source, settings_args)
    check_box(settings.box, source.width, source.height, start)
    out.mkdir(parents=True, exist_ok=True)
    _log_settings(settings, source, log)
    size_bytes, sha256 = fingerprint(source, show_progress=show_progress)

    tracker = _Tracker(settings.backend, settings.color)
    rows: list[dict] = []
    background = None
    bar = progress(_frames_expected(source, start, stop), "track", enabled=show_progress)
    t0 = time.perf_counter()
    done_at: list[float] = []  # when each frame was done: the first ones include compiling
    aborted = None
    try:
        for index, frame in source.frames(start, stop):
            t = index / settings.fps if settings.fps > 0 else math.nan
            if not rows:
                if frame is None:
                    raise TrackInputError(f"{source.path}: frame {index} (--start) could not be "
                                          "decoded; choose another --start")
                background = frame
                rows.append(_step_row(index, t, tracker.init(frame, settings.box, index)))
            elif frame is None:
                rows.append(_empty_row(index, t))
            else:
                rows.append(_step_row(index, t, tracker.update(frame)))
            done_at.append(time.perf_counter())
            bar.update(1)
    except (Exception, KeyboardInterrupt) as exc:
        if not rows or isinstance(exc, TrackInputError):
            raise
        # keep what was tracked: the CSV and summary below are written, then this re-raises
        aborted = exc
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    if not rows:
        have = f"{source.n_frames} frames" if source.n_frames else "no frame there"
        raise TrackInputError(f"{source.path}: no frames in --start {start} --stop {stop} "
                              f"({have})")
    _box_ranges(rows, settings, source.width, source.height)
    write_track_csv(out / "track.csv", rows)

    frames = np.array([r["frame"] for r in rows])
    ok = np.array([r["ok"] for r in rows], bool)
    decoded = np.array([r["decoded"] for r in rows], bool)
    lost = _runs(~ok & decoded, frames)
    summary: dict[str, Any] = {
        "input": {"path": str(source.path), "kind": source.kind, "size_bytes": size_bytes,
                  "sha256": sha256, "width": source.width, "height": source.height,
                  "fps_declared": source.fps, "frames_declared": source.n_frames},
        "settings": settings.to_dict(),
        "frames": {"processed": len(rows), "tracked": int(ok.sum()),
                   "lost": int((~ok & decoded).sum()), "not_decoded": int((~decoded).sum()),
                   "reacquired": int(sum(r["state"] == "reacquired" for r in rows)),
                   "first": int(frames[0]), "last": int(frames[-1]),
                   "first_lost": lost[0][0] if lost else None,
                   "lost_at_end_from": lost[-1][0] if lost and lost[-1][1] == frames[-1] else None,
                   "lost_stretches": lost, "not_decoded_stretches": _runs(~decoded, frames)},
        "tracker": {"class": "fishtrack.SiftTracker",
                    "track_s": elapsed, "frames_per_s": len(rows) / elapsed if elapsed else None,
                    "frames_per_s_after_frame_2": ((len(done_at) - 3) / (done_at[-1] - done_at[2])
                                                   if len(done_at) > 4 else None)},
        "outputs": {"track_csv": "track.csv", "summary_png": "summary.png",
                    "summary_json": "summary.json", "video": None},
        "problems": list(source.problems),
    }
    if aborted is not None:
        summary["problems"].append(f"stopped after frame {frames[-1]}: "
                                   f"{type(aborted).__name__}: {aborted}")
        summary["outputs"]["summary_png"] = None
        _write_json(out / "summary.json", summary)
        raise aborted

    thumbs_at = _thumbnail_frames(list(frames), summary["frames"]["first_lost"], cfg.n_thumbnails)
    thumbnails = _render(source, rows, settings, out, cfg, summary, thumbs_at, show_progress)
    plot_summary(out / "summary.png", rows, thumbnails, background,
                 f"{source.path.name}: {summary['frames']['tracked']} of {len(rows)} frames "
                 f"tracked ({settings.backend})", cfg.summary_dpi)
    _write_json(out / "summary.json", summary)
    _log_result(summary, out, log)
    return summary


def _render(source: FrameSource, rows: list[dict], settings: TrackSettings, out: pathlib.Path,
            cfg: TrackOutputConfig, summary: dict, thumbs_at: list[int], show_progress: bool
            ) -> list[tuple[int, np.ndarray]]:
    """Second pass over the frames: the annotated video (unless disabled) and thumbnails."""
    import cv2

    scale = 2 if source.width < cfg.upscale_below_width else 1
    shape = (source.height, source.width)
    row_of = {r["frame"]: r for r in rows}
    video = None
    if settings.video:
        fps = settings.fps if settings.fps > 0 else cfg.fallback_fps
        size = (source.width * scale + (source.width * scale) % 2,
                source.height * scale + (source.height * scale) % 2)
        video = open_annotated_video(out, fps, size, codecs=cfg.codecs,
                                     probe_frames=cfg.probe_frames)
    thumbnails: list[tuple[int, np.ndarray]] = []
    wanted = set(thumbs_at)
    last_box = None  # a lost frame's thumbnail shows where the fish was last seen
    bar = progress(len(rows), "video" if video else "thumbnails", enabled=show_progress)
    try:
        # the second pass meets the same damage as the first; FrameSource reports it once
        for index, frame in source.frames(rows[0]["frame"], rows[-1]["frame"] + 1):
            row = row_of.get(index)
            if row is None:
                continue
            if not row["decoded"]:
                frame = None
            if row["ok"]:
                last_box = (row["x"], row["y"], row["w"], row["h"])
            if video is None and index not in wanted:
                bar.update(1)
                continue
            img = _draw(frame, row, shape, scale, cfg.line_px)
            if video is not None:
                video.write(img, index)
            if index in wanted:
                crop = _around(img, last_box, scale, cfg.thumbnail_context)
                th = cfg.thumbnail_width
                thumbnails.append((index, cv2.resize(crop, (th, max(1, round(
                    th * crop.shape[0] / crop.shape[1]))), interpolation=cv2.INTER_AREA)))
            bar.update(1)
    finally:
        bar.close()
        if video is not None:
            video.close()
            summary["outputs"]["video"] = video.to_dict()
    return thumbnails


def _around(img: np.ndarray, box, scale: int, context: float) -> np.ndarray:
    """The part of the drawn frame around ``box`` (``context`` times its size, at least a
    third of the frame each way, 4:3), or the whole frame without a box."""
    if box is None:
        return img
    h, w = img.shape[:2]
    bx, by, bw, bh = (v * scale for v in box)
    half_w = max(context * max(bw, bh * 4 / 3), w / 3) / 2
    half_h = half_w * 3 / 4
    cx, cy = bx + bw / 2, by + bh / 2
    x0 = int(np.clip(cx - half_w, 0, max(w - 2 * half_w, 0)))
    y0 = int(np.clip(cy - half_h, 0, max(h - 2 * half_h, 0)))
    return img[y0:y0 + int(2 * half_h) + 1, x0:x0 + int(2 * half_w) + 1]


def _write_json(path: pathlib.Path, obj: dict) -> None:
    path.write_text(json.dumps(obj, indent=2, default=float) + "\n")


def check_range(start: int, stop: int | None) -> None:
    if start < 0:
        raise TrackInputError(f"--start {start}: must be >= 0")
    if stop is not None and stop <= start:
        raise TrackInputError(f"--stop {stop} must be after --start {start} (stop is one past "
                              "the last frame tracked)")


def resolve_settings(source: FrameSource, a: dict) -> TrackSettings:
    """The settings of one run from the options ``a``, every default made explicit."""
    focal, hfov = a.get("focal_px"), a.get("hfov_deg")
    if focal is not None and hfov is not None:
        raise TrackInputError("--focal-px and --hfov-deg both given: pass one")
    if focal is not None:
        if not (math.isfinite(focal) and focal > 0):
            raise TrackInputError(f"--focal-px {focal}: must be a positive number of pixels")
        source_txt = "--focal-px"
    else:
        if hfov is not None and not 0 < hfov < 180:
            raise TrackInputError(f"--hfov-deg {hfov}: must be in (0, 180) degrees")
        source_txt = "--hfov-deg" if hfov is not None else (
            f"default (fishtrack's {math.degrees(DEFAULT_HFOV_RAD):g} deg horizontal field of "
            "view in water; pass --focal-px or --hfov-deg for your camera)")
        hfov_rad = DEFAULT_HFOV_RAD if hfov is None else math.radians(hfov)
        focal = CameraIntrinsics.from_fov(source.width, source.height, hfov_rad).focal_px
    hfov_deg = math.degrees(2 * math.atan(source.width / 2.0 / focal))
    length = a.get("fish_length_m")
    fish_source = "--fish-length-m"
    if length is None:
        length = FishPrior().length_m
        fish_source = ("default (the thesis's largemouth bass, §5.4; pass --fish-length-m for "
                       "your fish)")
    if not (math.isfinite(length) and length > 0):
        raise TrackInputError(f"--fish-length-m {length}: must be a positive length in metres")
    sd = a.get("fish_length_sd_m")
    if sd is None:
        sd = _default_fish_length_sd(length)
    elif not (math.isfinite(sd) and sd > 0):
        raise TrackInputError(f"--fish-length-sd-m {sd}: must be a positive length in metres")
    fps = a.get("fps")
    if fps is not None:
        if not (math.isfinite(fps) and fps > 0):
            raise TrackInputError(f"--fps {fps}: must be positive")
        fps_source = "--fps"
    elif source.fps > 0:
        fps, fps_source = source.fps, "container"
    else:
        fps, fps_source = 0.0, "unknown (pass --fps; time_s is left empty)"
    backend = a.get("backend", "jax")
    if backend not in ("jax", "torch"):
        raise TrackInputError(f"--backend {backend!r}: must be 'jax' or 'torch'")
    return TrackSettings(box=tuple(float(v) for v in a["box"]), start=int(a.get("start", 0)),
                         stop=a.get("stop"), backend=backend, color="rgb", focal_px=float(focal),
                         focal_source=source_txt, hfov_deg=hfov_deg, fish_length_m=float(length),
                         fish_length_sd_m=float(sd), fish_source=fish_source, fps=float(fps),
                         fps_source=fps_source, video=bool(a.get("video", True)))


def _log_settings(s: TrackSettings, source: FrameSource, log) -> None:
    what = (f"{source.n_frames} images" if source.kind == "images" else
            f"video, {source.n_frames or 'unknown'} frames declared")
    log(f"input: {source.path} ({what}, {source.width}x{source.height}, "
        f"fps {s.fps:g} from {s.fps_source})")
    log(f"camera: focal length {s.focal_px:.1f} px = {s.hfov_deg:.1f} deg horizontal field of "
        f"view, from {s.focal_source}")
    log(f"fish length prior: {s.fish_length_m:.3f} m, sd {s.fish_length_sd_m:.3f} m, from "
        f"{s.fish_source}")
    log(f"tracker: SiftTracker backend={s.backend} color={s.color} (frames converted from "
        f"OpenCV's BGR where read); box {s.box} at frame {s.start}")


def _log_result(summary: dict, out: pathlib.Path, log) -> None:
    f = summary["frames"]
    line = f"tracked {f['tracked']} of {f['processed']} frames (frames {f['first']}-{f['last']})"
    if f["first_lost"] is not None:
        line += f"; lost from frame {f['first_lost']} ({len(f['lost_stretches'])} stretch(es))"
    if f["not_decoded"]:
        line += f"; {f['not_decoded']} frame(s) not decoded"
    log(line)
    for p in summary["problems"][:10]:
        print(f"problem: {p}", file=sys.stderr)
    video = summary["outputs"]["video"]
    if video is not None:
        note = "plays in browsers" if video["browser_playable"] else "does NOT play in browsers"
        log(f"annotated video: {video['path']} ({video['codec']}, {note}"
            + (f"; not available here: {', '.join(video['codecs_failed'])}" if video["codecs_failed"]
               else "") + ")")
    log(f"wrote {out}/track.csv, summary.json, summary.png")
