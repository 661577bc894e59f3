"""Streaming video I/O at the edge of the library: OpenCV in, RGB uint8 frames out.

`VideoReader` decodes one frame at a time with ``cv2.VideoCapture`` (never the whole video),
converts OpenCV's BGR to RGB, and survives damaged files: a frame that cannot be decoded in
the middle is reported by index and reading goes on where OpenCV can resynchronise, also in
containers that declare no frame count; a file that ends early (truncated) delivers the frames
before the damage and records a problem. A seek that lands on the wrong frame (OpenCV's seek
stops short at a damaged frame) is detected from the timestamps and corrected.
A damaged frame that FFmpeg conceals (returns without an error, e.g. after an FFV1 slice
CRC mismatch) cannot be told apart by any OpenCV reader and comes through as decoded here;
a dive that stores per-frame checksums (``video_crc32``, `fishtrack.dive`) finds it.
`VideoWriter` writes RGB uint8 frames losslessly when the OpenCV build can, because the
synthetic dives are low-contrast and a lossy codec visibly damages them: HuffYUV (``HFYU``,
intra-only by nature), else FFV1. HuffYUV decodes ~4.5× and encodes ~10× faster than FFV1
(320×240, one core: 1.5–1.7 against 6.9–8.0 CPU-ms a frame to decode, 0.6 against 6.5 to
encode) for files ~30 % larger; at 5× real time a 30 Hz dive leaves 6.7 ms of the machine
per frame, so FFV1's decode alone would take most of a core. OpenCV's FFmpeg writer crops
an odd width or height to even without an error, whatever the codec (checked by decoding),
so the lossless containers refuse odd sides. FFV1 is written with a group of pictures of 1 (every frame a key frame):
FFV1 otherwise carries its entropy coder's state from frame to frame until the next key
frame (FFmpeg's default: every 12), so one damaged byte altered up to 12 frames. The writer also keeps the CRC-32 of every frame it
writes (`VideoWriter.frame_crc32`), which a dive stores so that damage FFmpeg conceals can be
found on read (`frame_crc32`, `fishtrack.dive`).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

__all__ = ["VideoError", "VideoReader", "VideoWriter", "frame_crc32"]

#: After a failed read, how many further reads to try before deciding the video has ended.
#: FFmpeg resynchronises at the next intact cluster after one failed read in our tests.
MAX_RECOVERY_READS = 3

#: Codecs tried in order by `VideoWriter` (fourcc, is it lossless). HuffYUV is lossless and
#: intra-only by nature; FFV1 is lossless and, written with `_INTRA_ONLY_PARAMS`, intra-only
#: (exact seeking, damage confined to its frame); MJPG (intra-only by nature) is the
#: fallback every OpenCV build writes.
_CODECS_BY_SUFFIX = {
    ".mkv": (("HFYU", True), ("FFV1", True), ("MJPG", False)),
    ".avi": (("HFYU", True), ("FFV1", True), ("MJPG", False)),
    ".mp4": (("mp4v", False),),
}

#: Suffixes whose frames must come back exactly, so odd sides (which OpenCV crops) are refused.
_EXACT_SUFFIXES = frozenset({".mkv", ".avi"})

#: Writer parameters per fourcc. FFV1: a group of pictures of 1, so every frame is a key
#: frame and resets the range coder (FFmpeg's default GOP of 12 let damage spread 12 frames).
_INTRA_ONLY_PARAMS = {"FFV1": [cv2.VIDEOWRITER_PROP_GOP_SIZE, 1]}

#: JPEG quality (0–100) used when falling back to MJPG.
MJPG_QUALITY = 100


class VideoError(ValueError):
    """A video file cannot be opened or decoded. The message names the file and frame."""


def frame_crc32(frame: np.ndarray) -> int:
    """CRC-32 (zlib) of a frame's bytes: (H, W, 3) uint8 RGB in C order, as `VideoWriter`
    records and `fishtrack.dive` checks. zlib reads the contiguous array's buffer in place (a
    ``tobytes`` copy of every decoded frame cost as much as the checksum itself)."""
    return zlib.crc32(np.ascontiguousarray(frame, dtype=np.uint8).reshape(-1)) & 0xFFFFFFFF


class VideoReader:
    """Stream frames of a video file, one at a time, as RGB uint8 arrays.

    Args:
        path: a video file any OpenCV (FFmpeg) build can read.

    Attributes:
        path: the file.
        width, height: frame size in pixels.
        fps: frames per second as stored in the container (0.0 if the container has none).
        n_frames: the frame count the container declares (may be 0 or wrong for some
            containers; a damaged file can deliver fewer).
        problems: strings describing undecodable frames or early ends met while reading.

    Raises:
        VideoError: the file is missing, OpenCV cannot open it, or its first frame cannot
            be decoded.

    Example:
        >>> reader = VideoReader("dive/video.mkv")          # doctest: +SKIP
        >>> for index, frame in reader.frames():            # doctest: +SKIP
        ...     print(index, None if frame is None else frame.shape)
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.problems: list[str] = []
        if not self.path.is_file():
            raise VideoError(f"{self.path}: no such video file")
        cap = self._open()
        try:
            self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            self.fps = fps if math.isfinite(fps) and fps > 0 else 0.0
            count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self.n_frames = int(count) if math.isfinite(count) and count > 0 else 0
            ok, frame = cap.read()
            if not ok or frame is None:
                raise VideoError(f"{self.path}: frame 0: cannot decode the first frame "
                                 "(damaged or unsupported video)")
            # Containers may start their clock above zero (edit lists, stream offsets).
            t0 = cap.get(cv2.CAP_PROP_POS_MSEC)
            self._t0_ms = float(t0) if math.isfinite(t0) else 0.0
            if self.width <= 0 or self.height <= 0:
                self.height, self.width = frame.shape[:2]
        finally:
            cap.release()

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise VideoError(f"{self.path}: OpenCV cannot open this file as a video "
                             "(not a video, or a codec this OpenCV build lacks)")
        return cap

    def _stamp_index(self, cap: cv2.VideoCapture) -> int | None:
        """Index of the frame just read, from its presentation timestamp; None without one.

        After a damaged stretch FFmpeg skips frames, and OpenCV's frame counter then drifts;
        the presentation timestamp does not.
        """
        if self.fps <= 0:
            return None
        msec = cap.get(cv2.CAP_PROP_POS_MSEC)
        if not math.isfinite(msec):
            return None
        return int(round((msec - self._t0_ms) * self.fps / 1000.0))

    def _index_of(self, cap: cv2.VideoCapture, expected: int) -> int:
        """Index of the frame just read: its timestamp's, or *expected* without a usable one."""
        index = self._stamp_index(cap)
        # A timestamp behind the counter means the container has no usable timestamps.
        return index if index is not None and index >= expected else expected

    def _seek(self, start: int) -> tuple[cv2.VideoCapture, int, np.ndarray | None]:
        """Open the video positioned for reading frame *start*.

        OpenCV's seek decodes forward from up to 16 frames before the target and counts the
        frames it decodes, so a damaged frame in that window makes it stop short (seen with
        MJPG), and a container without a frame count makes it go to frame 0; the timestamp
        of the frame it lands on tells. Landing early is fixed by reading on;
        landing late, on a failed read or without timestamps, by decoding from frame 0.

        Returns:
            (capture, index of the next frame it delivers, that frame already read as BGR or
            None when nothing was read yet).
        """
        cap = self._open()
        if self.fps > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            ok, bgr = cap.read()
            landed = self._stamp_index(cap) if ok and bgr is not None else None
            # Landing on frame 0 may also mean timestamps that do not count frames.
            if landed is not None and 0 < landed <= start:
                return cap, landed, bgr
            cap.release()
            cap = self._open()
        return cap, 0, None

    def frames(self, start: int = 0, stop: int | None = None
               ) -> Iterator[tuple[int, np.ndarray | None]]:
        """Yield ``(index, frame)`` for the frames ``start <= index < stop``, in order.

        ``frame`` is (H, W, 3) uint8 RGB, or None for a frame in the middle of the video that
        could not be decoded (its index is also appended to ``problems``). When the video ends
        early (a truncated file) the iteration simply stops there, with a problem recorded.
        A container that declares no frame count (``n_frames == 0``) cannot tell a truncation
        or a damaged last frame from the end, so there the iteration just stops.

        A ``start > 0`` seeks, and a seek that lands on the wrong frame is corrected (by
        reading on, or by decoding from frame 0 and discarding), so every frame comes under
        its own index.

        Args:
            start: first frame index, >= 0.
            stop: one past the last index; None reads to the end.

        Raises:
            ValueError: start < 0 or stop < start.
        """
        if start < 0 or (stop is not None and stop < start):
            raise ValueError(f"bad frame range start={start}, stop={stop}")
        if start > 0:
            cap, next_index, pending = self._seek(start)
        else:
            cap, next_index, pending = self._open(), 0, None
        try:
            failures = 0
            while stop is None or next_index < stop:
                if pending is not None:
                    ok, bgr, pending = True, pending, None
                else:
                    ok, bgr = cap.read()
                if not ok or bgr is None:
                    # A damaged frame fails one read and the next one resumes after it; only
                    # several failures in a row mean the end. Retry also when the declared
                    # count is 0 (unknown) or already reached (it may be wrong).
                    failures += 1
                    if failures <= MAX_RECOVERY_READS:
                        continue
                    if next_index < self.n_frames:
                        self.problems.append(
                            f"{self.path}: frame {next_index}: video ends early, frames "
                            f"{next_index}-{self.n_frames - 1} "
                            f"({self.n_frames - next_index} of {self.n_frames} declared frames) "
                            "could not be read (truncated or damaged file)")
                    return
                index = self._index_of(cap, next_index)
                if index > next_index:
                    # Frames [next_index, index) were never delivered: report the part the
                    # caller asked for.
                    lo = max(next_index, start)
                    hi = index if stop is None else min(index, stop)
                    if lo < hi:
                        which = f"frame {lo}" if hi - lo == 1 else f"frames {lo}-{hi - 1}"
                        self.problems.append(
                            f"{self.path}: {which}: could not be decoded (damaged stretch), "
                            "reading resumed after it")
                        for lost in range(lo, hi):
                            yield lost, None
                    if stop is not None and index >= stop:
                        return
                elif failures and index >= start:
                    # Reads failed yet no frame is missing by the timestamps; without
                    # timestamps the indices from here on may be too low.
                    self.problems.append(
                        f"{self.path}: frame {index}: {failures} read(s) failed just before "
                        "this frame (damaged data), reading resumed"
                        + ("" if self.fps > 0 else "; the container has no timestamps, so "
                           "this and later frames may carry too low an index"))
                failures = 0
                next_index = index + 1
                if index < start:
                    continue  # still decoding up to `start` after a seek fell short
                if bgr.shape[:2] != (self.height, self.width) or bgr.ndim != 3:
                    self.problems.append(f"{self.path}: frame {index}: decoded with shape "
                                         f"{bgr.shape}, expected ({self.height}, "
                                         f"{self.width}, 3); frame dropped")
                    yield index, None
                else:
                    yield index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()

    def __iter__(self) -> Iterator[np.ndarray | None]:
        """Iterate over frames (RGB uint8, or None where undecodable)."""
        for _, frame in self.frames():
            yield frame


