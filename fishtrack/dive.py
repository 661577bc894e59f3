"""The recording format ("a dive"): a folder with a video, a metadata file and optional extras.

A dive folder holds::

    metadata.json      what this module reads and writes (schema below)
    video.mkv          any file OpenCV can read (the name is given in the metadata)
    sonar.<ext>        the sonar capture, when there is one (metadata "sonar.capture")
    truth.csv          per-frame ground truth, synthetic dives only
    sonar_truth.csv    per-ping sonar ground truth, synthetic dives only
    truth_masks.npz    per-frame fish masks, synthetic dives only

``metadata.json`` schema (version 1)::

    {"format": "fishtrack-dive", "version": 1,
     "video": "video.mkv",                   # relative to the folder (or absolute)
     "width": 320, "height": 240, "fps": 30.0,
     "n_frames": 300,                        # optional: null = take it from the video
     "camera": {"focal_px": 277.1, "cx": 159.5, "cy": 119.5},   # eq. 5.8; cx, cy optional
     "mounting": {"camera": {"translation_m": [0.2, 0, 0.05], "rotation_rpy_rad": [0, 0, 0]},
                  "sonar":  {"translation_m": [0.15, 0, -0.1], "rotation_rpy_rad": [0, 0, 0]}},
     "fish": {"length_m": 0.3, "tail_length_m": 0.09, ...},     # FishPrior, optional
     "sonar": {"capture": "sonar.ftsonar" or null,              # optional
               "time_offset_s": 1797768000.0, ...settings},
     "truth": "truth.csv" or null, "sonar_truth": "sonar_truth.csv" or null,
     "video_crc32": "video_crc32.txt" or null,  # per-frame checksums (written by make_dive)
     "synthetic": {"scenario": "clear", "seed": 0, "seconds": 10.0} or null}

Only ``video``, ``width``, ``height``, ``fps`` and ``camera.focal_px`` are required, so a
user's own video works with a short hand-written file (or see `create_dive_from_video`).

All of it is checked when the dive is opened, before any frame is processed (`fishtrack.core.config.dive_checks.DiveBounds`):
``fps`` within 0.1–1000 Hz, ``camera.cx``/``cy`` within one image size of the image,
``camera.focal_px`` positive and finite, every file the metadata names present, a truth file
with a row for every frame (a shorter one is an error: frames without truth would make the
evaluation wrong, and the truth file is ours, written by `fishtrack.synth.make_dive`), the
checksum file as long as the video. Every error is a `DiveError` naming the file and key.

``video_crc32`` names a text file of per-frame checksums: one line per frame, frame i on line
i + 1, eight lowercase hex digits, the zlib CRC-32 of the decoded frame as (H, W, 3) uint8 RGB
in C order (`fishtrack.video.frame_crc32`). `Dive.frames` checks every frame it decodes against
it: a frame that decodes to other pixels than were written (damage FFmpeg conceals) comes with
``ok=False`` and a problem line naming the frames. Only lossless videos can carry one.

``sonar.time_offset_s`` aligns the two clocks: the sonar clock's reading (seconds) at video
time 0, so a ping stamped t on the sonar clock happened at video time t − time_offset_s. Our
recorder (``fishtrack sonar record``) and SeaNet's logs stamp POSIX / wall-clock times
(~1.8e9 s) while video time starts at 0; synthetic dives stamp video time (offset 0, the
default when the key is absent). A finite number; `create_dive_from_video` sets it.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .core.config.camera import (
    DEFAULT_CAMERA_MOUNTING,
    DEFAULT_SONAR_MOUNTING,
    CameraIntrinsics,
    FishPrior,
    SensorMounting,
)
from .atomic import atomic_write_text
from .core.config.dive_checks import DiveBounds
from .video import VideoError, VideoReader, frame_crc32

__all__ = [
    "DIVE_FORMAT",
    "DIVE_VERSION",
    "METADATA_NAME",
    "DiveError",
    "DiveMetadata",
    "FrameBatch",
    "Dive",
    "open_dive",
    "create_dive_from_video",
    "read_truth_csv",
    "read_frame_crc32",
    "write_frame_crc32",
    "frame_ranges",
    "METADATA_BOUNDS",
    "VIDEO_CRC32_NAME",
]

DIVE_FORMAT = "fishtrack-dive"
DIVE_VERSION = 1
METADATA_NAME = "metadata.json"

#: truth.csv columns read as integers / booleans; every other column is float64.
_INT_COLUMNS = frozenset({"frame"})
_BOOL_COLUMNS = frozenset({"visible", "side_on", "fully_visible", "in_beam"})


class DiveError(ValueError):
    """A dive folder or its metadata is missing or malformed; the message names the file
    and the key or line."""


#: The limits `DiveMetadata.from_dict` and `Dive.check_sonar_clock` apply.
METADATA_BOUNDS = DiveBounds()

#: Name `fishtrack.synth.make_dive` gives the per-frame checksum file.
VIDEO_CRC32_NAME = "video_crc32.txt"


# --------------------------------------------------------------------------- metadata


def _require(obj: Mapping, key: str, where: str, file: Path) -> Any:
    if key not in obj:
        raise DiveError(f"{file}: missing key '{where}{key}'")
    return obj[key]


def _number(value: Any, key: str, file: Path, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DiveError(f"{file}: key '{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise DiveError(f"{file}: key '{key}' must be positive, got {value!r}")
    return float(value)


def _integer(value: Any, key: str, file: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) \
            or value <= 0:
        raise DiveError(f"{file}: key '{key}' must be a positive integer, got {value!r}")
    return int(value)


def _optional_name(obj: Mapping, key: str, where: str, file: Path) -> str | None:
    value = obj.get(key)
    if value is not None and (not isinstance(value, str) or not value):
        raise DiveError(f"{file}: key '{where}{key}' must be a file name or null, got {value!r}")
    return value


def _mounting(obj: Any, key: str, default: SensorMounting, file: Path) -> SensorMounting:
    if obj is None:
        return default
    if not isinstance(obj, Mapping):
        raise DiveError(f"{file}: key '{key}' must be an object, got {obj!r}")
    values = {}
    for name in ("translation_m", "rotation_rpy_rad"):
        value = obj.get(name, getattr(default, name))
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise DiveError(f"{file}: key '{key}.{name}' must be a list of 3 numbers, "
                            f"got {value!r}")
        values[name] = tuple(_number(v, f"{key}.{name}", file) for v in value)
    return SensorMounting(**values)


@dataclass(frozen=True)
class DiveMetadata:
    """The contents of a dive's ``metadata.json`` (see the module docstring for the schema).

    Attributes:
        video: video file name, relative to the dive folder (or absolute).
        camera: intrinsics, `CameraIntrinsics` (width, height, focal_px = k·f, cx, cy).
        fps: frames per second; frame i is at time i / fps seconds.
        n_frames: declared frame count, or None to take it from the video.
        camera_mounting, sonar_mounting: T of eq. 5.14 for each sensor.
        fish: the size prior of §5.4.
        sonar: the "sonar" entry: {"capture": file name or None, "time_offset_s": the sonar
            clock at video time 0 (optional, default 0), ...settings}.
        truth, sonar_truth: ground-truth CSV file names, or None.
        video_crc32: the per-frame checksum file's name, or None.
        synthetic: {"scenario", "seed", "seconds"} for synthetic dives, else None.
    """

    video: str
    camera: CameraIntrinsics
    fps: float
    n_frames: int | None = None
    camera_mounting: SensorMounting = DEFAULT_CAMERA_MOUNTING
    sonar_mounting: SensorMounting = DEFAULT_SONAR_MOUNTING
    fish: FishPrior = FishPrior()
    sonar: Mapping[str, Any] = field(default_factory=lambda: {"capture": None})
    truth: str | None = None
    sonar_truth: str | None = None
    synthetic: Mapping[str, Any] | None = None
    video_crc32: str | None = None

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def sonar_time_offset_s(self) -> float:
        """The sonar clock's reading at video time 0 (``sonar.time_offset_s``, default 0)."""
        return float(self.sonar.get("time_offset_s", 0.0))

    @property
    def height(self) -> int:
        return self.camera.height

    def to_dict(self) -> dict:
        """The JSON-ready dict, every key of the schema present."""
        return {
            "format": DIVE_FORMAT,
            "version": DIVE_VERSION,
            "video": self.video,
            "width": self.camera.width,
            "height": self.camera.height,
            "fps": self.fps,
            "n_frames": self.n_frames,
            "camera": {"focal_px": self.camera.focal_px, "cx": self.camera.cx,
                       "cy": self.camera.cy},
            "mounting": {"camera": self.camera_mounting.to_dict(),
                         "sonar": self.sonar_mounting.to_dict()},
            "fish": self.fish.to_dict(),
            "sonar": dict(self.sonar),
            "truth": self.truth,
            "sonar_truth": self.sonar_truth,
            "video_crc32": self.video_crc32,
            "synthetic": None if self.synthetic is None else dict(self.synthetic),
        }

    @classmethod
    def from_dict(cls, obj: Any, file: Path | str = METADATA_NAME) -> "DiveMetadata":
        """Validate a parsed metadata dict.

        Raises:
            DiveError: a key is missing or has the wrong type; the message names *file* and
                the key (dotted, e.g. ``camera.focal_px``).
        """
        file = Path(file)
        if not isinstance(obj, Mapping):
            raise DiveError(f"{file}: top level must be a JSON object, got {type(obj).__name__}")
        fmt = obj.get("format", DIVE_FORMAT)
        if fmt != DIVE_FORMAT:
            raise DiveError(f"{file}: key 'format' must be '{DIVE_FORMAT}', got {fmt!r}")
        version = obj.get("version", DIVE_VERSION)
        if isinstance(version, bool) or not isinstance(version, int) or \
                not 1 <= version <= DIVE_VERSION:
            raise DiveError(f"{file}: key 'version' must be an integer 1..{DIVE_VERSION}, "
                            f"got {version!r}")
        video = _require(obj, "video", "", file)
        if not isinstance(video, str) or not video:
            raise DiveError(f"{file}: key 'video' must be a file name, got {video!r}")
        width = _integer(_require(obj, "width", "", file), "width", file)
        height = _integer(_require(obj, "height", "", file), "height", file)
        fps = _number(_require(obj, "fps", "", file), "fps", file, positive=True)
        b = METADATA_BOUNDS
        if not b.fps_min_hz <= fps <= b.fps_max_hz:
            raise DiveError(f"{file}: key 'fps' is {fps!r} Hz, outside the plausible "
                            f"{b.fps_min_hz:g}-{b.fps_max_hz:g} Hz")
        n_frames = obj.get("n_frames")
        if n_frames is not None:
            n_frames = _integer(n_frames, "n_frames", file)
        cam = _require(obj, "camera", "", file)
        if not isinstance(cam, Mapping):
            raise DiveError(f"{file}: key 'camera' must be an object, got {cam!r}")
        focal = _number(_require(cam, "focal_px", "camera.", file), "camera.focal_px", file,
                        positive=True)
        if focal > b.focal_px_max_per_width * width:
            raise DiveError(f"{file}: key 'camera.focal_px' is {focal!r}, more than "
                            f"{b.focal_px_max_per_width:g} x width ({width}): a unit error?")
        cx = _number(cam.get("cx", (width - 1) / 2.0), "camera.cx", file)
        cy = _number(cam.get("cy", (height - 1) / 2.0), "camera.cy", file)
        m = b.principal_point_margin
        for key, value, size in (("cx", cx, width), ("cy", cy, height)):
            if not -m * size <= value <= (1 + m) * size:
                raise DiveError(f"{file}: key 'camera.{key}' is {value!r}, more than "
                                f"{m:g} image size(s) outside the {width}x{height} image "
                                f"(allowed {-m * size:g}..{(1 + m) * size:g})")
        mounting = obj.get("mounting") or {}
        if not isinstance(mounting, Mapping):
            raise DiveError(f"{file}: key 'mounting' must be an object, got {mounting!r}")
        cam_mount = _mounting(mounting.get("camera"), "mounting.camera",
                              DEFAULT_CAMERA_MOUNTING, file)
        sonar_mount = _mounting(mounting.get("sonar"), "mounting.sonar",
                                DEFAULT_SONAR_MOUNTING, file)
        fish_obj = obj.get("fish") or {}
        if not isinstance(fish_obj, Mapping):
            raise DiveError(f"{file}: key 'fish' must be an object, got {fish_obj!r}")
        known = FishPrior.__dataclass_fields__
        for key in fish_obj:
            if key not in known:
                raise DiveError(f"{file}: unknown key 'fish.{key}' (known: {sorted(known)})")
        fish = FishPrior(**{k: _number(v, f"fish.{k}", file, positive=True)
                            for k, v in fish_obj.items()})
        sonar = obj.get("sonar")
        if sonar is None:
            sonar = {"capture": None}
        if not isinstance(sonar, Mapping):
            raise DiveError(f"{file}: key 'sonar' must be an object or null, got {sonar!r}")
        sonar = dict(sonar)
        sonar.setdefault("capture", None)
        _optional_name(sonar, "capture", "sonar.", file)
        if "time_offset_s" in sonar:
            sonar["time_offset_s"] = _number(sonar["time_offset_s"], "sonar.time_offset_s", file)
        if "time_offset_source" in sonar and not isinstance(sonar["time_offset_source"], str):
            raise DiveError(f"{file}: key 'sonar.time_offset_source' must be a string, got "
                            f"{sonar['time_offset_source']!r}")
        synthetic = obj.get("synthetic")
        if synthetic is not None and not isinstance(synthetic, Mapping):
            raise DiveError(f"{file}: key 'synthetic' must be an object or null, "
                            f"got {synthetic!r}")
        return cls(
            video=video,
            camera=CameraIntrinsics(width, height, focal, cx, cy),
            fps=fps,
            n_frames=n_frames,
            camera_mounting=cam_mount,
            sonar_mounting=sonar_mount,
            fish=fish,
            sonar=sonar,
            truth=_optional_name(obj, "truth", "", file),
            sonar_truth=_optional_name(obj, "sonar_truth", "", file),
            video_crc32=_optional_name(obj, "video_crc32", "", file),
            synthetic=None if synthetic is None else dict(synthetic),
        )

    @classmethod
    def load(cls, path: str | Path) -> "DiveMetadata":
        """Read and validate a ``metadata.json`` (or the one inside a dive folder).

        Raises:
            DiveError: the file is missing, is not valid JSON (the message gives line and
                column), or fails validation (the message names the key).
        """
        path = Path(path)
        if path.is_dir():
            path = path / METADATA_NAME
        if not path.is_file():
            raise DiveError(f"{path}: metadata file not found")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise DiveError(f"{path}: cannot read metadata: {exc}") from exc
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DiveError(f"{path}: line {exc.lineno} column {exc.colno}: invalid JSON: "
                            f"{exc.msg}") from exc
        return cls.from_dict(obj, path)

    def save(self, path: str | Path) -> Path:
        """Write ``metadata.json`` (into *path* if it is a folder). Returns the file path."""
        path = Path(path)
        if path.is_dir():
            path = path / METADATA_NAME
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")
        return path


