"""SIFT dynamic recognition (§3.5), SiftTracker and track_sift.

Truth: a real photograph patch (scikit-image ``astronaut``) moved, rotated and scaled by
known similarities over a textured background, and a short synthetic dive
(``fishtrack.synth.make_dive``) with per-frame ground truth. The keypoints come from
OpenCV's SIFT packed into the ``Keypoints`` fields (``detector="opencv"``), so these tests
exercise this module, not the JAX SIFT's compile time; a slow test runs the backend SIFT.
"""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
import skimage.data

from _optional import BACKENDS
from fishtrack.recognition import (
    FishModel,
    Recogniser,
    RecognitionConfig,
    fit_similarity,
    keypoints_in_box,
)
from fishtrack.sift_tracker import SiftTracker, _slice, opencv_sift, to_gray, track_sift
from fishtrack.core.config import TrackerConfig

SIZE = (160, 120)  # (W, H): small frames
PATCH = 60
N_FRAMES = 10
MAX_KP = 512


def _similarity(i):
    """Known pose of the patch in frame i: rotation 4°/frame, scale +2 %/frame, drift."""
    return math.radians(4 * i), 1 + 0.02 * i, np.array([50.0 + 4 * i, 55.0 + 1.5 * i])


@pytest.fixture(scope="module")
def scene():
    return _make_scene(SIZE, blur=2.0, contrast=0.2)


def _make_scene(size, blur, contrast):
    w, h = size
    bg = cv2.resize(skimage.data.grass(), (w, h)).astype(np.float32) / 255
    bg = 0.3 + contrast * cv2.GaussianBlur(bg, (0, 0), blur)  # low-contrast textured background
    face = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)[30:230, 130:330]
    patch = cv2.resize(face.astype(np.float32) / 255, (PATCH, PATCH), interpolation=cv2.INTER_AREA)
    frames, centres, boxes, masks = [], [], [], []
    for i in range(N_FRAMES):
        th, s, c = _similarity(i)
        r = s * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        half = (PATCH - 1) / 2
        m = np.hstack([r, (c - r @ np.array([half, half]))[:, None]])
        warped = cv2.warpAffine(patch, m, (w, h), flags=cv2.INTER_LINEAR)
        mask = cv2.warpAffine(np.ones_like(patch), m, (w, h), flags=cv2.INTER_LINEAR)
        frames.append(np.clip(bg * (1 - mask) + warped * mask, 0, 1).astype(np.float32))
        masks.append(mask > 0.5)
        centres.append(c)
        side = PATCH * s
        boxes.append((c[0] - side / 2 + 0.5, c[1] - side / 2 + 0.5, side, side))
    return dict(frames=np.stack(frames), centres=np.array(centres), boxes=boxes, background=bg.astype(np.float32),
                masks=np.stack(masks))


#: SIFT on every frame: these tests check the keypoint recognition of each frame (the
#: default, ``keypoint_interval=3``, measures two frames in three by figure motion).
EVERY_FRAME = TrackerConfig(keypoint_interval=1)


def _centre(box):
    x, y, w, h = box
    return np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])


@pytest.mark.parametrize("backend", BACKENDS)
def test_tracks_known_similarity_sequence(scene, backend):
    tracker = SiftTracker(backend, detector="opencv", max_keypoints=MAX_KP, tracker_config=EVERY_FRAME)
    as_u8 = (scene["frames"] * 255).round().astype(np.uint8)
    assert tracker.init(as_u8[0], scene["boxes"][0])
    for i in range(1, N_FRAMES):
        ok, box = tracker.update(as_u8[i])
        assert ok, tracker.last.reason
        assert isinstance(box, tuple) and len(box) == 4 and all(isinstance(v, float) for v in box)
        # Sub-pixel on a rigid patch: centre within 1 px of the exact truth.
        assert np.linalg.norm(_centre(box) - scene["centres"][i]) < 1.0
        assert tracker.last.n_inliers >= 10
        # The recovered affine is the true similarity from the recognised model's frame:
        # the previous one (refreshed model) or the first (the anchor, initial model).
        assert tracker.last.source in ("model", "initial")
        th0, s0, _ = _similarity(i - 1 if tracker.last.source == "model" else 0)
        th1, s1, _ = _similarity(i)
        a = tracker.last.affine[:, :2]
        assert abs(math.atan2(a[1, 0], a[0, 0]) - (th1 - th0)) < math.radians(1.5)
        assert abs(math.sqrt(np.linalg.det(a)) - s1 / s0) < 0.02


