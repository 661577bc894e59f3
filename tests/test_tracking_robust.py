"""SiftTracker on what real footage brings: camera motion, a small fish among clutter, bad
input, and the real aquarium clip (checked tracks in tests/fixtures, issue 11).

References: camera motion against the exact homography the test applies; the keypoint
budget against OpenCV's SIFT on the same frame; the real clip against checked boxes and
OpenCV's TrackerMIL run in the same test from the same box.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import skimage.data

from conftest import SHARED
from fishtrack.core.config import TrackerConfig
from fishtrack.sift_tracker import SiftTracker, to_gray
from fishtrack.tracking.camera_motion import apply_homography, estimate_camera_motion
from fishtrack.tracking.fish_model import keypoints_in_box

CLIP = SHARED / "data" / "footage" / "aquarium" / "aquarium_640x360.mp4"


def _texture(w: int, h: int, seed: int = 0) -> np.ndarray:
    """A cluttered natural gray scene (float32 [0, 1]): rock-like texture tiles."""
    rng = np.random.default_rng(seed)
    tiles = [skimage.data.gravel(), skimage.data.grass(), skimage.data.brick(), skimage.data.camera()]
    rows = []
    for _ in range(math.ceil(h / 256)):
        rows.append(np.hstack([cv2.resize(tiles[rng.integers(len(tiles))], (256, 256))
                               for _ in range(math.ceil(w / 256))]))
    return (np.vstack(rows)[:h, :w].astype(np.float32) / 255.0)


def _fish_patch(side: int) -> tuple[np.ndarray, np.ndarray]:
    """A textured 'fish' (an astronaut crop) and its elliptical mask, side × side/2."""
    face = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)[20:260, 100:420].astype(np.float32) / 255
    patch = cv2.resize(face, (side, side // 2), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:side // 2, 0:side]
    mask = (((xx - side / 2 + 0.5) / (side / 2)) ** 2 + ((yy - side / 4 + 0.5) / (side / 4)) ** 2) <= 1
    return patch, mask


# ------------------------------------------------------------------ camera motion
@pytest.mark.parametrize("case", ["pan", "pan_rotate_zoom", "perspective"])
def test_camera_motion_within_one_pixel_at_the_corners(case):
    w, h = 640, 360
    big = _texture(w + 200, h + 200, seed=1)
    # Known camera motion between two frames (prev -> cur), in full-frame pixels.
    c = np.array([w / 2, h / 2])
    th, s, t = {"pan": (0.0, 1.0, (6.0, -3.5)), "pan_rotate_zoom": (math.radians(1.5), 1.03, (-4.0, 2.5)),
                "perspective": (math.radians(-1.0), 0.98, (3.0, 5.0))}[case]
    a = s * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    true = np.eye(3)
    true[:2, :2] = a
    true[:2, 2] = c + np.array(t) - a @ c
    if case == "perspective":
        true[2, :2] = (2e-5, -1.5e-5)
    off = np.array([[1, 0, 100], [0, 1, 100], [0, 0, 1.0]])  # frame = big shifted by 100 px
    prev = cv2.warpPerspective(big, np.linalg.inv(off), (w, h), flags=cv2.INTER_LINEAR)
    cur = cv2.warpPerspective(big, true @ np.linalg.inv(off), (w, h), flags=cv2.INTER_LINEAR)
    # A fish moving on its own (not with the camera) inside the excluded box, and another
    # one outside it: the robust fit must ignore both.
    patch, mask = _fish_patch(80)
    for img, (x, y) in ((prev, (300, 150)), (cur, (318, 141))):
        img[y:y + 40, x:x + 80][mask] = patch[mask]
    for img, (x, y) in ((prev, (60, 260)), (cur, (40, 270))):
        img[y:y + 40, x:x + 80][mask] = patch[mask]
    est = estimate_camera_motion(prev, cur, exclude_box=(300, 150, 80, 40))
    assert est.ok and est.n_inliers >= 50
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    err = np.linalg.norm(apply_homography(est.homography, corners) - apply_homography(true, corners), axis=1)
    assert err.max() < 1.0, err


def test_camera_motion_unknown_on_a_flat_frame():
    flat = np.full((120, 160), 0.5, np.float32)
    est = estimate_camera_motion(flat, flat)
    assert not est.ok and np.array_equal(est.homography, np.eye(3))


# ------------------------------------------------------------------ keypoint budget
def _cluttered_1080p():
    frame = _texture(1920, 1080, seed=2)
    patch, mask = _fish_patch(200)
    x, y = 1100, 600
    frame[y:y + 100, x:x + 200][mask] = 0.25 + 0.6 * patch[mask]
    return frame, (x, y, 200, 100)


def _opencv_in(frame, box) -> tuple[int, int]:
    """OpenCV's SIFT, uncapped, on the whole frame: its keypoints in the box and in the
    box's inscribed ellipse."""
    from fishtrack.tracking.fish_model import keypoints_in_ellipse

    u8 = np.clip(np.rint(frame * 255), 0, 255).astype(np.uint8)
    kps = cv2.SIFT_create().detect(u8, None)  # no cap: every keypoint OpenCV finds
    xy = np.array([k.pt for k in kps]) - 0.25
    v = np.ones(len(xy), bool)
    return int(keypoints_in_box(xy, v, box).sum()), int(keypoints_in_ellipse(xy, v, box).sum())