# --------------------------------------------------------------------------- frames


#: A frame batch of at least this many bytes gets an anonymous memory mapping of its own
#: (:func:`_stack_mapped`).
MAPPED_BATCH_BYTES = 1 << 20


def _stack_mapped(frames: list[np.ndarray]) -> np.ndarray:
    """``np.stack(frames)``, the same values, in an anonymous ``mmap`` of its own when the
    batch has at least :data:`MAPPED_BATCH_BYTES`: unmapped when the last reference goes,
    whatever malloc's thresholds. A batch is made by the decode thread and freed by the
    perception loop; from malloc's arenas, that cross-thread traffic fragmented them and
    the peak RSS rose in steps over a long dive (docs/batch.md, "Streaming"). Mapping the
    batches themselves keeps that away from malloc, which lets a batch run raise glibc's
    mmap threshold above XLA's per-call buffers (``BatchConfig.malloc_mmap_threshold_bytes``:
    at 128 KiB they were mmapped and page-faulted afresh on every call)."""
    import mmap

    first = frames[0]
    shape = (len(frames), *first.shape)
    nbytes = int(np.prod(shape)) * first.dtype.itemsize
    if nbytes < MAPPED_BATCH_BYTES:
        return np.stack(frames)
    out = np.frombuffer(mmap.mmap(-1, nbytes), dtype=first.dtype).reshape(shape)
    return np.stack(frames, out=out)