@pytest.mark.parametrize("transform", ["similarity", "affine"])
def test_box_scale_follows_with_full_gain(scene, transform):
    cfg = RecognitionConfig(scale_gain=1.0, box_transform=transform)
    tracker = SiftTracker("jax", cfg, detector="opencv", max_keypoints=MAX_KP, tracker_config=EVERY_FRAME)
    assert tracker.init(scene["frames"][0], scene["boxes"][0])
    assert tracker.log_scale_var == 0.0  # the initial box is taken as exact
    for i in range(1, N_FRAMES):
        ok, box = tracker.update(scene["frames"][i])
        assert ok
        assert 0.0 < tracker.log_scale_var < 0.05 ** 2  # a few % relative sd, not more
        assert np.linalg.norm(_centre(box) - scene["centres"][i]) < 1.0
    # After 9 frames the patch is 18 % larger; the box within 4 % of it.
    assert abs(box[2] / scene["boxes"][-1][2] - 1) < 0.04
    assert abs(box[3] / scene["boxes"][-1][3] - 1) < 0.04


def test_frame_formats_and_api(scene):
    rgb = np.repeat((scene["frames"][:2, ..., None] * 255).astype(np.uint8), 3, axis=-1)
    t = SiftTracker("jax", detector="opencv", max_keypoints=MAX_KP)
    assert t.init(rgb[0], scene["boxes"][0])
    ok, _ = t.update(rgb[1])
    assert ok
    assert t.init(scene["frames"][0], scene["boxes"][0])  # float gray
    ok, _ = t.update((scene["frames"][1] * 255).astype(np.uint8))  # uint8 gray
    assert ok
    # Gray conversion is eq. 2.1.
    px = np.array([[[200, 100, 50]]], np.uint8)
    assert to_gray(px)[0, 0] == pytest.approx((0.30 * 200 + 0.59 * 100 + 0.11 * 50) / 255, abs=1e-6)
    # A box on flat background holds no keypoints and no contrast: a clear error naming
    # the box and the count (it used to return False and leave an empty model).
    flat = np.full((SIZE[1], SIZE[0]), 0.5, np.float32)
    with pytest.raises(ValueError, match=r"box \(10\.0, 10\.0, 30\.0, 30\.0\) holds 0 SIFT keypoints \(need 3\)"):
        t.init(flat, (10, 10, 30, 30))
    with pytest.raises(ValueError, match="box"):
        t.init(scene["frames"][0], (0, 0, -5, 10))
    with pytest.raises(ValueError, match=r"frame must be H×W gray or H×W×3 colour, got shape \(4, 4, 4, 4\)"):
        to_gray(np.zeros((4, 4, 4, 4)))
    # A frame of another size or channel count than the first: named, with both shapes.
    with pytest.raises(ValueError, match=r"frame 2 has shape \(4, 4, 4, 4\), the tracker was started on \(120, 160\)"):
        t.update(np.zeros((4, 4, 4, 4)))
    with pytest.raises(RuntimeError, match="before init"):
        SiftTracker("jax", detector="opencv").update(scene["frames"][0])
    with pytest.raises(ValueError, match="backend"):
        SiftTracker("numpy", detector="opencv")


def test_no_fish_nan_and_black_frames_then_recovery(scene):
    fr = scene["frames"]
    t = SiftTracker("jax", detector="opencv", max_keypoints=MAX_KP)
    assert t.init(fr[0], scene["boxes"][0])
    assert t.update(fr[1])[0]
    # The fish leaves: background only for three frames -> not ok, no crash.
    for _ in range(3):
        ok, box = t.update(scene["background"])
        assert not ok
        # Lost is said out loud: no stale box (it used to report the last known one).
        assert box is None and t.box is None and t.state == "lost"
        assert 0.0 <= t.confidence < t.tracker_config.lost_confidence
    # It comes back two frames on (elsewhere): found again by a whole-frame search.
    ok, box = t.update(fr[3])
    assert ok and np.linalg.norm(_centre(box) - scene["centres"][3]) < 1.5
    # A NaN frame and a black frame: not ok, then recovery.
    nan = fr[4].copy()
    nan[10:20, 10:20] = np.nan
    assert not t.update(nan)[0]
    assert "non-finite" in t.reason and t.state == "lost"
    assert not t.update(np.zeros_like(fr[4]))[0]
    ok, box = t.update(fr[5])
    assert ok and np.linalg.norm(_centre(box) - scene["centres"][5]) < 1.5


