"""The SIFT tracker's fixed shapes (issues 11/16, speed): after ``init`` no update compiles, and
padding the recognition step's keypoints to a few capacities changes no output.

Compiles are JAX's own backend-compile events (``jax.monitoring``), as in
``tests/test_batch_padding.py``. The sequence is a synthetic preset (exact truth not needed:
the check is that two runs agree frame by frame, and that the tracker followed the fish at all).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

jax = pytest.importorskip("jax")

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@pytest.fixture(scope="module")
def clip():
    from fishtrack.synth import tracking_sequence

    frames, truth = tracking_sequence("seagrass_approach", seed=0, size=(320, 180), seconds=0.5)
    frames = np.stack(list(frames))
    start = int(np.flatnonzero(truth.target_visible)[0])
    box = tuple(float(v) for v in np.round(truth.target_boxes[start]))
    return frames[start:], box


class _Compiles:
    def __init__(self):
        self.n = 0

    def __call__(self, event, duration, **kw):
        if event == COMPILE_EVENT:
            self.n += 1


def _run(frames, box, tracker_config=None, counter=None):
    """Per-update (ok, box, state, confidence) and the compiles counted during updates."""
    from fishtrack import SiftTracker

    t = SiftTracker(detector="opencv", tracker_config=tracker_config)
    t.init(frames[0], box)
    out, before = [], counter.n if counter else 0
    for f in frames[1:]:
        ok, b = t.update(f)
        out.append((bool(ok), None if b is None else tuple(b), t.state, float(t.confidence)))
    return out, (counter.n - before) if counter else 0


@pytest.mark.slow  # ~20 CPU-s: the compiles it checks for land in this test's init
def test_no_update_compiles_after_init(clip):
    frames, box = clip
    counter = _Compiles()
    jax.monitoring.register_event_duration_secs_listener(counter)
    try:
        out, compiles = _run(frames, box, counter=counter)
    finally:
        jax.monitoring.unregister_event_duration_listener(counter)
    assert sum(ok for ok, *_ in out) >= len(out) // 2, "the tracker lost the fish: the check saw no recognition"
    assert compiles == 0, f"{compiles} XLA compilations during {len(out)} updates after init"


@pytest.mark.slow
def test_the_padded_keypoint_buckets_give_the_same_outputs_frame_by_frame(clip):
    from fishtrack.core.config import TrackerConfig

    frames, box = clip
    padded, _ = _run(frames, box)
    unpadded_config = dataclasses.replace(TrackerConfig(), keypoint_bucket_sides=(), precompile_shapes=False)
    plain, _ = _run(frames, box, unpadded_config)
    assert padded == plain


@pytest.mark.parametrize("shape", [(180, 320), (360, 640), (1080, 1920)])
def test_the_buckets_hold_every_keypoint_count_the_tracker_meets(shape):
    # precompile() runs the buckets; every count a window or the whole frame gives must
    # pad into one of them (else that shape compiles mid-run).
    from fishtrack.core.config import TrackerConfig
    from fishtrack.tracking.search_window import WindowDetector

    d = WindowDetector(lambda images, capacity: None, TrackerConfig())
    buckets = d.keypoint_buckets(shape)
    counts = [d.capacity(s) for s in TrackerConfig().window_sides] + [d.whole_frame_capacity(shape)]
    assert all(any(b >= k for b in buckets) for k in counts)
    assert len(buckets) <= 3, buckets  # two window buckets and the whole frame's
    assert d.capacity(96) < d.capacity(256) in buckets and d.capacity(512) in buckets


def test_bucket_sides_are_checked():
    from fishtrack.core.config import TrackerConfig

    with pytest.raises(ValueError, match="keypoint_bucket_sides must be sides >= 32"):
        TrackerConfig(keypoint_bucket_sides=(16,))


@pytest.mark.parametrize("precompile_detector", [False, True])
def test_the_jax_detector_is_warmed_up_in_init_only_when_asked(monkeypatch, clip, precompile_detector):
    # The warm-up's own cost (~20 CPU-s a window side) is what the switch is for, so the
    # detector's calls are recorded, not run; the pose programs' precompile is left out too.
    from fishtrack import SiftTracker
    from fishtrack.core.config.recognition import TrackerConfig
    from fishtrack.tracking import recogniser, search_window

    shapes = []
    monkeypatch.setattr(search_window.WindowDetector, "warm_up", lambda self, shape: shapes.append(shape) or 0)
    monkeypatch.setattr(recogniser.Recogniser, "precompile", lambda self, *a, **k: 0)
    frames, box = clip
    cfg = TrackerConfig(precompile_detector=precompile_detector)
    t = SiftTracker(detector=None, tracker_config=cfg)
    t._prepare_shapes(frames[0].shape[:2])
    assert shapes == ([frames[0].shape[:2]] if precompile_detector else [])
    # an OpenCV detector has nothing to compile, whatever the switch says
    shapes.clear()
    SiftTracker(detector="opencv", tracker_config=cfg)._prepare_shapes(frames[0].shape[:2])
    assert shapes == []