def _model_vs_opencv(detector):
    frame, box = _cluttered_1080p()
    # This synthetic clutter holds ~12 keypoints per 1000 px² (real rock 3-5): the window
    # capacity set to full density for it (the default, 8, suits natural scenes).
    tracker = SiftTracker("jax", detector=detector, tracker_config=TrackerConfig(window_keypoints_per_kpx=16.0))
    tracker.init(frame, box)
    # What the tracker detected for the fish (its window at init) inside the box, and what
    # its model keeps (the inscribed ellipse: the box corners are background).
    win = tracker._detector.plan((box[0] + box[2] / 2 - 0.5, box[1] + box[3] / 2 - 0.5),
                                 tracker.tracker_config.window_factor * max(box[2:]))
    kp = tracker._detector.window(tracker._stretch(frame), win)
    in_box = int(keypoints_in_box(kp.xy, kp.valid, box).sum())
    return (in_box, int(tracker.model.size)), _opencv_in(frame, box)


def test_keypoint_budget_small_fish_in_1080p_clutter_opencv_detector():
    """The search window gives the fish full density: the model holds at least as many
    keypoints as OpenCV's SIFT (uncapped, whole frame) finds in the fish's whole box,
    among the tens of thousands of the cluttered 1920×1080 frame."""
    (ours_box, ours_model), (theirs_box, theirs_ellipse) = _model_vs_opencv("opencv")
    assert theirs_box >= 100
    assert ours_box >= theirs_box, (ours_box, theirs_box)
    assert ours_model >= theirs_ellipse, (ours_model, theirs_ellipse)