def test_float_settings_do_not_recompile(scene):
    from fishtrack_jax.pose import pose_candidates as _jax_step_fn
    _jax_step = lambda: _jax_step_fn  # noqa: E731  (the seam's one jit-compiled pose op)

    kps = opencv_sift(scene["frames"][:3], MAX_KP)
    r = Recogniser("jax")
    r.init(_slice(kps, 0), scene["boxes"][0])
    r.update(_slice(kps, 1))
    n = _jax_step()._cache_size()
    r2 = Recogniser("jax", RecognitionConfig(ratio=0.7, residual_tol_px=2.0, scale_gain=0.3,
                                             location_bin_fraction=0.3))
    r2.init(_slice(kps, 0), scene["boxes"][0])
    assert r2.update(_slice(kps, 1)).ok and r.update(_slice(kps, 2)).ok
    assert _jax_step()._cache_size() == n


@pytest.mark.parametrize("backend", BACKENDS)
def test_background_keypoints_are_the_static_ones(backend):
    # A wider frame with a sharper static background; a box larger than the moving
    # patch: its margin shows the static background.
    scene = _make_scene((240, 160), blur=1.0, contrast=0.4)
    kps = opencv_sift(scene["frames"][:4], MAX_KP)
    x, y, w, h = scene["boxes"][0]
    r = Recogniser(backend, RecognitionConfig(model_region="box"))
    assert r.init(_slice(kps, 0), (x - 6, y - 6, w + 12, h + 12))
    assert r.background_keypoints(_slice(kps, 1)) is None  # no velocity yet
    for i in (1, 2):
        assert r.update(_slice(kps, i)).ok
    k3 = _slice(kps, 3)
    flagged = r.background_keypoints(k3)
    assert flagged is not None and flagged.sum() >= 5
    # The patch's core: keypoints within ~7 px of its edge see both motions in their
    # descriptor window and may go either way.
    core = cv2.erode(scene["masks"][3].astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    col, row = np.rint(k3.xy[flagged]).astype(int).T
    on_patch = core[np.clip(row, 0, 159), np.clip(col, 0, 239)]
    assert on_patch.mean() < 0.1  # flagged keypoints lie on the static background
    # ... and the patch's own keypoints are not flagged.
    col, row = np.rint(k3.xy[k3.valid]).astype(int).T
    patch_kp = core[np.clip(row, 0, 159), np.clip(col, 0, 239)]
    assert patch_kp.sum() >= 10 and flagged[k3.valid][patch_kp].mean() < 0.1


@pytest.mark.torch
def test_jax_torch_recogniser_parity(scene):
    kps = opencv_sift(scene["frames"][:4], MAX_KP)
    out = {}
    for backend in ("jax", "torch"):
        r = Recogniser(backend)
        assert r.init(_slice(kps, 0), scene["boxes"][0])
        out[backend] = [r.update(_slice(kps, i)) for i in range(1, 4)]
    for a, b in zip(out["jax"], out["torch"]):
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.match_index, b.match_index)
        np.testing.assert_array_equal(a.inliers, b.inliers)
        np.testing.assert_allclose(a.box, b.box, atol=1e-3)


