"""Scoring a single-object tracker against checked truth: boxes, visibility, lost frames.

Any tracker with OpenCV's shape — ``init(frame, box)`` and ``update(frame) -> (ok, box)``, boxes
``(x, y, w, h)`` in pixels — runs through :func:`evaluate_tracker` over a sequence of frames with
a true box and a visibility flag per frame (:class:`TruthTrack`, read from a fixture CSV by
:func:`read_truth_csv`). Started from the true box at a start frame, it is scored on the frames
after it (:class:`TrackingScore`):

* ``centre_inside_rate``: over the frames where the fish is visible, the share where ``ok`` is
  true and the tracker's box centre lies inside the true box (``x0 <= cx <= x1``, same in y);
* ``lost_reported_rate``: over the frames where the fish is out of view, the share where the
  tracker says ``ok=False`` (NaN where the sequence has no such frame);
* ``mean_iou``: mean intersection over union with the true box over the visible frames, a frame
  with ``ok=False`` counting 0;
* ``frames_to_first_loss``: frames after the start frame until the first visible frame where the
  tracker is not on the fish (``ok`` false or centre outside); ``None`` when it never is;
* ``fps``: ``update`` calls per second of wall-clock time (frame decoding excluded);
* ``cpu_fps``: ``update`` calls per second of the process's CPU time (all its threads): on a
  shared, loaded machine the wall clock counts the others' work too, the CPU time does not
  (a multi-threaded tracker is charged for every thread, so this never flatters it).

Boxes in the truth are corners ``x0, y0, x1, y1`` (floats, as the detector gives them); the
tracker gets ``(x, y, w, h)`` rounded to whole pixels, because OpenCV's trackers take an integer
``Rect``. :class:`VideoFrames` reads a clip with ``cv2.VideoCapture`` in the colour order a
tracker wants (``"bgr"`` as OpenCV's own trackers, ``"rgb"`` as fishtrack's, or ``"gray"``).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
import time
from typing import Any, Iterable, Iterator, Protocol

import numpy as np

__all__ = [
    "TrackerLike",
    "TrackingRun",
    "TrackingScore",
    "TruthTrack",
    "VideoFrames",
    "box_iou",
    "centre_inside",
    "evaluate_tracker",
    "read_truth_csv",
    "score_outputs",
]

TRUTH_COLUMNS = ("track_id", "frame", "visible", "x0", "y0", "x1", "y1", "source")
TRUTH_SOURCES = ("detector", "interpolated", "hand")
COLORS = ("bgr", "rgb", "gray")


class TrackerLike(Protocol):
    """OpenCV's single-object tracker shape (``cv2.TrackerMIL``, ``fishtrack.SiftTracker``)."""

    def init(self, frame: np.ndarray, box: tuple[int, int, int, int]) -> Any: ...

    def update(self, frame: np.ndarray) -> tuple[bool, Any]: ...


@dataclasses.dataclass(frozen=True)
class TruthTrack:
    """One fish's checked track: a row per consecutive frame.

    Attributes:
        track_id: the fish.
        frames: (N,) int, consecutive frame numbers.
        visible: (N,) bool, fish in view.
        boxes: (N, 4) float ``x0, y0, x1, y1``; NaN where not visible.
        sources: (N,) str, ``detector`` | ``interpolated`` | ``hand``.
    """

    track_id: int
    frames: np.ndarray
    visible: np.ndarray
    boxes: np.ndarray
    sources: np.ndarray

    def index_of(self, frame: int) -> int:
        i = int(frame) - int(self.frames[0])
        if not 0 <= i < len(self.frames):
            raise ValueError(f"track {self.track_id}: frame {frame} outside its frames "
                             f"{int(self.frames[0])}-{int(self.frames[-1])}")
        return i

    def first_visible_frame(self) -> int:
        return int(self.frames[np.flatnonzero(self.visible)[0]])


