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
from typing import Callable, Iterable

import numpy as np

from . import atomic
from .. import sift_tracker
from ..sift_tracker import TRACK_COLUMNS, SiftProgress

__all__ = ["SiftProgress", "new_progress", "step_frames", "reporting_batches", "save_state", "load_state",
           "TRACK_COLUMNS"]


def new_progress(backend: str, detector: str | None = None) -> SiftProgress:
    """A fresh tracker, built as ``fishtrack.track(method="sift")`` builds its own
    (``track_sift`` with :data:`fishtrack.tracker.RUN_SIFT_DETECTOR`); *detector* None: that
    one, ``"jax"``: the backend's SIFT (the detector of states saved before it changed)."""
    from ..tracker import RUN_SIFT_DETECTOR

    chosen = RUN_SIFT_DETECTOR if detector is None else (None if detector == "jax" else detector)
    return SiftProgress(sift_tracker.SiftTracker(backend, None, color="rgb", tracker_config=None, detector=chosen,
                                                 max_keypoints=sift_tracker.DEFAULT_MAX_KEYPOINTS))


def step_frames(progress: SiftProgress, batches: Iterable, init_box, init_point,
                problems: list[str], on_frames: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Step the tracker through *batches* (``Dive.frames``' ``FrameBatch``es): the rows of
    :func:`fishtrack.sift_tracker.step_frames`, the same loop ``track_sift`` runs.
    *on_frames(m)* is called as each batch's *m* frames have been stepped (progress per
    batch of updates, not per stored chunk)."""
    return sift_tracker.step_frames(progress, reporting_batches(batches, on_frames), init_box, init_point,
                                    problems)


def reporting_batches(batches: Iterable, on_frames: Callable[[int], None] | None):
    """(times, frames, ok) of each ``FrameBatch``, calling *on_frames(m)* with a batch's
    frame count once its consumer asks for the next batch (or the batches end): the
    consumer has then stepped every frame of it."""
    pending = 0
    for fb in batches:
        if pending and on_frames is not None:
            on_frames(pending)
        pending = len(fb.frames)
        yield fb.times, fb.frames, fb.ok
    if pending and on_frames is not None:
        on_frames(pending)


#: The tracker's attributes that hold the backend's ops (stateless, not picklable: the JAX
#: detector is a closure over the backend); rebuilt by :func:`new_progress` on load.
REBUILT_ATTRIBUTES = ("_detector", "_recogniser")


def _detector_name() -> str:
    from ..tracker import RUN_SIFT_DETECTOR

    return "jax" if RUN_SIFT_DETECTOR is None else RUN_SIFT_DETECTOR


def save_state(path: pathlib.Path, progress: SiftProgress) -> str:
    """Pickle *progress* to *path* (write-then-rename); returns its SHA-256 (hex)."""
    tracker = {k: v for k, v in vars(progress.tracker).items() if k not in REBUILT_ATTRIBUTES}
    blob = pickle.dumps({"tracker": tracker, "backend": progress.tracker.backend,
                         "detector": _detector_name(), "index": progress.index, "started": progress.started},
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
    # A state saved before the detector was recorded was made with the backend's SIFT.
    progress = new_progress(d["backend"], d.get("detector", "jax"))
    vars(progress.tracker).update(d["tracker"])
    progress.index, progress.started = int(d["index"]), bool(d["started"])
    return progress