@dataclass(frozen=True, eq=False)
class FrameBatch:
    """A batch of consecutive frames from a dive.

    Attributes:
        times: (B,) float64, seconds from the start of the video (index / fps).
        frames: (B, H, W, 3) uint8 RGB; zeros where ``ok`` is False.
        index: (B,) int64 frame indices.
        ok: (B,) bool, False for a frame that could not be decoded.

    Unpacks as ``times, frames = batch``.
    """

    times: np.ndarray
    frames: np.ndarray
    index: np.ndarray
    ok: np.ndarray

    def __iter__(self):
        return iter((self.times, self.frames))

    def __len__(self) -> int:
        return int(self.index.shape[0])


def read_truth_csv(path: str | Path) -> np.ndarray:
    """Read a ground-truth CSV into a numpy structured array (one field per column).

    ``frame`` is int64; ``visible``, ``side_on``, ``fully_visible``, ``in_beam`` are bool;
    every other column float64 (empty cells → NaN).

    Raises:
        DiveError: unreadable file or a malformed row (the message gives the line).
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise DiveError(f"{path}: cannot read: {exc}") from exc
    if not rows:
        raise DiveError(f"{path}: line 1: empty file, expected a header")
    header = rows[0]
    dtype = [(name, np.int64 if name in _INT_COLUMNS else bool if name in _BOOL_COLUMNS
              else np.float64) for name in header]
    out = np.zeros(len(rows) - 1, dtype=dtype)
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise DiveError(f"{path}: line {line}: {len(row)} fields, header has {len(header)}")
        try:
            for name, cell in zip(header, row):
                if name in _INT_COLUMNS:
                    out[name][line - 2] = int(cell)
                elif name in _BOOL_COLUMNS:
                    out[name][line - 2] = cell.strip().lower() in ("1", "true")
                else:
                    out[name][line - 2] = float(cell) if cell.strip() else math.nan
        except ValueError as exc:
            raise DiveError(f"{path}: line {line}: {exc}") from exc
    return out


def frame_ranges(indices) -> str:
    """Frame indices as compact ranges: [3, 4, 5, 9] → "3-5, 9"."""
    idx = sorted(set(int(i) for i in indices))
    parts: list[str] = []
    start = prev = None
    for i in idx:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            parts.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = i
    if start is not None:
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
    return ", ".join(parts)


def write_frame_crc32(path: str | Path, crcs) -> Path:
    """Write per-frame checksums (the ``video_crc32`` file: one 8-hex-digit line per frame),
    atomically. Returns the path."""
    return atomic_write_text(Path(path), "".join(f"{int(c) & 0xFFFFFFFF:08x}\n" for c in crcs))


def read_frame_crc32(path: str | Path) -> np.ndarray:
    """Read a ``video_crc32`` file → (N,) uint32, frame i at [i].

    Raises:
        DiveError: unreadable file or a line that is not 8 hex digits (the message gives it).
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DiveError(f"{path}: cannot read the frame checksums: {exc}") from exc
    out = np.zeros(len(lines), np.uint32)
    for n, line in enumerate(lines):
        if len(line) != 8:
            raise DiveError(f"{path}: line {n + 1}: expected 8 hex digits, got {line!r}")
        try:
            out[n] = int(line, 16)
        except ValueError as exc:
            raise DiveError(f"{path}: line {n + 1}: expected 8 hex digits, got {line!r}") \
                from exc
    return out