@pytest.mark.slow
def test_keypoint_budget_small_fish_in_1080p_clutter_jax_sift(request):
    """The same with the default detector (the JAX SIFT; slow: compiles a 512 px window)."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (JAX SIFT compile of a 512 px window): run with -m slow")
    (ours_box, ours_model), (theirs_box, theirs_ellipse) = _model_vs_opencv(None)
    assert ours_box >= theirs_box, (ours_box, theirs_box)
    assert ours_model >= theirs_ellipse, (ours_model, theirs_ellipse)


def test_whole_frame_tiles_scale_with_the_image():
    from fishtrack.sift_tracker import opencv_sift
    from fishtrack.tracking.search_window import WindowDetector

    det = WindowDetector(opencv_sift, TrackerConfig(tile_side=256, tile_capacity=64))
    small, big = _texture(320, 240), _texture(1920, 1080)
    n_small, n_big = (int(det.whole_frame(f).valid.sum()) for f in (small, big))
    # Each tile brings its own budget: capacity grows with the area, and every region of
    # the frame gets keypoints (no region starves under a global top-K).
    assert n_big > 10 * n_small
    kp = det.whole_frame(big)
    xy = kp.xy[kp.valid]
    cells = np.histogram2d(xy[:, 0], xy[:, 1], bins=(6, 4), range=((0, 1920), (0, 1080)))[0]
    assert cells.min() >= 20
    # No keypoint twice (tiles overlap; their cores do not). OpenCV gives one keypoint
    # per dominant orientation at the same place, so a keypoint is (x, y, angle).
    key = np.c_[np.round(xy, 2), np.round(kp.angle[kp.valid], 3)]
    assert len(np.unique(key, axis=0)) == len(key)


# ------------------------------------------------------------------ bad input
@pytest.fixture(scope="module")
def scene():
    frame = _texture(320, 240, seed=3)
    patch, mask = _fish_patch(80)
    frame[100:140, 120:200][mask] = 0.2 + 0.7 * patch[mask]
    return frame, (120, 100, 80, 40)


def test_bad_boxes_name_the_box(scene):
    frame, box = scene
    t = SiftTracker("jax", detector="opencv")
    with pytest.raises(ValueError, match=r"w, h > 0, got \(10, 10, 0, 20\)"):
        t.init(frame, (10, 10, 0, 20))  # zero-size
    with pytest.raises(ValueError, match=r"w, h > 0, got \(10, 10, 5\)"):
        t.init(frame, (10, 10, 5))
    with pytest.raises(ValueError, match=r"box \(400\.0, 10\.0, 30\.0, 30\.0\) lies outside the 320×240 frame"):
        t.init(frame, (400, 10, 30, 30))
    with pytest.raises(ValueError, match=r"lies outside the 320×240 frame"):
        t.init(frame, (-50, -50, 20, 20))
    flat = np.full_like(frame, 0.4)
    with pytest.raises(ValueError, match=r"box \(20\.0, 20\.0, 40\.0, 30\.0\) holds 0 SIFT keypoints \(need 3\)"
                                         r" and is too flat for the appearance model"):
        t.init(flat, (20, 20, 40, 30))
    with pytest.raises(RuntimeError, match="before init"):
        t.update(frame)
    assert t.state is None and t.box is None


def test_frames_of_another_size_or_channels(scene):
    frame, box = scene
    t = SiftTracker("jax", detector="opencv")
    u8 = np.rint(frame * 255).astype(np.uint8)
    assert t.init(u8, box)
    with pytest.raises(ValueError, match=r"frame 1 has shape \(120, 160\), the tracker was started on \(240, 320\)"):
        t.update(u8[::2, ::2])
    with pytest.raises(ValueError, match=r"frame 2 has shape \(240, 320, 3\), the tracker was started on \(240, 320\)"):
        t.update(np.repeat(u8[..., None], 3, axis=-1))
    with pytest.raises(ValueError, match="color must be one of"):
        SiftTracker("jax", detector="opencv", color="hsv")


def test_colour_order_and_gray(scene):
    frame, box = scene
    rgb = np.stack([frame * 0.9, frame, frame * 0.7], -1)
    rgb = np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    bgr = rgb[..., ::-1].copy()
    # BGR read as BGR gives the same gray as RGB read as RGB (eq. 2.1 weights); read as RGB
    # it would not (that is the trap of handing cv2 frames to an RGB tracker).
    # Bitwise, not only close: a one-ulp difference moves a uint8 pixel now and then, and
    # a run on the same video in the other order would then take another path.
    np.testing.assert_array_equal(to_gray(bgr, "bgr"), to_gray(rgb, "rgb"))
    assert np.abs(to_gray(bgr, "rgb") - to_gray(rgb, "rgb")).max() > 0.01
    r, g, b = 200, 100, 50
    assert to_gray(np.array([[[b, g, r]]], np.uint8), "bgr")[0, 0] == pytest.approx(
        (0.30 * r + 0.59 * g + 0.11 * b) / 255, abs=1e-6)
    boxes = {}
    for color, f in (("rgb", rgb), ("bgr", bgr)):
        t = SiftTracker("jax", detector="opencv", color=color)
        t.init(f, box)
        ok, boxes[color] = t.update(f)
        assert ok and t.state == "tracking" and 0.0 <= t.confidence <= 1.0
    assert boxes["rgb"] == boxes["bgr"]
    g1 = to_gray(rgb, "rgb")
    t = SiftTracker("jax", detector="opencv")
    t.init(g1[..., None], box)  # H×W×1 gray
    assert t.update(g1[..., None])[0]


@pytest.mark.parametrize("interval, fast", [
    (1, math.inf),
    pytest.param(3, math.inf, marks=pytest.mark.xfail(strict=True, reason=(
        "keypoint_interval=3 without figure_fast_fraction measures frame 2 by figure motion alone and "
        "lags the 30 px/frame fish: box centre 173.5 < its left edge 180 (2026-12-20)"))),
    # A fast figure motion (more than a fifth of the box side a frame) makes the frame a
    # keypoint frame (round 15).
    (3, 0.2),
])
def test_lost_when_the_fish_leaves_and_reacquired(scene, interval, fast):
    """The fish leaves the frame (camera pans away, 30 px/frame): lost at once, box None; it
    comes back: reacquired by the whole-frame search with the last good model."""
    frame, box = scene
    t = SiftTracker("jax", detector="opencv",
                    tracker_config=TrackerConfig(keypoint_interval=interval, figure_fast_fraction=fast))
    t.init(frame, box)
    bg = _texture(320, 240, seed=3)
    x, y = 120, 100
    states = []
    # Out past the right edge (30 px/frame), five frames wholly outside, then back.
    path = [150, 180, 210, 240, 270, 300, 330, 360, 390, 360, 330, 300, 270, 240, 210, 180]
    for k, xx in enumerate(path, 1):
        f = bg.copy()
        patch, mask = _fish_patch(80)
        if xx + 80 <= 320:
            f[y:y + 40, xx:xx + 80][mask] = 0.2 + 0.7 * patch[mask]
        elif xx < 320:
            m = mask[:, :320 - xx]
            f[y:y + 40, xx:320][m] = 0.2 + 0.7 * patch[:, :320 - xx][m]
        ok, b = t.update(f)
        states.append(t.state)
        if xx >= 320:  # wholly outside the frame
            assert not ok and b is None and t.state == "lost", (k, t.state, t.reason)
        if ok:
            cx = b[0] + b[2] / 2
            assert xx <= cx <= xx + 80, (k, b, xx)
    assert "lost" in states and "reacquired" in states, states
    assert states[-1] in ("tracking", "reacquired")


# ------------------------------------------------------------------ real footage
def _clip_frames(stop: int):
    if not CLIP.exists():
        pytest.skip(f"real footage not available: {CLIP} (../shared is absent)")
    cap = cv2.VideoCapture(str(CLIP))
    frames = []
    while len(frames) <= stop:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    return frames


def _truth():
    from fishtrack.tracking.evaluate import read_truth_csv
    import pathlib

    return read_truth_csv(pathlib.Path(__file__).parent / "fixtures" / "aquarium_tracks.csv")


def _run(tracker, frames, truth, start, stop):
    from fishtrack.tracking.evaluate import evaluate_tracker

    return evaluate_tracker(tracker, enumerate(frames), truth, start_frame=start, stop_frame=stop).score


def _steps(tracker, frames, box):
    """What a tracker says on each frame: (ok, box, state, confidence, source, reason)."""
    tracker.init(frames[0], box)
    out = []
    for f in frames[1:]:
        ok, b = tracker.update(f)
        out.append((ok, b, tracker.state, tracker.confidence, tracker.source, tracker.reason))
    return out


def test_runs_repeat_frame_by_frame():
    """Two runs on the same frames give the same boxes, states and confidences, frame by
    frame, bit for bit: the second run after the first in the same process (nothing carried
    over), with OpenCV on one thread instead of its default pool, fed the frames in BGR
    order. The first 20 frames of real track 4 where shared/ is present, else the fish
    moving over the textured scene."""
    if CLIP.exists():
        truth = _truth()[4]
        start = truth.first_visible_frame()
        x0, y0, x1, y1 = (int(round(float(v))) for v in truth.boxes[truth.index_of(start)])
        bgr = _clip_frames(start + 20)[start:]
        box = (x0, y0, x1 - x0, y1 - y0)
    else:  # pragma: no cover - shared/ absent
        bg = _texture(320, 240, seed=3)
        patch, mask = _fish_patch(80)
        bgr = []
        for k in range(12):
            f = bg.copy()
            f[100:140, 120 + 5 * k:200 + 5 * k][mask] = 0.2 + 0.7 * patch[mask]
            g = np.rint(f * 255).astype(np.uint8)
            bgr.append(np.stack([g, np.rint(g * 0.8).astype(np.uint8), np.rint(g * 0.6).astype(np.uint8)], -1))
        box = (120, 100, 80, 40)
    rgb = [np.ascontiguousarray(f[..., ::-1]) for f in bgr]
    first = _steps(SiftTracker("jax", detector="opencv"), rgb, box)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        second = _steps(SiftTracker("jax", detector="opencv", color="bgr"), bgr, box)
    finally:
        cv2.setNumThreads(threads)
    assert sum(s[0] for s in first) >= len(first) // 2, first  # it followed something
    for k, (a, b) in enumerate(zip(first, second), 1):
        assert a == b, (k, a, b)


def test_real_clip_short_beats_mil():
    """Fast version: the first 40 frames of track 3 (the issue's first fish: it swims away
    diagonally over textured rock, its box mostly rock), OpenCV SIFT as the detector."""
    truth = _truth()[3]
    frames = _clip_frames(41)
    ours = _run(SiftTracker("jax", detector="opencv", color="bgr"), frames, truth, 0, 40)
    mil = _run(cv2.TrackerMIL_create(), frames, truth, 0, 40)
    assert ours.centre_inside_rate >= 0.9, ours
    assert ours.centre_inside_rate > mil.centre_inside_rate, (ours, mil)


#: Tracks of the real clip where SiftTracker (OpenCV's SIFT as its detector, the default
#: TrackerConfig) misses the issue's target, with the figure measured by
#: benchmarks/bench_tracker_baselines.py (tracker "sift_cv", benchmarks/results/
#: tracker_baselines.json). A track that starts passing fails its strict xfail: make it a
#: plain assertion then.
REAL_CLIP_MISSES: dict[int, str] = {
    1: "centre inside 0.81 < 0.9 (benchmark, 2026-12-21, round 14's window cap from 128-px boxes; 0.66 before): "
       "not looked at frame by frame since; before it, from frame ~230 the box sat on the trunk behind "
       "the fish (parallax: the trunk moves unlike the background homography)",
    5: "centre inside 0.39, equal to MIL's 0.39 (31 of 80 frames each), not above it (benchmark, 2026-12-20; "
       "lost said 0.95 over the 136 out-of-view frames since round 15's pose budget, 0.14 before, 2026-12-21): "
       "from frame ~121 another fish crossing takes the figure motion",
}


@pytest.mark.slow
@pytest.mark.parametrize("tid", [1, 2, 3, 4, 5])
def test_real_clip_track_meets_the_target_and_beats_mil(tid, request):
    """Each checked track, whole length, against TrackerMIL from the same box: ours beats
    MIL, and (issue 11) keeps the centre inside the true box in >= 90 % of the visible
    frames and says lost in >= 90 % of the out-of-view frames. Slow (minutes per track on
    the loaded 2-core machine)."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (a whole track of the real clip): run with -m slow")
    if tid in REAL_CLIP_MISSES:
        request.applymarker(pytest.mark.xfail(strict=True, reason=REAL_CLIP_MISSES[tid]))
    frames = _clip_frames(418)
    truth = _truth()[tid]
    ours = _run(SiftTracker("jax", detector="opencv", color="bgr"), frames, truth, None, None)
    mil = _run(cv2.TrackerMIL_create(), frames, truth, None, None)
    assert ours.centre_inside_rate > mil.centre_inside_rate, (tid, ours, mil)
    hidden = truth.visible.sum() < len(truth.visible)
    if hidden:
        assert ours.lost_reported_rate > (mil.lost_reported_rate or 0.0), (tid, ours, mil)
    assert ours.centre_inside_rate >= 0.9, (tid, ours)
    if hidden:
        assert ours.lost_reported_rate >= 0.9, (tid, ours)