class VideoWriter:
    """Write RGB uint8 frames to a video file, losslessly when the OpenCV build allows.

    The codec is chosen from the file suffix: ``.mkv`` / ``.avi`` try HuffYUV (lossless,
    fast to decode), then FFV1 (lossless), and fall back to MJPG at quality 100; ``.mp4``
    uses mp4v (lossy). ``fourcc`` and ``lossless`` tell which. All three are written
    intra-only (every frame a key frame). OpenCV's FFmpeg writer crops an odd width or
    height by one pixel: ``.mkv`` / ``.avi`` refuse odd sides, ``.mp4`` is cropped. ``frame_crc32`` lists
    the `frame_crc32` of each RGB frame written (a gray frame as its RGB expansion); they
    match the decoded frames only when ``lossless``.

    Args:
        path: output file; its folder must exist.
        fps: frames per second, > 0.
        size: (width, height) in pixels.
        checksums: keep ``frame_crc32`` (a dive's ``video_crc32.txt``); False skips the
            CRC of every frame where nobody reads it (an annotated video: 2 ms a frame).

    Raises:
        VideoError: no codec could be opened for this file, or odd sides for ``.mkv`` /
            ``.avi``.

    Example:
        >>> with VideoWriter("out.mkv", 30.0, (320, 240)) as w:   # doctest: +SKIP
        ...     w.write(np.zeros((240, 320, 3), np.uint8))
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int], *,
                 checksums: bool = True):
        self.path = Path(path)
        self.checksums = bool(checksums)
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1]))
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        if self.size[0] <= 0 or self.size[1] <= 0:
            raise ValueError(f"size must be positive (width, height), got {size}")
        self.n_written = 0
        self.frame_crc32: list[int] = []
        suffix = self.path.suffix.lower()
        if suffix in _EXACT_SUFFIXES and (self.size[0] % 2 or self.size[1] % 2):
            raise VideoError(f"{self.path}: frame size {self.size[0]}x{self.size[1]} has an odd "
                             "side, which OpenCV's video writers crop without an error; "
                             "a lossless video needs an even width and height")
        codecs = _CODECS_BY_SUFFIX.get(suffix, (("MJPG", False),))
        self._writer = None
        for fourcc, lossless in codecs:
            params = _INTRA_ONLY_PARAMS.get(fourcc)
            if params:
                writer = cv2.VideoWriter(str(self.path), cv2.CAP_FFMPEG,
                                         cv2.VideoWriter_fourcc(*fourcc), self.fps, self.size,
                                         params)
            else:
                writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc),
                                         self.fps, self.size)
            if writer.isOpened():
                if not lossless:
                    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, MJPG_QUALITY)
                self._writer, self.fourcc, self.lossless = writer, fourcc, lossless
                break
            writer.release()
        if self._writer is None:
            raise VideoError(f"{self.path}: OpenCV could not open a video writer "
                             f"(tried {[c for c, _ in codecs]})")

    def write(self, frame: np.ndarray, *, bgr: bool = False) -> None:
        """Append one frame: (H, W, 3) RGB or (H, W) gray, uint8; ``bgr=True``: (H, W, 3)
        already in OpenCV's BGR order (no conversion; not with ``checksums``).

        Raises:
            ValueError: wrong shape or dtype, or the writer is closed.
        """
        self._append(self._prepare(frame, bgr=bgr))

    def _prepare(self, frame: np.ndarray, index: int | None = None, *,
                 bgr: bool = False) -> np.ndarray:
        """Check one frame and convert it to the encoder's BGR (its CRC kept when asked);
        :meth:`_append` encodes it. Split so :class:`BackgroundVideoWriter` can check in the
        caller's thread and encode in its own."""
        if self._writer is None:
            raise ValueError(f"{self.path}: writer is closed")
        k = self.n_written if index is None else index  # the frame's number, for messages
        frame = np.asarray(frame)
        w, h = self.size
        if frame.dtype != np.uint8:
            raise ValueError(f"{self.path}: frame {k}: expected uint8, "
                             f"got {frame.dtype}")
        if bgr:
            if self.checksums:
                raise ValueError(f"{self.path}: BGR frames are written only without checksums")
            if frame.shape != (h, w, 3):
                raise ValueError(f"{self.path}: frame {k}: expected BGR shape ({h}, {w}, 3), "
                                 f"got {frame.shape}")
            return np.ascontiguousarray(frame)
        if frame.shape == (h, w):
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
        if frame.shape == (h, w, 3):
            bgr = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR)
        else:
            raise ValueError(f"{self.path}: frame {k}: expected shape "
                             f"({h}, {w}, 3) or ({h}, {w}), got {frame.shape}")
        if self.checksums:
            self.frame_crc32.append(frame_crc32(frame))
        return bgr

    def _append(self, bgr: np.ndarray) -> None:
        if self._writer is None:
            raise ValueError(f"{self.path}: writer is closed")
        self._writer.write(bgr)
        self.n_written += 1

    def close(self) -> None:
        """Finish the file. Safe to call twice."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class BackgroundVideoWriter:
    """A :class:`VideoWriter` whose encoding runs in a thread of its own.

    :meth:`write` checks and converts the frame in the caller's thread (a bad frame raises
    there, as with :class:`VideoWriter`) and queues it; one thread encodes the queued frames
    in order, so the file holds the same frames as a plain :class:`VideoWriter` given the same
    calls. OpenCV's encoder releases the GIL, so the caller's drawing (or decoding) of the
    next frames overlaps the encoding. The queue holds at most ``depth`` frames (bounded
    memory). An error in the encoding thread is raised as :class:`VideoError` naming the file
    and the frame, at the next :meth:`write` or at :meth:`close`; :meth:`close` returns only
    when every frame is encoded and the file is finished.

    Args:
        writer: an open :class:`VideoWriter` (this object closes it).
        depth: frames queued at most.
        name: the file named in messages (default the writer's path; the final name when
            the writer writes a temporary file, as under :func:`fishtrack.atomic.atomic_path`).
    """

    def __init__(self, writer: VideoWriter, depth: int = 8, *, name: str | Path | None = None):
        import queue
        import threading

        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.writer = writer
        self.path = writer.path
        self.name = str(writer.path if name is None else name)
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._failed_at: int | None = None
        self._queued = 0
        self._closed = False
        self._thread = threading.Thread(target=self._encode, name="fishtrack-encode",
                                        daemon=True)
        self._thread.start()

    def _encode(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue  # drain: the caller learns of the failure and stops
            try:
                self.writer._append(item)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                self._error, self._failed_at = exc, self.writer.n_written

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise VideoError(f"{self.name}: encoding frame {self._failed_at} failed: "
                             f"{self._error}") from self._error

    @property
    def n_written(self) -> int:
        """Frames encoded so far (all of them once :meth:`close` returned)."""
        return self.writer.n_written

    def write(self, frame: np.ndarray, *, bgr: bool = False) -> None:
        """Queue one frame (checked and converted now, encoded in the thread); the frame
        must not be changed after (a BGR frame is queued as it is, not copied).

        Raises:
            ValueError: wrong shape or dtype, or the writer is closed.
            VideoError: an earlier frame failed to encode.
        """
        if self._closed:
            raise ValueError(f"{self.name}: writer is closed")
        self._raise_if_failed()
        self._queue.put(self.writer._prepare(frame, self._queued, bgr=bgr))
        self._queued += 1

    def close(self) -> None:
        """Encode what is queued, finish the file, and raise any encoding error. Safe to
        call twice."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._thread.join()
            self.writer.close()
        self._raise_if_failed()

    def __enter__(self) -> "BackgroundVideoWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # the caller's error wins; still stop the thread and release the file
            self.close()
        except VideoError:
            pass
