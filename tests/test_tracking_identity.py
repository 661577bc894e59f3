"""Is the tracker still on the fish? (issue 11, round 15: ``fishtrack.tracking.identity``).

Exact truth: a textured fish swims right (3 px a frame) over a still textured background and,
from a known frame, its texture fades over 6 frames into a *different* one (the same outline,
the same path): the target has gone, something else moves where it was. The figure motion's
corners follow the gradual change and the template is refreshed on it, so both follow the
newcomer (the real track 5 failure: another fish took the track and the tracker said
"tracking" through 136 out-of-view frames); the keypoint model, kept as the target's, no
longer verifies. With ``pose_budget_frames`` the tracker must say lost exactly ``budget + 1``
updates after the last update a keypoint pose verified the fish, and give the same boxes as
without it before that; without it (main's behaviour) it says "tracking" to the end.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import skimage.data

from fishtrack.core.config import RecognitionConfig, TrackerConfig
from fishtrack.sift_tracker import SiftTracker
from fishtrack.tracking.identity import IdentityWatch, figure_is_fast, pose_agrees

W, H, SIDE = 320, 240, 80
SWAP = 8        # the target fades into the stranger from this frame on ...
FADE = 6        # ... over this many frames (figure motion's corners follow a gradual change)
BUDGET = 5
STEP = 3        # px a frame to the right


def _background() -> np.ndarray:
    tile = cv2.resize(skimage.data.gravel(), (256, 256)).astype(np.float32) / 255.0
    return (0.25 + 0.5 * np.tile(tile, (1, 2))[:H, :W]).astype(np.float32)


def _patch(image: np.ndarray, crop) -> tuple[np.ndarray, np.ndarray]:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    y0, y1, x0, x1 = crop
    patch = cv2.resize(g[y0:y1, x0:x1].astype(np.float32) / 255, (SIDE, SIDE // 2), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:SIDE // 2, 0:SIDE]
    mask = (((xx - SIDE / 2 + 0.5) / (SIDE / 2)) ** 2 + ((yy - SIDE / 4 + 0.5) / (SIDE / 4)) ** 2) <= 1
    return patch, mask


@pytest.fixture(scope="module")
def swap_scene():
    """Frames 0..SWAP+14: the target (astronaut texture) until SWAP-1, then a stranger
    (coffee-cup texture) on the same path; both 80×40 at 3 px a frame."""
    bg = _background()
    target = _patch(skimage.data.astronaut(), (20, 260, 100, 420))
    stranger = _patch(skimage.data.coffee(), (60, 300, 150, 470))
    frames = []
    for k in range(SWAP + FADE + 15):
        f = bg.copy()
        a = min(max((k - SWAP + 1) / FADE, 0.0), 1.0)  # 0: the target, 1: the stranger
        patch = (1 - a) * target[0] + a * stranger[0]
        mask = target[1]
        x, y = 60 + STEP * k, 100
        f[y:y + SIDE // 2, x:x + SIDE][mask] = 0.1 + 0.8 * patch[mask]
        frames.append(f)
    return frames, (60, 100, SIDE, SIDE // 2)


def _run(frames, box, **cfg):
    # The keypoint model kept as the target's (never refreshed: a refreshed model would take
    # on the stranger's keypoints as the texture fades, as a real one takes on whatever the
    # box holds); the template is refreshed as always.
    cfg = {"pose_budget_frames": 0, "pose_budget_moving": False, "pose_budget_template_ncc": 2.0, **cfg}
    t = SiftTracker("jax", detector="opencv", config=RecognitionConfig(refresh_min_inliers=10 ** 6),
                    tracker_config=TrackerConfig(keypoint_interval=3, **cfg))
    t.init(frames[0], box)
    out = []
    for f in frames[1:]:
        ok, b = t.update(f)
        out.append((ok, b, t.state, t.source, t.reason))
    return out


def test_lost_a_budget_after_the_last_verified_pose(swap_scene):
    frames, box = swap_scene
    main = _run(frames, box)
    # Main's tracker follows the stranger by figure motion and template, "tracking" to the end.
    assert all(ok for ok, *_ in main[SWAP:]), [(s, src) for _, _, s, src, _ in main]
    assert all(src != "keypoints" for _, _, _, src, _ in main[SWAP + FADE - 1:]), [src for *_, src, _ in main]
    steps = _run(frames, box, pose_budget_frames=BUDGET)
    # Until the budget runs out the two runs are the same (the budget changes nothing else).
    verified = [i for i, (ok, _, state, src, _) in enumerate(steps, 1) if ok and src == "keypoints"]
    # The target verified until its texture had faded half-way, the stranger never.
    assert verified and SWAP <= verified[-1] < SWAP + FADE, verified
    lose_at = verified[-1] + BUDGET + 1  # the update that exceeds the budget
    assert lose_at < len(steps)
    for i, (ok, b, state, src, reason) in enumerate(steps, 1):
        if i < lose_at:
            assert ok and state != "lost" and (ok, b) == main[i - 1][:2], (i, state, reason)
        else:
            assert not ok and b is None and state == "lost", (i, state, src, reason)
    assert f"no verified keypoint pose in {BUDGET + 1} updates (pose_budget_frames {BUDGET})" in steps[lose_at - 1][4]


def test_identity_watch_counts_and_restores():
    class App:  # an appearance model's shape: arrays replaced on refresh, never written into
        def __init__(self, v):
            self.template = np.full((2, 2), v, np.float32)

    a = App(1.0)
    w = IdentityWatch(2, a)
    assert not w.exhausted
    a.template = np.full((2, 2), 2.0, np.float32)  # a refresh after the verified state
    w.tick(), w.tick()
    assert not w.exhausted and w.since == 2
    w.tick()
    assert w.exhausted
    np.testing.assert_array_equal(w.restore().template, np.full((2, 2), 1.0))
    np.testing.assert_array_equal(w.reference.template, np.full((2, 2), 1.0))
    w.verified(a)
    assert w.since == 0 and not w.exhausted
    np.testing.assert_array_equal(w.restore().template, np.full((2, 2), 2.0))
    off = IdentityWatch(0, a)
    for _ in range(100):
        off.tick()
    assert not off.exhausted
    with pytest.raises(ValueError, match="budget must be >= 0, got -1"):
        IdentityWatch(-1, a)


def test_pose_and_figure_tests():
    assert pose_agrees(0.1, 0.0) and pose_agrees(float("nan"), 0.0)
    assert pose_agrees(0.4, 0.4) and not pose_agrees(0.39, 0.4) and not pose_agrees(float("nan"), 0.4)
    assert figure_is_fast(16.1, 80, 0.2) and not figure_is_fast(16.0, 80, 0.2)
    assert not figure_is_fast(1e9, 80, math.inf)


@pytest.mark.parametrize("bad, message", [
    (dict(pose_budget_frames=-1), "pose_budget_frames >= 0"),
    (dict(pose_min_ncc=1.0), "0 <= pose_min_ncc < 1"),
    (dict(figure_fast_fraction=0.0), "figure_fast_fraction > 0"),
    (dict(pose_budget_template_ncc=0.0), "pose_budget_template_ncc > 0"),
])
def test_settings_checked(bad, message):
    with pytest.raises(ValueError, match=message):
        TrackerConfig(**bad)