# ------------------------------------------------------------------ the cheap per-frame path
def test_camera_motion_with_images_made_once_equals_without():
    """The tracker makes each frame's camera image once (it is the next step's previous
    one): the fit is the same as from the float frames."""
    from fishtrack.tracking.camera_motion import camera_image

    big = _texture(840, 560, seed=4)
    prev, cur = big[100:460, 100:740], big[103:463, 94:734]  # a pan of (6, -3) px
    cfg = TrackerConfig()
    a = estimate_camera_motion(prev, cur, (300, 150, 80, 40), cfg)
    b = estimate_camera_motion(prev, cur, (300, 150, 80, 40), cfg,
                               prev_image=camera_image(prev, cfg), cur_image=camera_image(cur, cfg))
    assert a.ok and b.ok and a.n_inliers == b.n_inliers
    np.testing.assert_allclose(a.homography, b.homography, atol=1e-9)
    np.testing.assert_allclose(apply_homography(a.homography, [[320.0, 180.0]]), [[326.0, 177.0]], atol=0.3)


def test_blurred_samples_equal_blurring_the_whole_frame():
    """The figure mask blurs only the box's region: inside the frame it equals OpenCV's
    blur of the whole frame sampled by cv2.remap."""
    from fishtrack.tracking.appearance import _blurred_samples

    g = _texture(320, 240, seed=5)
    yy, xx = np.mgrid[60:100, 100:180].astype(np.float32)
    mx, my = xx + 0.37, yy - 0.21
    ref = cv2.remap(cv2.GaussianBlur(g, (0, 0), 1.7), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(_blurred_samples(g, mx, my, 1.7), ref, atol=1e-5)


def test_template_stands_out_only_when_unique():
    """Whole-frame template re-acquisition: one fish found with a clear margin; two
    identical fish give no margin (the track must not jump to the other)."""
    from fishtrack.tracking.appearance import AppearanceModel

    bg = _texture(320, 240, seed=6) * 0.5
    patch, mask = _fish_patch(60)
    one = bg.copy()
    one[40:70, 30:90][mask] = 0.2 + 0.7 * patch[mask]
    model = AppearanceModel(one, (30, 40, 60, 30))
    moved = bg.copy()
    moved[150:180, 200:260][mask] = 0.2 + 0.7 * patch[mask]
    best, second = model.distinct_match(moved, (60, 30))
    assert np.linalg.norm(best.centre - [229.5, 164.5]) < 3.0, best
    assert best.ncc > 0.9 and best.ncc - second > 0.2, (best, second)
    two = moved.copy()
    two[40:70, 30:90][mask] = 0.2 + 0.7 * patch[mask]
    best, second = model.distinct_match(two, (60, 30))
    assert best.ncc - second < 0.05, (best, second)


def test_keypoint_interval_keeps_following_and_checks_its_setting(scene):
    """SIFT every 3rd frame, figure motion and template between: the fish moving over the
    textured scene is still followed on every frame; a bad setting is refused by name."""
    with pytest.raises(ValueError, match="keypoint_interval must be >= 1, got 0"):
        TrackerConfig(keypoint_interval=0)
    frame, box = scene
    bg = _texture(320, 240, seed=3)
    patch, mask = _fish_patch(80)
    t = SiftTracker("jax", detector="opencv", tracker_config=TrackerConfig(keypoint_interval=3))
    t.init(frame, box)
    sources = []
    for k in range(1, 10):
        x = 120 + 4 * k
        f = bg.copy()
        f[100:140, x:x + 80][mask] = 0.2 + 0.7 * patch[mask]
        ok, b = t.update(f)
        assert ok, (k, t.reason)
        assert x <= b[0] + b[2] / 2 <= x + 80 and 100 <= b[1] + b[3] / 2 <= 140, (k, b)
        sources.append(t.source)
    assert "keypoints" in sources and set(sources) - {"keypoints"}, sources


def test_pose_choice_among_similar_fish_follows_the_prediction():
    """A similar fish crossing: the fish, half hidden, moved 4 px from its model's box; a
    whole copy of it (slightly paler) elsewhere. The model matches both; the pose with the
    most inliers anywhere is the copy's, the pose taken with the prediction is the fish's
    (motion continuity inside the pose choice); a prediction near neither gives no pose,
    and says why."""
    from fishtrack.sift_tracker import opencv_sift
    from fishtrack.tracking.fish_model import FishModel
    from fishtrack.tracking.recogniser import Recogniser

    bg = _texture(320, 240, seed=5)
    patch, mask = _fish_patch(80)
    first, cur = bg.copy(), bg.copy()
    first[60:100, 30:110][mask] = 0.2 + 0.7 * patch[mask]
    half = mask.copy()
    half[:, 40:] = False  # the fish's front half hidden
    cur[62:102, 34:114][half] = 0.2 + 0.7 * patch[half]
    cur[150:190, 190:270][mask] = 0.22 + 0.66 * patch[mask]  # the similar fish
    fish, other = np.array([73.5, 81.5]), np.array([229.5, 169.5])

    def frame_kps(img):
        kps = opencv_sift(img[None], 2048)
        return type(kps)(*(np.asarray(v)[0] for v in kps))

    model = FishModel.from_keypoints(frame_kps(first), np.array([30, 60, 80, 40], np.float64), 128, "ellipse")
    kp = frame_kps(cur)
    rec = Recogniser("jax")
    anywhere = rec.recognise(model, kp)
    assert anywhere.ok and np.linalg.norm(anywhere.centre - other) < 5.0, anywhere.centre
    gated = rec.recognise(model, kp, near=fish, near_radius=40.0)
    assert gated.ok, gated.reason
    assert np.linalg.norm(gated.centre - fish) < 5.0, gated.centre
    r = rec.recognise(model, kp, near=(160.0, 20.0), near_radius=30.0)
    assert not r.ok and "farther than 30 px from the prediction" in r.reason, r.reason


#: Synthetic tracking presets (640×360, seed 0, 4 s: the benchmark's ``PRESET_RUNS``) where
#: SiftTracker (OpenCV's SIFT, default TrackerConfig) misses the issue's target, with the
#: figure measured by benchmarks/bench_tracker_baselines.py --presets (tracker_baselines.json).
PRESET_MISSES: dict[str, str] = {
    "aquarium_pan": "centre inside 0.28 < 0.9, lost 0.44 < 0.9 over 39 hidden frames (benchmark, 2026-12-20; MIL 0.11 / 0.00)",
    "aquarium_crossing": "centre inside 0.13 < 0.9 (benchmark, 2026-12-20; MIL 0.08): a crossing fish takes or drops it",
    "handheld_shake": "centre inside 0.19 < 0.9, lost 0.14 < 0.9 over 42 hidden frames (benchmark, 2026-12-20; MIL 0.08 / 0.00)",
}


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["aquarium_pan", "aquarium_crossing", "seagrass_approach", "handheld_shake"])
def test_tracking_preset_meets_the_target_and_beats_mil(preset, request):
    """Each synthetic tracking preset (a check disjoint from the real clip), started from the
    target's exact box: centre inside >= 90 % of visible frames, lost >= 90 % of hidden
    ones, and better than TrackerMIL from the same box. Slow (a 4 s render and two runs)."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (renders a 4 s preset and runs two trackers): run with -m slow")
    if preset in PRESET_MISSES:
        request.applymarker(pytest.mark.xfail(strict=True, reason=PRESET_MISSES[preset]))
    from fishtrack.synth import tracking_sequence
    from fishtrack.tracking.evaluate import TruthTrack, evaluate_tracker

    frames, st = tracking_sequence(preset, seed=0, size=(640, 360), seconds=4.0)
    rgb = list(frames)
    b = st.target_boxes
    vis = st.target_visible & np.all(np.isfinite(b), axis=1)
    truth = TruthTrack(0, np.arange(st.n_frames), vis, np.where(vis[:, None], np.c_[b[:, :2], b[:, :2] + b[:, 2:]], np.nan),
                       np.full(st.n_frames, "hand"))
    ours = evaluate_tracker(SiftTracker("jax", detector="opencv"), enumerate(rgb), truth).score
    mil = evaluate_tracker(cv2.TrackerMIL_create(), enumerate(f[..., ::-1].copy() for f in rgb), truth).score
    assert ours.centre_inside_rate > mil.centre_inside_rate, (preset, ours, mil)
    assert ours.centre_inside_rate >= 0.9, (preset, ours)
    if ours.hidden_frames:
        assert ours.lost_reported_rate > (mil.lost_reported_rate or 0.0), (preset, ours, mil)
        assert ours.lost_reported_rate >= 0.9, (preset, ours)


# ------------------------------------------------------------------ the model's figure and ground
def _model_and_frame(rng, n_ground=12, n_fish=10, shift=(25.0, -15.0)):
    """A model of n_ground background + n_fish fish keypoints, and the frame's keypoints
    after a camera move H (known) and the fish's own shift: ground ones at H(xy), fish ones
    at H(xy) + shift, plus unrelated clutter. Exact truth of which slots are background."""
    from fishtrack.keypoints import SiftKeypoints
    from fishtrack.tracking.fish_model import FishModel

    n = n_ground + n_fish
    xy = rng.uniform(100, 200, (n, 2)).astype(np.float32)
    desc = rng.normal(size=(n + 30, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    cap = 32
    pad = lambda a, fill=0.0: np.concatenate([a, np.full((cap - len(a),) + a.shape[1:], fill, np.float32)])  # noqa: E731
    model = FishModel(xy=pad(xy), scale=pad(np.full(n, 2.0, np.float32), 1.0), angle=pad(np.zeros(n, np.float32)),
                      descriptors=pad(desc[:n]), valid=np.arange(cap) < n, box=np.array([100.0, 100.0, 100.0, 100.0]),
                      point=np.array([149.5, 149.5]))
    hom = np.array([[1.0, 0.01, 4.0], [-0.01, 1.0, -3.0], [0.0, 0.0, 1.0]])
    moved = apply_homography(hom, xy)
    moved[n_ground:] += np.asarray(shift)
    clutter = rng.uniform(0, 300, (30, 2))
    fxy = np.concatenate([moved, clutter]).astype(np.float32)
    m = len(fxy)
    kps = SiftKeypoints(xy=fxy, scale=np.full(m, 2.0, np.float32), angle=np.zeros(m, np.float32),
                        response=np.ones(m, np.float32), octave=np.zeros(m, np.int32), layer=np.ones(m, np.int32),
                        descriptors=desc.copy(), valid=np.ones(m, bool))
    return model, kps, hom, np.arange(cap) < n_ground


def test_model_keeps_only_keypoints_that_left_the_background():
    """Model keypoints whose match lies where the camera alone carries them are background
    and leave the model once the fish has moved; the fish's (moved with it) stay; nothing
    changes while the fish has not moved away, or where the camera's motion is unknown."""
    from fishtrack.sift_tracker import ground_model_keypoints

    model, kps, hom, truth_ground = _model_and_frame(np.random.default_rng(5))
    carried_centre = apply_homography(hom, model.centre[None])[0]
    fish_centre = carried_centre + np.array([25.0, -15.0])
    pruned = ground_model_keypoints(model, hom, kps, fish_centre, 20.0, 2.0, 0.8)
    np.testing.assert_array_equal(pruned.valid, model.valid & ~truth_ground)
    np.testing.assert_array_equal(pruned.xy, model.xy)
    # The fish has not moved away from the rock (yet): nothing can be told apart.
    assert ground_model_keypoints(model, hom, kps, carried_centre, 20.0, 2.0, 0.8) is model
    assert ground_model_keypoints(model, None, kps, fish_centre, 20.0, 2.0, 0.8) is model
    # A model that would keep fewer than 3 keypoints is left as it is.
    few, kps2, hom2, _ = _model_and_frame(np.random.default_rng(6), n_ground=12, n_fish=2)
    assert ground_model_keypoints(few, hom2, kps2, fish_centre, 0.0, 2.0, 0.8) is few


