"""The lost state's search schedule (``TrackerConfig.reacquire_every``, ``reacquire_slow_after``,
``reacquire_slow_every``): on which lost frames the whole frame is searched.

The tracker is started on a real photograph and then fed frames with no fish (noise), so it
stays lost; the whole-frame search is counted frame by frame. The keypoint detectors are
replaced by ones that find nothing (no pose op runs, nothing compiles) and the template's
whole-frame search is off, so only the schedule decides.
"""

from __future__ import annotations

import numpy as np
import pytest

from fishtrack import SiftTracker
from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.search_window import FrameKeypoints

skimage_data = pytest.importorskip("skimage.data")


def _empty(n: int = 4) -> FrameKeypoints:
    return FrameKeypoints(np.zeros((n, 2), np.float32), np.ones(n, np.float32), np.zeros(n, np.float32),
                          np.zeros((n, 128), np.float32), np.zeros(n, bool), np.zeros(n, np.float32))


def _searched_frames(n_frames: int, **config) -> list[int]:
    tc = TrackerConfig(precompile_shapes=False, reacquire_template_ncc=1.5, **config)
    tracker = SiftTracker(detector="opencv", tracker_config=tc)
    frame = skimage_data.camera()[::4, ::4]  # 128 × 128 gray, real texture
    assert tracker.init(frame, (40, 40, 40, 30))
    searched: list[int] = []
    tracker._detector.window = lambda gray, win: _empty()
    tracker._detector.whole_frame = lambda gray: searched.append(tracker._lost_frames) or _empty()
    rng = np.random.default_rng(0)
    for _ in range(n_frames):
        ok, box = tracker.update(rng.integers(0, 256, frame.shape, np.uint8))
        assert not ok and box is None
    return searched


def test_schedule_without_the_slow_phase_searches_every_reacquire_every_frames():
    tc = TrackerConfig(reacquire_slow_after=0)
    searched = _searched_frames(60, reacquire_slow_after=0)
    # The frame the fish was lost on counts 0; from the next lost frame on (the local
    # window's search failing first) the whole frame is searched every reacquire_every-th.
    assert searched == [k for k in range(1, 60) if k % tc.reacquire_every == 0]


def test_default_schedule_slows_after_a_second_lost():
    tc = TrackerConfig()
    searched = _searched_frames(70)
    slow, every, fast = tc.reacquire_slow_after, tc.reacquire_slow_every, tc.reacquire_every
    assert (slow, every, fast) == (30, 6, 2)
    assert searched == [k for k in range(1, 70) if (k % fast == 0 if k <= slow else k % every == 0)]


def test_slow_schedule_searches_less_often_once_lost_long():
    searched = _searched_frames(60, reacquire_slow_after=20, reacquire_slow_every=6)
    want = [k for k in range(1, 60) if (k % 2 == 0 if k <= 20 else k % 6 == 0)]
    assert searched == want


def test_bad_schedule_is_refused_with_its_values():
    with pytest.raises(ValueError, match="reacquire_slow_after must be >= 0 and reacquire_slow_every >= 1, got 3, 0"):
        TrackerConfig(reacquire_slow_after=3, reacquire_slow_every=0)


def test_back_off_searches_every_slower_every_frames_once_lost_longer():
    # Round 16's back-off (off by default): every 2nd frame to 10, every 6th to 30, then
    # every 12th — the tracker's own searches and lost_search_due's documented frames.
    searched = _searched_frames(70, reacquire_slow_after=10, reacquire_slower_after=30, reacquire_slower_every=12)
    want = [k for k in range(1, 70) if (k % 2 == 0 if k <= 10 else k % 6 == 0 if k <= 30 else k % 12 == 0)]
    assert want[-4:] == [30, 36, 48, 60]
    assert searched == want


def test_lost_search_due_is_the_documented_schedule():
    from fishtrack.tracking.search_window import lost_search_due

    tc = TrackerConfig()
    assert tc.reacquire_slower_after == 0  # off by default: the schedule as before
    assert [k for k in range(1, 50) if lost_search_due(tc, k)] == list(range(2, 31, 2)) + [36, 42, 48]
    tc = TrackerConfig(reacquire_slower_after=90, reacquire_slower_every=12)
    assert [k for k in range(80, 130) if lost_search_due(tc, k)] == [84, 90, 96, 108, 120]


def test_bad_back_off_is_refused_with_its_values():
    with pytest.raises(ValueError, match="reacquire_slower_after must be >= 0 and reacquire_slower_every >= 1, got 5, 0"):
        TrackerConfig(reacquire_slower_after=5, reacquire_slower_every=0)