def read_truth_csv(path: str | pathlib.Path) -> dict[int, TruthTrack]:
    """Read a checked-track CSV (``tests/fixtures/README.md`` describes the columns).

    Raises:
        ValueError: naming the file and line, for a missing column, an unparsable value, a
            visible row without a box (or an empty box), a hidden row with one, an unknown
            source, or a track whose frames are not consecutive.
    """
    path = pathlib.Path(path)
    rows: dict[int, list[tuple[int, bool, tuple[float, ...], str]]] = {}
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in TRUTH_COLUMNS if c not in (reader.fieldnames or ())]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}; expected {list(TRUTH_COLUMNS)}")
        for line_no, rec in enumerate(reader, start=2):
            where = f"{path}: line {line_no}"
            try:
                tid, frame = int(rec["track_id"]), int(rec["frame"])
                vis_text = rec["visible"].strip()
                if vis_text not in ("0", "1"):
                    raise ValueError(f"visible must be 0 or 1, got {vis_text!r}")
                visible = vis_text == "1"
                coords = [rec[k].strip() for k in ("x0", "y0", "x1", "y1")]
                if visible:
                    box = tuple(float(c) for c in coords)
                    if not all(map(math.isfinite, box)):
                        raise ValueError(f"box {box} is not finite")
                    if not (box[2] > box[0] and box[3] > box[1]):
                        raise ValueError(f"empty box {box} in a visible row")
                else:
                    if any(coords):
                        raise ValueError(f"a row with visible 0 has a box {coords}")
                    box = (math.nan,) * 4
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}: {exc}") from exc
            source = rec["source"].strip()
            if source not in TRUTH_SOURCES:
                raise ValueError(f"{where}: source {source!r} not one of {TRUTH_SOURCES}")
            track = rows.setdefault(tid, [])
            if track and frame != track[-1][0] + 1:
                raise ValueError(f"{where}: track {tid} jumps from frame {track[-1][0]} to "
                                 f"{frame}; a track has one row per consecutive frame")
            track.append((frame, visible, box, source))
    tracks = {}
    for tid, rs in rows.items():
        tracks[tid] = TruthTrack(
            track_id=tid,
            frames=np.array([r[0] for r in rs], dtype=np.int64),
            visible=np.array([r[1] for r in rs], dtype=bool),
            boxes=np.array([r[2] for r in rs], dtype=np.float64),
            sources=np.array([r[3] for r in rs]),
        )
    if not tracks:
        raise ValueError(f"{path}: no track rows")
    return tracks