def test_figure_settings_are_checked():
    with pytest.raises(ValueError, match="figure_gate_sigmas > 0, got 0.0, 60, -1.0"):
        TrackerConfig(figure_gate_sigmas=-1.0)
    with pytest.raises(ValueError, match="figure_ground_factor and figure_ring_points must be >= 0"):
        TrackerConfig(figure_ground_factor=-1.0)


def test_model_ground_settings_are_checked():
    with pytest.raises(ValueError, match="model_ground_min_motion must be >= 0 and model_ground_px > 0"):
        TrackerConfig(model_ground_px=0.0)
    with pytest.raises(ValueError, match="model_ground_min_motion"):
        TrackerConfig(model_ground_min_motion=-1.0)


# ------------------------------------------------------------------ the poses' figure and ground
def _pose(model, inlier_slots, n_matches=None):
    """A verified Recognition of ``model`` whose inliers are ``inlier_slots``, slot i
    matched to frame keypoint i (as ``_model_and_frame`` lays them out)."""
    from fishtrack.tracking.recogniser import Recognition

    c = len(model.valid)
    inl = np.zeros(c, bool)
    inl[list(inlier_slots)] = True
    return Recognition(ok=True, box=model.box.copy(), centre=model.centre, centroid=model.centre, point=model.centre,
                       scale=1.0, log_scale_var=0.01, affine=np.zeros((2, 3)), pose="similarity", source="initial",
                       n_matches=int(inl.sum()), n_votes=int(inl.sum()), n_inliers=int(inl.sum()), inliers=inl,
                       match_index=np.where(model.valid, np.arange(c), -1), reason="")


