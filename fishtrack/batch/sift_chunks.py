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

The per-frame loop is ``track_sift``'s own (:func:`fishtrack.sift_tracker.step_frames`, which
takes a tracker that may already be running); the resume test compares the whole run with
``track_sift``'s.
"""

from __future__ import annotations

import hashlib
import pathlib
import pickle
from typing import Iterable

import numpy as np

from . import atomic
from .. import sift_tracker
from ..sift_tracker import TRACK_COLUMNS, SiftProgress

__all__ = ["SiftProgress", "new_progress", "step_frames", "save_state", "load_state",
           "TRACK_COLUMNS"]


def new_progress(backend: str) -> SiftProgress:
    """A fresh tracker, built as :func:`~fishtrack.sift_tracker.track_sift` builds its own."""
    return SiftProgress(sift_tracker.SiftTracker(backend, None, color="rgb", tracker_config=None, detector=None,
                                                 max_keypoints=sift_tracker.DEFAULT_MAX_KEYPOINTS))


def step_frames(progress: SiftProgress, batches: Iterable, init_box, init_point,
                problems: list[str]) -> dict[str, np.ndarray]:
    """Step the tracker through *batches* (``Dive.frames``' ``FrameBatch``es): the rows of
    :func:`fishtrack.sift_tracker.step_frames`, the same loop ``track_sift`` runs."""
    return sift_tracker.step_frames(progress, ((fb.times, fb.frames, fb.ok) for fb in batches),
                                    init_box, init_point, problems)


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