# ----------------------------------------------------------------------------- geometry
def xywh_to_corners(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64)
    return np.concatenate([boxes[..., :2], boxes[..., :2] + boxes[..., 2:]], axis=-1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Element-wise IoU of corner boxes ``(..., 4)``; 0 where either is NaN or empty."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = np.clip(a[..., 2] - a[..., 0], 0, None) * np.clip(a[..., 3] - a[..., 1], 0, None)
    area_b = np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)
    union = area_a + area_b - inter
    ok = np.isfinite(inter) & np.isfinite(union) & (union > 0)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def centre_inside(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Whether each predicted corner box's centre lies inside the true box (edges included)."""
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    cx = (pred[..., 0] + pred[..., 2]) / 2
    cy = (pred[..., 1] + pred[..., 3]) / 2
    with np.errstate(invalid="ignore"):
        return ((truth[..., 0] <= cx) & (cx <= truth[..., 2])
                & (truth[..., 1] <= cy) & (cy <= truth[..., 3]))


# ----------------------------------------------------------------------------- scoring
@dataclasses.dataclass(frozen=True)
class TrackingScore:
    """Scores of one run (see the module docstring for each definition)."""

    start_frame: int
    frames: int                  # frames scored (after the start frame)
    visible_frames: int
    hidden_frames: int
    centre_inside_rate: float
    lost_reported_rate: float    # NaN where hidden_frames == 0
    mean_iou: float
    frames_to_first_loss: int | None
    fps: float
    cpu_fps: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


@dataclasses.dataclass(frozen=True)
class TrackingRun:
    """A run's score and what the tracker said on each scored frame."""

    score: TrackingScore
    frames: np.ndarray       # (M,) frame numbers scored
    ok: np.ndarray           # (M,) bool
    boxes: np.ndarray        # (M, 4) corner boxes; NaN where ok is false
    init_ok: bool


def score_outputs(truth: TruthTrack, frames: np.ndarray, ok: np.ndarray, boxes: np.ndarray, *,
                  start_frame: int, fps: float = math.nan, cpu_fps: float = math.nan) -> TrackingScore:
    """Score a tracker's outputs on ``frames`` (after ``start_frame``) against ``truth``.

    Args:
        truth: the checked track.
        frames: (M,) frame numbers, each in the truth track.
        ok: (M,) bool, the tracker's success flags.
        boxes: (M, 4) corner boxes ``x0, y0, x1, y1`` (ignored where ``ok`` is false).
        start_frame: the frame the tracker was started on.
        fps: update calls per second, recorded as is.
        cpu_fps: update calls per CPU-second, recorded as is.
    """
    frames = np.asarray(frames, dtype=np.int64)
    ok = np.asarray(ok, dtype=bool)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(len(frames), 4)
    if ok.shape != frames.shape:
        raise ValueError(f"track {truth.track_id}: {len(ok)} ok flags for {len(frames)} frames")
    idx = frames - truth.frames[0]
    if len(idx) and (idx.min() < 0 or idx.max() >= len(truth.frames)):
        raise ValueError(f"track {truth.track_id}: scored frames {frames.min()}-{frames.max()} "
                         f"outside the truth's {truth.frames[0]}-{truth.frames[-1]}")
    vis = truth.visible[idx]
    tbox = truth.boxes[idx]
    on_fish = ok & centre_inside(boxes, tbox) & vis
    iou = np.where(ok & vis, box_iou(boxes, tbox), 0.0)
    n_vis, n_hid = int(vis.sum()), int((~vis).sum())
    failed = vis & ~on_fish
    first = int(frames[np.flatnonzero(failed)[0]] - start_frame) if failed.any() else None
    return TrackingScore(
        start_frame=int(start_frame),
        frames=len(frames),
        visible_frames=n_vis,
        hidden_frames=n_hid,
        centre_inside_rate=float(on_fish.sum() / n_vis) if n_vis else math.nan,
        lost_reported_rate=float((~ok & ~vis).sum() / n_hid) if n_hid else math.nan,
        mean_iou=float(iou[vis].mean()) if n_vis else math.nan,
        frames_to_first_loss=first,
        fps=float(fps),
        cpu_fps=float(cpu_fps),
    )


def _init_box(corners: np.ndarray) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = (int(round(float(v))) for v in corners)
    return (x0, y0, x1 - x0, y1 - y0)


def evaluate_tracker(tracker: TrackerLike, frames: Iterable[tuple[int, np.ndarray]],
                     truth: TruthTrack, *, start_frame: int | None = None,
                     stop_frame: int | None = None) -> TrackingRun:
    """Run *tracker* over ``frames`` from ``start_frame`` and score it against *truth*.

    Args:
        tracker: OpenCV-shaped tracker, fresh (``init`` is called here).
        frames: ``(frame_number, image)`` pairs in increasing order, covering at least
            ``start_frame..stop_frame`` (others are skipped), already in the tracker's colour order.
        truth: the checked track.
        start_frame: frame to start on (default: the track's first visible frame); the fish
            must be visible there. The tracker gets the true box, rounded to whole pixels.
        stop_frame: last frame scored (default: the track's last frame).

    Raises:
        ValueError: the start frame is hidden or outside the track, or ``frames`` ends or
            skips a frame before ``stop_frame``.
    """
    start = truth.first_visible_frame() if start_frame is None else int(start_frame)
    stop = int(truth.frames[-1]) if stop_frame is None else int(stop_frame)
    i0 = truth.index_of(start)
    truth.index_of(stop)
    if stop <= start:
        raise ValueError(f"track {truth.track_id}: stop frame {stop} not after start {start}")
    if not truth.visible[i0]:
        raise ValueError(f"track {truth.track_id}: the fish is not visible at start frame {start}")
    out_frames, out_ok, out_boxes = [], [], []
    elapsed = cpu = 0.0
    init_ok = None
    expected = start
    for number, image in frames:
        number = int(number)
        if number < start:
            continue
        if number != expected:
            raise ValueError(f"track {truth.track_id}: frame source gave frame {number} where "
                             f"{expected} was expected")
        if number == start:
            result = tracker.init(image, _init_box(truth.boxes[i0]))
            # OpenCV >= 4.5 returns None from init; fishtrack returns a bool
            init_ok = True if result is None else bool(result)
        else:
            t0, c0 = time.perf_counter(), time.process_time()
            ok, box = tracker.update(image)
            elapsed += time.perf_counter() - t0
            cpu += time.process_time() - c0
            ok = bool(ok)
            out_frames.append(number)
            out_ok.append(ok)
            out_boxes.append(xywh_to_corners(np.asarray(box, dtype=np.float64).reshape(4))
                             if ok else np.full(4, np.nan))
        expected += 1
        if number == stop:
            break
    if expected != stop + 1:
        raise ValueError(f"track {truth.track_id}: frame source ended at frame {expected - 1}, "
                         f"before stop frame {stop}")
    n = len(out_frames)
    fps = n / elapsed if elapsed > 0 else math.inf
    cpu_fps = n / cpu if cpu > 0 else math.inf
    score = score_outputs(truth, np.array(out_frames), np.array(out_ok, dtype=bool),
                          np.array(out_boxes).reshape(n, 4), start_frame=start, fps=fps, cpu_fps=cpu_fps)
    return TrackingRun(score=score, frames=np.array(out_frames, dtype=np.int64),
                       ok=np.array(out_ok, dtype=bool), boxes=np.array(out_boxes).reshape(n, 4),
                       init_ok=bool(init_ok))


# ----------------------------------------------------------------------------- frames
class VideoFrames:
    """Frames of a video file through ``cv2.VideoCapture``, in the colour order a tracker wants.

    Args:
        path: any video OpenCV reads.
        color: ``"bgr"`` (OpenCV's order, for OpenCV's trackers), ``"rgb"`` (fishtrack's), or
            ``"gray"`` (H×W uint8).

    Each :meth:`iter` decodes from the clip's start and skips the frames before ``start``
    (seeking in H.264 can land on the wrong frame); nothing is kept in memory.
    """

    def __init__(self, path: str | pathlib.Path, color: str = "bgr"):
        if color not in COLORS:
            raise ValueError(f"color must be one of {COLORS}, got {color!r}")
        self.path = pathlib.Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"video not found: {self.path}")
        self.color = color

    def iter(self, start: int = 0, stop: int | None = None,
             color: str | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """``(frame_number, image)`` for ``start..stop`` inclusive (default: to the end).

        Raises:
            ValueError: OpenCV cannot open the file, or it ends before ``stop``.
        """
        import cv2

        color = self.color if color is None else color
        if color not in COLORS:
            raise ValueError(f"color must be one of {COLORS}, got {color!r}")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ValueError(f"{self.path}: OpenCV cannot open this video")
        try:
            number = 0
            while stop is None or number <= stop:
                ok, bgr = cap.read()
                if not ok:
                    if stop is not None:
                        raise ValueError(f"{self.path}: the video ends at frame {number - 1}, "
                                         f"before frame {stop}")
                    return
                if number >= start:
                    if color == "rgb":
                        yield number, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    elif color == "gray":
                        yield number, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
                    else:
                        yield number, bgr
                number += 1
        finally:
            cap.release()

    def frame(self, number: int, color: str | None = None) -> np.ndarray:
        """One frame (decodes from the start: for tests and figures, not for loops)."""
        for _, image in self.iter(number, number, color):
            return image
        raise IndexError(f"{self.path}: no frame {number}")  # pragma: no cover - iter raises
