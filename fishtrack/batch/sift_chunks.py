"""SIFT stage 1 in resumable chunks: the tracker's whole state saved at each chunk boundary.

The SIFT tracker (:class:`fishtrack.sift_tracker.SiftTracker`) carries its state from frame
to frame (search window, motion filter, keypoint and appearance models, the previous frame
for the camera motion), so a chunk cannot be computed from its frames alone. Its state is
numpy arrays and plain objects and pickles; the two attributes that hold the backend's ops
(the window detector and the recogniser, stateless: a function and settings) do not, and are
rebuilt from the backend name instead. A tracker restored so steps on exactly as the
original would (``tests/test_batch_sift_resume.py``). So after each chunk its state is written beside the
chunk (``stage1/sift-state-NNNNN.pkl``, write-then-rename, its SHA-256 in the chunk's
manifest entry), and a resumed run loads the last finished chunk's state and goes on from
the next frame: the rows are those of one uninterrupted :func:`fishtrack.sift_tracker.track_sift`.

:func:`step_frames` is ``track_sift``'s per-frame loop over a stretch of frames with a
tracker that may already be running; the resume test compares the whole run with
``track_sift``'s, so a change to one that the other lacks fails it.
"""

from __future__ import annotations

import hashlib
import math
import pathlib
import pickle
from typing import Any, Iterable

import numpy as np

from . import atomic

__all__ = ["SiftProgress", "new_progress", "step_frames", "save_state", "load_state",
           "TRACK_COLUMNS"]

#: ``track_sift``'s columns, in its order.
TRACK_COLUMNS = ("frame", "time_s", "valid", "x_px", "y_px", "bbox_x", "bbox_y", "bbox_w",
                 "bbox_h", "centroid_x_px", "centroid_y_px", "n_matches", "n_inliers",
                 "log_scale_sd", "confidence", "lost", "reacquired")


class SiftProgress:
    """What carries over a chunk boundary: the tracker, its row count and whether it started.

    Attributes:
        tracker: the :class:`~fishtrack.sift_tracker.SiftTracker`.
        index: rows the tracker has produced (its next row's ``frame``, counted from its start).
        started: whether ``init`` ran (the first frame).
    """

    def __init__(self, tracker: Any, index: int = 0, started: bool = False):
        self.tracker = tracker
        self.index = int(index)
        self.started = bool(started)


def new_progress(backend: str) -> SiftProgress:
    """A fresh tracker, built as :func:`~fishtrack.sift_tracker.track_sift` builds its own."""
    from ..sift_tracker import DEFAULT_MAX_KEYPOINTS, SiftTracker

    return SiftProgress(SiftTracker(backend, None, color="rgb", tracker_config=None,
                                    detector=None, max_keypoints=DEFAULT_MAX_KEYPOINTS))


def step_frames(progress: SiftProgress, batches: Iterable, init_box, init_point,
                problems: list[str]) -> dict[str, np.ndarray]:
    """Step the tracker through *batches* (``Dive.frames``' ``FrameBatch``es); its rows.

    The loop body of ``track_sift``: the first frame initialises the tracker from
    *init_box* / *init_point*; an undecoded frame is stepped as NaN (reported as lost, a
    line in *problems*). Returns ``track_sift``'s columns for these frames (``frame``
    counted from the tracker's start); empty columns when there was no frame.

    Raises:
        ValueError: the tracker's first frame was not decoded, or it cannot start there.
    """
    tracker = progress.tracker
    rows: dict[str, list] = {k: [] for k in TRACK_COLUMNS}
    for fb in batches:
        times, batch, decoded = fb.times, fb.frames, fb.ok
        for j in range(len(batch)):
            index = progress.index
            t = float(times[j])
            usable = bool(decoded[j])
            if not progress.started:
                if not usable:
                    raise ValueError(f"frame {index}: the first frame was not decoded")
                try:
                    tracker.init(batch[j], init_box, init_point)
                except ValueError as e:
                    raise ValueError(f"frame {index}: {e}") from e
                progress.started, ok, box = True, True, tuple(float(v) for v in init_box)
            elif usable:
                ok, box = tracker.update(batch[j])
            else:
                problems.append(f"frame {index}: not decoded, reported as lost")
                ok, box = tracker.update(np.full(np.shape(batch[j]), np.nan, np.float32))
            res = tracker.last if index > 0 and ok else None
            point = tracker.point if ok else (np.nan, np.nan)
            rows["frame"].append(index)
            rows["time_s"].append(t)
            rows["valid"].append(bool(ok))
            rows["x_px"].append(point[0])
            rows["y_px"].append(point[1])
            for k, v in zip(("bbox_x", "bbox_y", "bbox_w", "bbox_h"),
                            box if ok else (np.nan,) * 4):
                rows[k].append(v)
            cen = res.centroid if res is not None else [np.nan, np.nan]
            rows["centroid_x_px"].append(cen[0])
            rows["centroid_y_px"].append(cen[1])
            rows["n_matches"].append(res.n_matches if res is not None else 0)
            rows["n_inliers"].append(res.n_inliers if res is not None else 0)
            rows["log_scale_sd"].append(math.sqrt(tracker.log_scale_var) if ok else np.nan)
            rows["confidence"].append(float(tracker.confidence))
            rows["lost"].append(tracker.state == "lost")
            rows["reacquired"].append(tracker.state == "reacquired")
            progress.index += 1
    cols = {k: np.asarray(v) for k, v in rows.items()}
    cols["frame"] = cols["frame"].astype(np.int64)
    for k in ("valid", "lost", "reacquired"):
        cols[k] = cols[k].astype(bool)
    return cols


#: The tracker's attributes that hold the backend's ops (stateless, not picklable: the JAX
#: detector is a closure over the backend); rebuilt by :func:`new_progress` on load.
REBUILT_ATTRIBUTES = ("_detector", "_recogniser")


def save_state(path: pathlib.Path, progress: SiftProgress) -> str:
    """Pickle *progress* to *path* (write-then-rename); returns its SHA-256 (hex)."""
    tracker = {k: v for k, v in vars(progress.tracker).items() if k not in REBUILT_ATTRIBUTES}
    blob = pickle.dumps({"tracker": tracker, "backend": progress.tracker.backend,
                         "index": progress.index, "started": progress.started},
                        protocol=pickle.HIGHEST_PROTOCOL)
    atomic.write_bytes(path, blob)
    return hashlib.sha256(blob).hexdigest()


def load_state(path: pathlib.Path, sha256: str) -> SiftProgress | None:
    """The state saved by :func:`save_state`, or None when the file is missing or its
    checksum differs (the caller then recomputes from the start)."""
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    if hashlib.sha256(blob).hexdigest() != sha256:
        return None
    d = pickle.loads(blob)  # our own file, checksummed in our own manifest
    progress = new_progress(d["backend"])
    vars(progress.tracker).update(d["tracker"])
    progress.index, progress.started = int(d["index"]), bool(d["started"])
    return progress