def _count_csv_rows(path: Path) -> int:
    """Data rows of a CSV with a header line (blank lines not counted), without parsing."""
    with path.open("rb") as fh:
        return max(0, sum(1 for line in fh if line.strip()) - 1)


class Dive:
    """An opened dive folder. Use `open_dive`.

    Attributes:
        path: the dive folder.
        metadata: `DiveMetadata` (with ``sonar.time_offset_s`` replaced when
            ``sonar_offset_s`` was given).
        video_path: the video file.
        n_frames: the declared frame count (metadata, else the video container's).
        problems: strings describing what was found wrong: frame-count mismatches, frames
            that could not be decoded or decoded to other pixels than were written (appended
            while `frames` runs), an early end with the frames lost, sonar clock mismatches
            (`check_sonar_clock`).

    Also: `frames` (batches), `truth`, `sonar_truth`, `sonar_capture_path`, `sonar_pings`.
    """

    def __init__(self, path: str | Path, *, sonar_offset_s: float | None = None):
        path = Path(path)
        if path.is_file() and path.name == METADATA_NAME:
            path = path.parent
        if not path.exists():
            raise DiveError(f"{path}: not found (no such file or folder)")
        if path.is_file():
            raise DiveError(f"{path}: is a file, not a dive folder (a dive is a folder with a "
                            f"{METADATA_NAME}); for a plain video make one with "
                            "fishtrack.dive.create_dive_from_video")
        if not (path / METADATA_NAME).is_file():
            raise DiveError(f"{path}: not a recording: the folder has no {METADATA_NAME} "
                            "(for a plain video make one with "
                            "fishtrack.dive.create_dive_from_video)")
        self.path = path
        meta_file = path / METADATA_NAME
        self.metadata = DiveMetadata.load(meta_file)
        if sonar_offset_s is not None:
            offset = _number(sonar_offset_s, "sonar_offset_s (argument)", meta_file)
            self.metadata = _replace_sonar(self.metadata, {
                "time_offset_s": offset,
                "time_offset_source": "given when opening (sonar_offset_s=)"})
        meta = self.metadata
        self.video_path = (path / meta.video)
        if not self.video_path.is_file():
            raise DiveError(f"{meta_file}: key 'video': file {self.video_path} not found")
        for key, name in (("truth", meta.truth), ("sonar_truth", meta.sonar_truth),
                          ("sonar.capture", meta.sonar.get("capture")),
                          ("video_crc32", meta.video_crc32),
                          ("synthetic.masks", (meta.synthetic or {}).get("masks"))):
            if name is not None and (not isinstance(name, str) or not name):
                raise DiveError(f"{meta_file}: key '{key}' must be a file name or null, "
                                f"got {name!r}")
            if name is not None and not (path / name).is_file():
                raise DiveError(f"{meta_file}: key '{key}': file {path / name} not found")
        self.problems: list[str] = []
        self._reader = VideoReader(self.video_path)
        if self._reader.size != (meta.width, meta.height):
            raise DiveError(f"{meta_file}: keys 'width', 'height' say "
                            f"{meta.width}x{meta.height} but {self.video_path} is "
                            f"{self._reader.width}x{self._reader.height}")
        if meta.n_frames is not None:
            self.n_frames = meta.n_frames
            if self._reader.n_frames and self._reader.n_frames != meta.n_frames:
                self.problems.append(f"{meta_file}: key 'n_frames' is "
                                     f"{meta.n_frames} but the video declares "
                                     f"{self._reader.n_frames} frames")
        else:
            self.n_frames = self._reader.n_frames
        if self._reader.fps and abs(self._reader.fps - meta.fps) > 1e-3 * meta.fps:
            self.problems.append(f"{meta_file}: key 'fps' is {meta.fps} but the "
                                 f"video declares {self._reader.fps}; using {meta.fps}")
        if meta.truth is not None and self.n_frames:
            n_truth = _count_csv_rows(path / meta.truth)
            if n_truth < self.n_frames:
                raise DiveError(f"{meta_file}: key 'truth': {path / meta.truth} has "
                                f"{n_truth} rows but the video has {self.n_frames} frames: "
                                f"{self.n_frames - n_truth} frames "
                                f"({frame_ranges(range(n_truth, self.n_frames))}) lack truth")
        self._crc32: np.ndarray | None = None
        if meta.video_crc32 is not None:
            self._crc32 = read_frame_crc32(path / meta.video_crc32)
            if self.n_frames and len(self._crc32) != self.n_frames:
                raise DiveError(f"{meta_file}: key 'video_crc32': {path / meta.video_crc32} "
                                f"has {len(self._crc32)} checksums for {self.n_frames} frames")
        self._truth: np.ndarray | None = None
        self._sonar_truth: np.ndarray | None = None

    def __repr__(self) -> str:
        m = self.metadata
        return (f"Dive({str(self.path)!r}, {m.width}x{m.height} @ {m.fps:g} Hz, "
                f"{self.n_frames} frames)")

    def frames(self, batch_size: int = 16, start: int = 0, stop: int | None = None
               ) -> Iterator[FrameBatch]:
        """Stream the video as `FrameBatch`es of *batch_size* frames (the last may be short).

        Only one batch is held at a time. A frame that cannot be decoded comes as zeros with
        ``ok=False`` and a line in `problems`; a video that ends early just ends (a line in
        `problems` says so), earlier frames are delivered.

        Args:
            batch_size: frames per batch, >= 1.
            start: first frame index.
            stop: one past the last frame index; None = to the end.

        Raises:
            ValueError: batch_size < 1 or a bad range.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        meta = self.metadata
        shape = (meta.height, meta.width, 3)
        n_problems = len(self._reader.problems)

        def make(buf_frames, buf_index, buf_ok):
            index = np.asarray(buf_index, dtype=np.int64)
            return FrameBatch(times=index.astype(np.float64) / meta.fps,
                              frames=_stack_mapped(buf_frames) if buf_frames
                              else np.zeros((0, *shape), np.uint8),
                              index=index, ok=np.asarray(buf_ok, dtype=bool))

        buf_frames: list[np.ndarray] = []
        buf_index: list[int] = []
        buf_ok: list[bool] = []
        crc = self._crc32
        altered: list[int] = []
        last = start - 1
        try:
            for index, frame in self._reader.frames(start, stop):
                if frame is not None and crc is not None and index < len(crc) \
                        and frame_crc32(frame) != crc[index]:
                    altered.append(index)
                    frame = None
                last = index
                buf_index.append(index)
                buf_ok.append(frame is not None)
                buf_frames.append(frame if frame is not None else np.zeros(shape, np.uint8))
                if len(buf_index) == batch_size:
                    yield make(buf_frames, buf_index, buf_ok)
                    buf_frames, buf_index, buf_ok = [], [], []
            if buf_index:
                yield make(buf_frames, buf_index, buf_ok)
            end = self.n_frames if stop is None else min(stop, self.n_frames or stop)
            if last + 1 < end and not self._reader_reported_end(n_problems):
                self._add_problem(
                    f"{self.video_path}: frames {frame_ranges(range(last + 1, end))}: "
                    f"{end - last - 1} of {self.n_frames} declared frames missing, the video "
                    f"ended after frame {last} (truncated file, or a still image / shorter "
                    "video than the metadata says)")
        finally:
            # Reading the same stretch twice finds the same damage: report it once.
            for problem in self._reader.problems[n_problems:]:
                self._add_problem(problem)
            if altered:
                self._add_problem(
                    f"{self.video_path}: frames {frame_ranges(altered)} ({len(altered)} "
                    f"frames): decoded to other pixels than were written (CRC-32 mismatch "
                    f"against {self.metadata.video_crc32}; damaged video data); marked not ok")

    def _add_problem(self, problem: str) -> None:
        if problem not in self.problems:
            self.problems.append(problem)

    def _reader_reported_end(self, n_problems: int) -> bool:
        return any("video ends early" in p for p in self._reader.problems[n_problems:])

    @property
    def truth(self) -> np.ndarray | None:
        """Per-frame ground truth (structured array from truth.csv), or None when absent."""
        if self._truth is None and self.metadata.truth is not None:
            self._truth = read_truth_csv(self.path / self.metadata.truth)
        return self._truth

    @property
    def sonar_truth(self) -> np.ndarray | None:
        """Per-ping sonar ground truth (structured array), or None when absent."""
        if self._sonar_truth is None and self.metadata.sonar_truth is not None:
            self._sonar_truth = read_truth_csv(self.path / self.metadata.sonar_truth)
        return self._sonar_truth

    @property
    def sonar_capture_path(self) -> Path | None:
        """The sonar capture file, or None when the dive has none."""
        name = self.metadata.sonar.get("capture")
        return None if name is None else self.path / name

    def check_sonar_clock(self, pings=None) -> list[str]:
        """Compare the sonar pings' times with the video's span; report a mismatch.

        A ping stamped t on the sonar clock happened at video time t − ``time_offset_s``.
        When the pings' span (widened by `DiveBounds.clock_tolerance_s`) overlaps the video's
        (0 to n_frames / fps) by less than `DiveBounds.clock_min_overlap` of the shorter of
        the two, the clocks disagree (a capture longer or shorter than the video is fine); the
        problem line (also appended to `problems`) gives both spans and the
        ``sonar_offset_s`` of `open_dive` that would put the first ping at video time 0.
        A capture that cannot be read is reported, not raised (the sonar stage says more).

        Args:
            pings: the capture's pings (anything with ``time_s``); None reads them.

        Returns:
            The new problem lines (empty when the clocks agree or there is no sonar).
        """
        import warnings

        path = self.sonar_capture_path
        if path is None or not self.n_frames:
            return []
        if pings is None:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # damage is reported by the sonar stage
                    pings = self.sonar_pings()
            except (OSError, ValueError) as exc:
                line = f"{path}: sonar clock not checked, the capture is unreadable: {exc}"
                self._add_problem(line)
                return [line]
        times = np.array([float(p.time_s) for p in pings], np.float64)
        times = times[np.isfinite(times)]
        if times.size == 0:
            return []
        b = METADATA_BOUNDS
        offset = self.metadata.sonar_time_offset_s
        video_t = times - offset
        span = self.n_frames / self.metadata.fps
        lo, hi = float(video_t.min()), float(video_t.max())
        # Overlap of the two spans, widened by the tolerance, relative to the shorter one: a
        # capture longer than the video (or shorter) is fine as long as one lies in the other.
        tol = b.clock_tolerance_s
        overlap = max(0.0, min(hi + tol, span) - max(lo - tol, 0.0))
        shorter = max(min(span, hi - lo + 2 * tol), 1e-9)
        if overlap / shorter >= b.clock_min_overlap:
            return []
        what = ("the sonar pings do not overlap the video" if overlap == 0 else
                f"the sonar pings overlap only {overlap:.1f} s of a possible {shorter:.1f} s of "
                "the video")
        line = (f"{path}: {what}: the pings span video time {lo:.1f} to {hi:.1f} s, the video "
                f"0-{span:.1f} s, with sonar.time_offset_s = {offset:.3f} "
                f"({self.metadata.sonar.get('time_offset_source', 'metadata')}); "
                f"the sonar and video clocks disagree. If the capture starts with the video, "
                f"open it with sonar_offset_s={times.min():.3f}")
        self._add_problem(line)
        return [line]

    def sonar_pings(self):
        """The sonar capture's pings (`fishtrack.sonar.open_pings`), or None without one.

        Raises:
            DiveError: the metadata names a capture file that does not exist.
            ValueError: the capture is unreadable (the sonar reader names the file).
        """
        path = self.sonar_capture_path
        if path is None:
            return None
        if not path.is_file():
            raise DiveError(f"{self.path / METADATA_NAME}: key 'sonar.capture': file {path} "
                            "not found")
        from .sonar import open_pings

        return open_pings(path)


def open_dive(path: str | Path, *, sonar_offset_s: float | None = None,
              check_sonar_clock: bool = True) -> Dive:
    """Open a dive folder (or its ``metadata.json``), checking all of its metadata first.

    Args:
        path: the dive folder or its ``metadata.json``.
        sonar_offset_s: replaces the metadata's ``sonar.time_offset_s`` (the sonar clock's
            reading at video time 0, seconds) for this opening: for clocks found mismatched
            (`Dive.check_sonar_clock`). The file is not changed.
        check_sonar_clock: read the sonar capture's ping times now and put a line in
            ``problems`` when they do not overlap the video (`Dive.check_sonar_clock`).

    Raises:
        DiveError: a path that does not exist or is not a dive folder, missing or malformed
            metadata or a value outside `DiveBounds`, a file the metadata names that is missing,
            a truth file shorter than the video, a size mismatch between metadata and video.
        VideoError: the video cannot be opened or its first frame decoded.
    """
    dive = Dive(path, sonar_offset_s=sonar_offset_s)
    if check_sonar_clock:
        dive.check_sonar_clock()
    return dive


def _replace_sonar(meta: DiveMetadata, changes: Mapping[str, Any]) -> DiveMetadata:
    import dataclasses

    return dataclasses.replace(meta, sonar={**dict(meta.sonar), **changes})


def create_dive_from_video(
    video_path: str | Path,
    out_dir: str | Path,
    *,
    focal_px: float | None = None,
    hfov_deg: float | None = None,
    cx: float | None = None,
    cy: float | None = None,
    fps: float | None = None,
    camera_mounting: SensorMounting = DEFAULT_CAMERA_MOUNTING,
    sonar_mounting: SensorMounting = DEFAULT_SONAR_MOUNTING,
    fish: FishPrior = FishPrior(),
    sonar_capture: str | Path | None = None,
    sonar_time_offset_s: float | None = None,
    video_start_unix: float | None = None,
) -> Path:
    """Make a dive folder for an existing video: writes ``out_dir/metadata.json``.

    The video is not copied; the metadata refers to it by a path relative to *out_dir*
    (absolute when no relative path exists, e.g. another drive).

    Args:
        video_path: any video OpenCV can read.
        out_dir: the dive folder (created if needed).
        focal_px: k·f in pixels (eq. 5.8). If None, computed from *hfov_deg*; if both are
            None, a 60° horizontal field of view is assumed.
        hfov_deg: horizontal field of view in degrees, used when focal_px is None.
        cx, cy: principal point; default the image centre.
        fps: override the container's frame rate (required when it has none).
        camera_mounting, sonar_mounting, fish: see `DiveMetadata`.
        sonar_capture: a sonar capture file to refer to, or None.
        sonar_time_offset_s: ``sonar.time_offset_s``, the sonar clock at video time 0.
        video_start_unix: when the video started, POSIX seconds (the clock our recorder and
            SeaNet stamp pings with): the offset when ``sonar_time_offset_s`` is not given.
            With neither, a capture whose times are clock times (after 1973) gets the time
            of its first ping: the video is assumed to start with the sonar recording (and
            ``sonar.time_offset_source`` says so); one stamped from 0 gets 0.

    Returns:
        The dive folder path.

    Raises:
        VideoError: the video cannot be read. DiveError: no frame rate known.
    """
    video_path = Path(video_path)
    out_dir = Path(out_dir)
    reader = VideoReader(video_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    if focal_px is None:
        cam = (CameraIntrinsics.default(reader.width, reader.height) if hfov_deg is None
               else CameraIntrinsics.from_fov(reader.width, reader.height,
                                              math.radians(hfov_deg)))
        focal_px = cam.focal_px
    camera = CameraIntrinsics(reader.width, reader.height, float(focal_px),
                              (reader.width - 1) / 2.0 if cx is None else float(cx),
                              (reader.height - 1) / 2.0 if cy is None else float(cy))
    rate = fps if fps is not None else reader.fps
    if not rate or rate <= 0:
        raise DiveError(f"{video_path}: the video declares no frame rate; pass fps=")

    def rel(p: Path) -> str:
        try:
            return Path(os.path.relpath(p.resolve(), out_dir.resolve())).as_posix()
        except ValueError:
            return str(p.resolve())

    sonar: dict[str, Any] = {"capture": None if sonar_capture is None else rel(Path(sonar_capture))}
    if sonar_time_offset_s is not None:
        sonar["time_offset_s"] = float(sonar_time_offset_s)
        sonar["time_offset_source"] = "given"
    elif video_start_unix is not None:
        sonar["time_offset_s"] = float(video_start_unix)
        sonar["time_offset_source"] = "video start time given (POSIX s)"
    elif sonar_capture is not None:
        sonar.update(_offset_from_capture(Path(sonar_capture)))
    if "time_offset_s" in sonar:
        _number(sonar["time_offset_s"], "sonar.time_offset_s", out_dir / METADATA_NAME)
    meta = DiveMetadata(video=rel(video_path), camera=camera, fps=float(rate),
                        n_frames=reader.n_frames or None, camera_mounting=camera_mounting,
                        sonar_mounting=sonar_mounting, fish=fish, sonar=sonar)
    # The checks of opening (fps, principal point bounds), now: a container's odd frame rate
    # is named here, with what to pass, rather than when the dive is first opened.
    try:
        DiveMetadata.from_dict(meta.to_dict(), out_dir / METADATA_NAME)
    except DiveError as exc:
        raise DiveError(f"{video_path}: {exc} (pass fps=, cx=, cy= or focal_px= to override)") \
            from exc
    meta.save(out_dir / METADATA_NAME)
    return out_dir


#: Times above this (seconds; 1973-03-03 as POSIX time) are clock readings, not seconds since a
#: recording's start: no recording lasts 3 years.
_CLOCK_TIME_MIN_S = 1e8


def _offset_from_capture(path: Path) -> dict[str, Any]:
    """``sonar.time_offset_s`` guessed from a capture: its first ping's time when that is a
    clock time (the video assumed to start with the sonar recording), else 0."""
    import warnings

    from .sonar import open_pings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damage is reported when the dive is used
        pings = open_pings(path)
    t0 = min((p.time_s for p in pings if math.isfinite(p.time_s)), default=0.0)
    if t0 > _CLOCK_TIME_MIN_S:
        return {"time_offset_s": float(t0),
                "time_offset_source": "assumed: the video starts with the capture's first ping"}
    return {"time_offset_s": 0.0, "time_offset_source": "capture stamped from 0 (video time)"}
