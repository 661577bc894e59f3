"""``fishtrack run --method sift``'s SIFT stage (:mod:`fishtrack.batch.sift_chunks`): its
tracker is built with the run's detector (:data:`fishtrack.tracker.RUN_SIFT_DETECTOR`,
OpenCV's SIFT), a saved state says which detector made it (an older state without the
field was made by the backend's JAX SIFT and is resumed with it), and progress comes per
batch of updates, each report after the batch's frames were stepped."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fishtrack import sift_tracker
from fishtrack.batch import sift_chunks
from fishtrack.tracker import RUN_SIFT_DETECTOR


def _batch(n: int, start: int):
    return SimpleNamespace(times=np.arange(start, start + n) / 30.0, frames=np.zeros((n, 4, 4, 3), np.uint8),
                           ok=np.ones(n, bool))


def test_progress_is_reported_per_batch_after_its_frames_were_stepped():
    sizes = [16, 16, 5]
    batches, start = [], 0
    for n in sizes:
        batches.append(_batch(n, start))
        start += n
    stepped, reports = [], []

    def on_frames(m):
        reports.append((m, len(stepped)))

    for times, frames, ok in sift_chunks.reporting_batches(iter(batches), on_frames):
        for j in range(len(frames)):  # the consumer steps each frame before the next batch
            stepped.append(float(times[j]))
    assert [m for m, _ in reports] == sizes
    assert [done for _, done in reports] == list(np.cumsum(sizes))
    assert stepped == [float(t) for b in batches for t in b.times]
    assert list(sift_chunks.reporting_batches(iter([]), on_frames)) == [] and len(reports) == 3


def _uses_opencv(progress) -> bool:
    return progress.tracker._detector._detect is sift_tracker.opencv_sift


def test_run_tracker_uses_opencv_sift_and_old_states_resume_with_jax_sift(tmp_path):
    assert RUN_SIFT_DETECTOR == "opencv"
    progress = sift_chunks.new_progress("jax")
    assert _uses_opencv(progress)
    sha = sift_chunks.save_state(tmp_path / "state.pkl", progress)
    assert _uses_opencv(sift_chunks.load_state(tmp_path / "state.pkl", sha))
    # A state written before the detector was recorded (no "detector" key): JAX SIFT made it.
    import pickle

    blob = pickle.loads((tmp_path / "state.pkl").read_bytes())
    del blob["detector"]
    old = pickle.dumps(blob, protocol=pickle.HIGHEST_PROTOCOL)
    (tmp_path / "old.pkl").write_bytes(old)
    import hashlib

    restored = sift_chunks.load_state(tmp_path / "old.pkl", hashlib.sha256(old).hexdigest())
    assert restored is not None and not _uses_opencv(restored)