def test_track_sift_batched_equals_frame_by_frame(scene, tmp_path):
    fr = scene["frames"]
    track = track_sift(fr, scene["boxes"][0], detector="opencv", batch_size=4, max_keypoints=MAX_KP, fps=30.0,
                       tracker_config=EVERY_FRAME)
    assert track.method == "sift" and len(track) == N_FRAMES
    t = SiftTracker("jax", detector="opencv", max_keypoints=MAX_KP, tracker_config=EVERY_FRAME)
    t.init(fr[0], scene["boxes"][0])
    for i in range(1, N_FRAMES):
        ok, box = t.update(fr[i])
        assert track["valid"][i] == ok
        np.testing.assert_allclose([track[k][i] for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h")], box, atol=1e-6)
        np.testing.assert_allclose([track["x_px"][i], track["y_px"][i]], _centre(box), atol=1e-6)
    np.testing.assert_allclose(track["time_s"], np.arange(N_FRAMES) / 30.0)
    # The centroid of the matched keypoints (eq. 5.1-5.4) lies on the patch.
    cen = np.c_[track["centroid_x_px"], track["centroid_y_px"]][1:]
    assert np.all(np.linalg.norm(cen - scene["centres"][1:], axis=1) < PATCH / 2)
    path = track.to_csv(tmp_path / "t.csv")
    assert path.read_text().splitlines()[0].startswith("frame,time_s,valid,x_px,y_px")
    flat = np.full_like(fr, 0.5)
    with pytest.raises(ValueError, match=r"frame 0: SiftTracker.init: box \(0\.0, 0\.0, 3\.0, 3\.0\) holds 0 SIFT"):
        track_sift(flat, (0, 0, 3, 3), detector="opencv", max_keypoints=MAX_KP)


def test_opencv_adapter_packs_opencv_sift(scene):
    img = scene["frames"][0]
    u8 = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    kp, desc = cv2.SIFT_create(nfeatures=64).detectAndCompute(u8, None)
    packed = opencv_sift(np.stack([img, np.full_like(img, np.nan)]), 64)
    n = len(kp)
    assert packed.valid[0].sum() == n and not packed.valid[1].any()  # NaN frame: none
    np.testing.assert_allclose(packed.xy[0, :n], np.array([k.pt for k in kp]) - 0.25, atol=1e-5)
    np.testing.assert_allclose(packed.scale[0, :n], [k.size / 2 for k in kp], rtol=1e-6)
    np.testing.assert_allclose(packed.angle[0, :n], np.deg2rad([k.angle for k in kp]) % (2 * np.pi), atol=1e-5)
    np.testing.assert_allclose(packed.descriptors[0, :n], desc / np.linalg.norm(desc, axis=1, keepdims=True),
                               atol=1e-6)


def test_model_from_keypoints_and_similarity():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, (50, 2)).astype(np.float32)
    kps = type("K", (), {})()
    kps.xy, kps.valid = xy, np.arange(50) % 5 != 0
    kps.scale, kps.angle = np.ones(50, np.float32), np.zeros(50, np.float32)
    kps.descriptors = rng.normal(size=(50, 128)).astype(np.float32)
    kps.response = rng.random(50).astype(np.float32)
    box = (20, 30, 40, 25)
    model = FishModel.from_keypoints(kps, box, capacity=8)
    inside = keypoints_in_box(xy, kps.valid, box)
    assert model.size == min(8, inside.sum()) and model.valid.shape == (8,)
    # The strongest keypoints inside the box, strongest first.
    best = np.flatnonzero(inside)[np.argsort(-kps.response[inside])][: model.size]
    np.testing.assert_array_equal(model.xy[: model.size], xy[best])
    np.testing.assert_allclose(model.centre, [20 + 20 - 0.5, 30 + 12.5 - 0.5])
    # Closed-form similarity recovers a known one exactly.
    th, s, t = 0.3, 1.4, np.array([5.0, -2.0])
    r = s * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    m, scale = fit_similarity(xy, xy @ r.T + t)
    np.testing.assert_allclose(m, np.hstack([r, t[:, None]]), atol=1e-9)
    assert scale == pytest.approx(s)
    with pytest.raises(ValueError, match="ratio"):
        RecognitionConfig(ratio=1.5)
    with pytest.raises(ValueError, match="contrast_percentiles"):
        RecognitionConfig(contrast_percentiles=(90.0, 10.0))
    with pytest.raises(ValueError, match="box_transform"):
        RecognitionConfig(box_transform="homography")


def test_modules_do_not_import_torch():
    code = ("import sys, fishtrack.recognition, fishtrack.sift_tracker; "
            "sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    from fishtrack.dive import open_dive
    from fishtrack.synth import make_dive

    path = make_dive(tmp_path_factory.mktemp("dive") / "clear", scenario="clear", seconds=1.5, seed=0,
                     size=(320, 240), sonar=False)
    return open_dive(path)


def test_synthetic_dive(dive):
    truth = dive.truth
    vis = truth["visible"].astype(bool)
    first = int(np.flatnonzero(vis)[0])
    box0 = tuple(float(truth[k][first]) for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h"))
    # Straight from the dive's batches (FrameBatch: times, frames, ok flags).
    track = track_sift(dive.frames(16, start=first), box0, detector="opencv", max_keypoints=MAX_KP)
    np.testing.assert_allclose(track["time_s"], truth["time_s"][first:], atol=1e-9)
    ok = track["valid"]
    centre = np.c_[truth["bbox_x"] + truth["bbox_w"] / 2 - 0.5, truth["bbox_y"] + truth["bbox_h"] / 2 - 0.5][first:]
    err = np.linalg.norm(np.c_[track["x_px"], track["y_px"]] - centre, axis=1)
    v = vis[first:]
    # The fish is ~100 px long; the box centre within 15 px of the truth box centre in
    # at least 80 % of the visible frames, and never a success on an invisible frame.
    good = ok & (np.nan_to_num(err, nan=np.inf) < 15.0)
    assert good[v].mean() >= 0.8, (ok.mean(), np.nanmedian(err))
    assert not ok[~v].any()
    assert np.nanmedian(err[ok]) < 8.0


def test_synthetic_dive_fish_removed_then_back(dive):
    """Frames with the fish painted out (truth masks + inpainting): no detection."""
    from fishtrack.synth import load_truth_masks

    truth = dive.truth
    masks = load_truth_masks(dive.path)
    frames = np.concatenate([b.frames for b in dive.frames(16, stop=12)])
    kernel = np.ones((9, 9), np.uint8)
    t = SiftTracker("jax", detector="opencv", max_keypoints=MAX_KP)
    box0 = tuple(float(truth[k][0]) for k in ("bbox_x", "bbox_y", "bbox_w", "bbox_h"))
    assert t.init(frames[0], box0)
    for i in range(1, 4):
        assert t.update(frames[i])[0]
    for i in range(4, 8):
        hole = cv2.dilate(masks[i].astype(np.uint8), kernel)
        empty = cv2.inpaint(frames[i], hole, 5, cv2.INPAINT_TELEA)
        ok, _ = t.update(empty)
        assert not ok, f"frame {i}: found a fish that was painted out"
    ok, box = t.update(frames[9])
    centre = np.array([truth["bbox_x"][9] + truth["bbox_w"][9] / 2, truth["bbox_y"][9] + truth["bbox_h"][9] / 2]) - 0.5
    assert ok and np.linalg.norm(_centre(box) - centre) < 15.0


@pytest.mark.slow
def test_backend_sift_tracks_known_sequence(scene, request):
    """The tracker with its default detector (fishtrack_jax.sift); slow: SIFT compile."""
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("slow (compiles the JAX SIFT, ~1 min on 2 cores): run with -m slow")
    tracker = SiftTracker("jax", max_keypoints=MAX_KP)
    assert tracker.init(scene["frames"][0], scene["boxes"][0])
    for i in range(1, N_FRAMES):
        ok, box = tracker.update(scene["frames"][i])
        assert ok, tracker.last.reason
        assert np.linalg.norm(_centre(box) - scene["centres"][i]) < 1.5


def test_verify_similarity_recovers_pose_and_rejects_outliers():
    from fishtrack.recognition import verify_similarity

    rng = np.random.default_rng(3)
    src = rng.uniform(0, 60, (20, 2))
    th, s, t = 0.2, 1.3, np.array([30.0, -5.0])
    r = s * np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    dst = src @ r.T + t + rng.normal(0, 0.3, src.shape)
    dst[:5] += rng.uniform(15, 40, (5, 2))  # five gross outliers, two of them in the seed
    seed = np.zeros(20, bool)
    seed[3:12] = True
    m, inliers = verify_similarity(src, dst, seed, np.ones(20, bool), 2.0)
    np.testing.assert_array_equal(inliers, np.arange(20) >= 5)  # outliers out, the rest joined
    # 0.3 px noise on 15 points: the linear part within 0.02, the shift (at the origin,
    # outside the points) within 0.2 px.
    np.testing.assert_allclose(m[:, :2], r, atol=0.02)
    np.testing.assert_allclose(m[:, 2], t, atol=0.2)
    # Too few agreeing matches: not verified.
    assert verify_similarity(src, dst, seed, np.arange(20) < 7, 2.0, min_inliers=3) is None


def test_collinear_matches_verify_as_similarity():
    # A thin fish: keypoints on one line. The affine is unconstrained across the line, so
    # its verification fails; the similarity (shift, rotation, scale) is fully determined.
    n = 6
    xy = np.c_[np.linspace(40, 100, n), np.full(n, 60.0)].astype(np.float32)
    rng = np.random.default_rng(1)
    desc = rng.random((n, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    model_kp = type("K", (), dict(xy=xy, scale=np.full(n, 2.0, np.float32), angle=np.zeros(n, np.float32),
                                 descriptors=desc, valid=np.ones(n, bool)))
    moved = type("K", (), dict(xy=(xy * 1.1 + np.array([5.0, 3.0])).astype(np.float32),
                               scale=np.full(n, 2.2, np.float32), angle=np.zeros(n, np.float32),
                               descriptors=desc, valid=np.ones(n, bool)))
    box = (35, 50, 70, 20)
    for fallback in (True, False):
        r = Recogniser("jax", RecognitionConfig(similarity_fallback=fallback, model_region="box"))
        model = FishModel.from_keypoints(model_kp, box, 16, "box")
        res = r.recognise(model, moved)
        if fallback:
            assert res.ok and res.pose == "similarity" and res.n_inliers == n, res.reason
            assert res.scale == pytest.approx(1.1, abs=1e-4)
            np.testing.assert_allclose(res.centre, 1.1 * model.centre + [5.0, 3.0], atol=1e-3)
        else:
            assert not res.ok