def test_a_pose_on_the_background_the_box_held_is_ground():
    """A pose whose inliers stayed where the camera alone carries them, once the fish has
    moved away, is the rock (crossing preset's failure); a pose of the keypoints that moved
    with the fish is not; nothing is called ground before the fish has moved or where the
    camera's motion is unknown. Exact truth from ``_model_and_frame``."""
    from fishtrack.sift_tracker import is_ground_pose

    model, kps, hom, truth_ground = _model_and_frame(np.random.default_rng(7))
    carried = apply_homography(hom, model.centre[None])[0]
    fish_centre = carried + np.array([25.0, -15.0])
    rock, fish = np.flatnonzero(truth_ground), np.flatnonzero(model.valid & ~truth_ground)
    assert is_ground_pose(_pose(model, rock), model, hom, kps, fish_centre, 20.0, 2.0)
    assert not is_ground_pose(_pose(model, fish), model, hom, kps, fish_centre, 20.0, 2.0)
    # Half rock or more is ground; a minority of rock inliers is not.
    assert is_ground_pose(_pose(model, list(rock[:5]) + list(fish[:5])), model, hom, kps, fish_centre, 20.0, 2.0)
    assert not is_ground_pose(_pose(model, list(rock[:4]) + list(fish[:6])), model, hom, kps, fish_centre, 20.0, 2.0)
    # The fish has not moved off the model's place (within 20 px): cannot be told.
    assert not is_ground_pose(_pose(model, rock), model, hom, kps, carried + [10.0, 5.0], 20.0, 2.0)
    assert not is_ground_pose(_pose(model, rock), model, None, kps, fish_centre, 20.0, 2.0)
    assert not is_ground_pose(_pose(model, rock)._replace(ok=False), model, hom, kps, fish_centre, 20.0, 2.0)


def _shifted(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, m, img.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_figure_motion_bound_follows_the_backgrounds_own_error():
    """``figure_ground_factor`` (off by default): a camera estimate 2 px off (the background
    moved (2, 0), the homography says it did not): with the fixed 0.75 px bound every point
    in the box is 'figure' and the box is dragged by the background; the ring's residual
    raises the bound and no figure motion is reported. A real fish moving 3 px over a still, correctly estimated background is
    still measured (displacement within 0.3 px of the truth)."""
    from fishtrack.tracking.figure_flow import figure_motion

    rng = np.random.default_rng(3)
    bg = cv2.GaussianBlur(rng.uniform(0, 1, (200, 240)).astype(np.float32), (0, 0), 2.0)
    bg = (bg - bg.min()) / (bg.max() - bg.min())
    box = (100.0, 80.0, 40.0, 40.0)
    eye = np.eye(3)
    fixed = TrackerConfig(figure_ground_factor=0.0)
    wrong_cam = figure_motion(bg, _shifted(bg, 2.0, 0.0), box, eye, np.zeros(2), fixed)
    assert wrong_cam.ok and abs(wrong_cam.displacement[0] - 2.0) < 0.3  # the old failure
    ring = TrackerConfig(figure_ground_factor=3.0)  # off by default (docs/tracking.md)
    assert not figure_motion(bg, _shifted(bg, 2.0, 0.0), box, eye, np.zeros(2), ring).ok
    # A fish: a patch of other texture over the box, moved 3 px right; the background still.
    patch = cv2.GaussianBlur(rng.uniform(0, 1, (60, 60)).astype(np.float32), (0, 0), 1.5)
    patch = (patch - patch.min()) / (patch.max() - patch.min())
    prev, cur = bg.copy(), bg.copy()
    prev[85:115, 105:135] = patch[:30, :30]
    cur[85:115, 108:138] = patch[:30, :30]
    fm = figure_motion(prev, cur, box, eye, np.zeros(2), ring)
    assert fm.ok
    np.testing.assert_allclose(fm.displacement, [3.0, 0.0], atol=0.3)

