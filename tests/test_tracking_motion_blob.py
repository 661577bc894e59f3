"""The moving-blob measurement (fishtrack.tracking.motion_blob) against exact synthetic truth.

A textured background (scikit-image's brick photograph, or a seeded random texture where
scikit-image's data is absent) is rendered under a known camera homography per frame; a
patch of another texture moves over it on a known path. The truth is the patch's rendered
box, computed here independently of the module; the camera's motion is the exact homography.
"""

import dataclasses
import math

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.motion_blob import (MotionBackground, box_iou, choose_blob, clip_blobs, moving_blobs,
                                            motion_residual, noise_floor)
from fishtrack.tracking.motion_filter import FishMotionFilter

W, H = 200, 150
PATCH = (24, 14)  # (w, h) of the moving patch, px


def _texture(seed: int, shape) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.5)
    t = (t - t.min()) / (t.max() - t.min())
    return (0.2 + 0.6 * t).astype(np.float32)


def _camera(k: int) -> np.ndarray:
    """Frame 0 → frame k: a slow pan (1.3, −0.7 px/frame) with a small rotation about the centre."""
    a = math.radians(0.15 * k)
    c, s = math.cos(a), math.sin(a)
    cx, cy = W / 2, H / 2
    rot = np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0, 0, 1.0]])
    return np.array([[1, 0, 1.3 * k], [0, 1, -0.7 * k], [0, 0, 1.0]]) @ rot


def _scene(n: int, patch_path):
    """Frames (n, H, W) float32 and the patch's true boxes (n, 4) (x, y, w, h), corner convention."""
    import cv2

    base = _texture(1, (H + 80, W + 80))
    # Base pixel (i, j) sits at frame-0 pixel (i - 40, j - 40).
    shift = np.array([[1, 0, -40], [0, 1, -40], [0, 0, 1.0]])
    patch = _texture(7, PATCH[::-1]) * 0.5 + 0.45  # brighter than the rock
    frames, boxes = [], []
    for k in range(n):
        bg = cv2.warpPerspective(base, _camera(k) @ shift, (W, H), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
        x, y = patch_path(k)
        if x is not None:
            bg[y:y + PATCH[1], x:x + PATCH[0]] = patch
        frames.append(bg)
        boxes.append((x, y, PATCH[0], PATCH[1]))
    return np.stack(frames), np.array(boxes, np.float64)


def _step_homography(k: int) -> np.ndarray:
    return _camera(k) @ np.linalg.inv(_camera(k - 1))


CFG = TrackerConfig(motion_blob=True)
#: The blob's round-12 settings (benchmarks/bench_tracker_baselines.py BLOB_ROUND12, off by
#: default: judged worse on the real tracks; docs/tracking.md).
ROUND12 = dict(blob_protect_box=True, blob_stable_lag=3, blob_close_fraction=0.3, blob_fill_holes=True,
               blob_merge_area_ratio=1.4, blob_merge_coast_frames=30)
CFG12 = TrackerConfig(motion_blob=True, **ROUND12)


def _run(frames, boxes=None):
    """The background carried over ``frames`` with the exact homography, as the tracker
    runs it: each frame the blob at the patch's (true) centre is chosen and blended in as
    the fish (slowly). Returns the last residual."""
    bg = MotionBackground(frames[0], CFG)
    res = None
    for k in range(1, len(frames)):
        res = bg.carry(frames[k], _step_homography(k))
        mask, origin = None, (0, 0)
        if boxes is not None:
            blobs = moving_blobs(res, noise_floor(res, CFG), (0, 0, W, H), 3, CFG.blob_capacity)
            c = choose_blob(blobs, boxes[k][:2] + boxes[k][2:] / 2 - 0.5, PATCH, 15.0, PATCH[0] * PATCH[1], CFG)
            if c.index >= 0:
                mask, origin = blobs.mask(c.index), blobs.origin
        bg.blend(mask, origin)
    return res


def test_a_moving_patch_is_one_blob_with_its_box():
    frames, boxes = _scene(10, lambda k: (40 + 6 * k, 60 + 3 * k))
    res = _run(frames, boxes)
    floor = noise_floor(res, CFG)
    blobs = moving_blobs(res, floor, (0, 0, W, H), close_px=3, capacity=CFG.blob_capacity)
    assert blobs.valid.any()
    truth = boxes[-1]
    # The largest blob is the patch: its box within 3 px of the truth on every side.
    got = blobs.boxes[0]
    np.testing.assert_allclose(got[:2], truth[:2], atol=3)
    np.testing.assert_allclose(got[:2] + got[2:], truth[:2] + truth[2:], atol=3)
    # Nothing else of its size: the rock carried by the exact homography leaves no blob.
    assert not np.any(blobs.valid[1:] & (blobs.areas[1:] > 0.1 * PATCH[0] * PATCH[1]))
    # choose_blob takes it from a prediction near it.
    pred = truth[:2] + truth[2:] / 2 - 0.5 + np.array([3.0, -2.0])
    choice = choose_blob(blobs, pred, PATCH, gate=15.0, expected_area=PATCH[0] * PATCH[1], config=CFG)
    assert choice.index == 0 and choice.reason == ""
    assert blobs.contains(0, [pred]).all()


def test_a_still_scene_gives_no_blob():
    frames, _ = _scene(8, lambda k: (None, None))  # no patch: only the pan
    res = _run(frames)
    blobs = moving_blobs(res, noise_floor(res, CFG), (0, 0, W, H), close_px=3, capacity=CFG.blob_capacity)
    assert not blobs.valid.any(), blobs.areas[blobs.valid]
    choice = choose_blob(blobs, (100.0, 70.0), PATCH, 20.0, 300.0, CFG)
    assert choice.index == -1 and "no moving blob" in choice.reason


def test_a_patch_that_stops_is_absorbed_and_gives_no_blob():
    # Moves for 6 frames, then stays: blob_fish_frames (20) frames later it is background.
    frames, boxes = _scene(6 + CFG.blob_fish_frames + 3, lambda k: (40 + 5 * min(k, 6), 60))
    res = _run(frames, boxes)
    blobs = moving_blobs(res, noise_floor(res, CFG), (0, 0, W, H), close_px=3, capacity=CFG.blob_capacity)
    assert not np.any(blobs.valid & (blobs.areas > 0.25 * PATCH[0] * PATCH[1]))


def _residual_with(boxes):
    r = np.zeros((H, W), np.float32)
    for x, y, w, h in boxes:
        r[y:y + h, x:x + w] = 0.5
    return r


def test_two_similar_blobs_identity_by_prediction():
    a, b = (30, 50, 24, 12), (90, 56, 24, 12)
    loose = dataclasses.replace(CFG, blob_min_iou=0.0)  # two disjoint boxes cannot both overlap one by 0.5
    blobs = moving_blobs(_residual_with([a, b]), 0.1, (0, 0, W, H), close_px=1, capacity=4)
    assert blobs.valid.sum() == 2
    for truth in (a, b):
        pred = np.array([truth[0] + 12 - 0.5 + 2, truth[1] + 6 - 0.5])
        c = choose_blob(blobs, pred, (24, 12), gate=40.0, expected_area=288.0, config=CFG)
        np.testing.assert_array_equal(c.box, truth)
    # The appearance breaks a tie: the prediction half-way, b correlating better.
    mid = np.array([71.5, 58.5])
    ncc = np.where(np.all(blobs.boxes == np.array(b, float), axis=1), 0.9, 0.1)
    c = choose_blob(blobs, mid, (24, 12), gate=60.0, expected_area=288.0, config=loose, appearance=ncc)
    np.testing.assert_array_equal(c.box, b)


def test_merged_blobs_are_ambiguous_and_choose_none():
    # Two fish touching: one blob twice as long as one fish.
    merged = moving_blobs(_residual_with([(30, 50, 24, 12), (54, 52, 24, 12)]), 0.1, (0, 0, W, H), 1, 4)
    assert merged.valid.sum() == 1
    c = choose_blob(merged, (41.5, 55.5), (24, 12), gate=30.0, expected_area=288.0, config=CFG)
    assert c.index == -1 and c.ambiguous and "merged" in c.reason
    # Clipped to the predicted box grown by 1.3, the part under the prediction is one fish's
    # size, but the merge test looks at the whole blob: still ambiguous.
    clipped = clip_blobs(merged, (41.5 + 0.5 - 15.6, 55.5 + 0.5 - 7.8, 31.2, 15.6))
    assert clipped.boxes[0][2] <= 32
    c = choose_blob(clipped, (41.5, 55.5), (24, 12), 30.0, 288.0, CFG, whole=merged)
    assert c.ambiguous


def test_clip_blobs_recomputes_boxes_exactly():
    blobs = moving_blobs(_residual_with([(30, 50, 40, 10)]), 0.1, (10, 20, 150, 100), 1, 4)
    assert blobs.origin == (10, 20)
    clipped = clip_blobs(blobs, (35, 40, 20, 40))
    np.testing.assert_array_equal(clipped.boxes[0], (35, 50, 20, 10))
    assert clipped.areas[0] == 200
    np.testing.assert_allclose(clipped.centroids[0], (44.5, 54.5))
    gone = clip_blobs(blobs, (150, 0, 10, 10))
    assert not gone.valid.any()


def test_box_iou_against_hand_values():
    np.testing.assert_allclose(box_iou(np.array([[0, 0, 10, 10], [5, 0, 10, 10], [20, 20, 1, 1]]), (0, 0, 10, 10)),
                               [1.0, 50 / 150, 0.0])


def test_residual_ignores_a_one_pixel_misregistration_and_a_brightness_change():
    import cv2

    base = cv2.GaussianBlur(_texture(3, (H, W)), (0, 0), 1.0)
    moved = np.roll(base, 1, axis=1) + np.float32(0.05)
    r = motion_residual(moved, base, tolerance_px=1)
    assert float(np.percentile(r, 99.5)) < 0.01
    # Without the neighbourhood the same shift leaves residual on the texture.
    assert float(np.percentile(motion_residual(moved, base, tolerance_px=0), 99)) > 0.01


def test_aspect_update_moves_in_log():
    f = FishMotionFilter((50.0, 50.0), (40.0, 100.0), velocity_sd=1.0, velocity_noise=0.1)
    f.update_aspect(0.4, 0.5)
    assert math.isclose(f.aspect, math.sqrt(2.5 * 0.4))
    f.update_aspect(float("nan"), 0.5)
    assert math.isclose(f.aspect, 1.0)


@pytest.mark.parametrize("field, value", [("blob_background_rate", -0.1), ("blob_area_ratio", 1.0),
                                          ("blob_capacity", 0), ("blob_shape_rate", 1.5)])
def test_bad_blob_settings_raise(field, value):
    with pytest.raises(ValueError, match="blob settings"):
        TrackerConfig(**{field: value})


def _turning_scene(n: int):
    """A textured ellipse turning from upright (26 × 64) to level (64 × 26) while it moves,
    over the panning rock; frames (n, H2, W2) uint8 and its true boxes (tight box of the mask)."""
    import cv2

    w2, h2 = 320, 240
    base = _texture(1, (h2 + 80, w2 + 80))
    skin = _texture(9, (h2, w2)) * 0.5 + 0.45
    shift = np.array([[1, 0, -40], [0, 1, -40], [0, 0, 1.0]])
    frames, boxes = [], []
    for k in range(n):
        bg = cv2.warpPerspective(base, _camera(k) @ shift, (w2, h2), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
        t = min(k / (n - 1), 1.0)
        ax, ay = 13 + 19 * t, 32 - 19 * t
        cx, cy = 120 + 2.5 * k, 130 - 1.0 * k
        yy, xx = np.mgrid[0:h2, 0:w2]
        m = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1.0
        bg[m] = skin[m]
        rr, cc = np.nonzero(m)
        frames.append(np.clip(np.rint(bg * 255), 0, 255).astype(np.uint8))
        boxes.append((cc.min(), rr.min(), cc.max() - cc.min() + 1, rr.max() - rr.min() + 1))
    return np.stack(frames), np.array(boxes, np.float64)


@pytest.mark.slow
def test_tracker_box_turns_with_the_fish():
    # The default box keeps its init aspect; with the blob (round-12 settings) it follows the turn.
    from fishtrack import SiftTracker

    frames, boxes = _turning_scene(24)
    ious = {}
    for blob in (False, True):
        t = SiftTracker(detector="opencv", tracker_config=TrackerConfig(motion_blob=blob, precompile_shapes=False,
                                                                        **(ROUND12 if blob else {})))
        t.init(frames[0], boxes[0])
        got = []
        for k in range(1, len(frames)):
            ok, box = t.update(frames[k])
            got.append(box_iou(np.array([box]), boxes[k])[0] if ok else 0.0)
        ious[blob] = np.array(got)
    assert ious[True][-5:].min() >= 0.6, ious[True]
    assert ious[True].mean() > ious[False].mean() + 0.1, (ious[True].mean(), ious[False].mean())


def _slow_patch_run(protect: bool, n: int = 9):
    """A patch moving a tenth of its width a frame from where the box was drawn (frame 0),
    the background carried as the tracker carries it: the box's pixels unknown at first
    and, until a blob is chosen, the box standing for the fish's mask (the tracker takes
    its ellipse: a fish is no rectangle; this patch is, so here its whole box)."""
    frames, boxes = _scene(n, lambda k: (60 + int(round(2.4 * k)), 70))
    x, y, w, h = boxes[0].astype(int)
    unknown = (np.ones((h, w), bool), (x, y)) if protect else None
    cfg = CFG12 if protect else CFG
    bg = MotionBackground(frames[0], cfg, unknown=unknown)
    res = None
    for k in range(1, n):
        res = bg.carry(frames[k], _step_homography(k))
        bx, by, bw, bh = boxes[k].astype(int)
        bg.blend(np.ones((bh, bw), bool), (bx, by)) if protect else bg.blend()
    return res, boxes[-1]


def test_the_first_background_holds_no_fish():
    # The box drawn on the fish at frame 0 holds the fish: its slow interior must not be
    # taken into the background, and the rock it uncovers must not stay a ghost.
    res, truth = _slow_patch_run(protect=True)
    blobs = moving_blobs(res, noise_floor(res, CFG), (0, 0, W, H), close_px=3, capacity=CFG.blob_capacity)
    got = blobs.boxes[0]
    np.testing.assert_allclose(got[1], truth[1], atol=3)
    np.testing.assert_allclose(got[:2] + got[2:], truth[:2] + truth[2:], atol=3)
    # Its left end lies on its own first place (x < 84): there the background is the
    # patch of frame 0, and its own texture moved 19 px gives residual only in part.
    assert truth[0] - 3 <= got[0] <= 84 + 3, got
    assert blobs.areas[0] >= 0.5 * PATCH[0] * PATCH[1], blobs.areas[0]
    # No ghost where the patch started (frame 0's box, 19 px behind it now).
    assert not np.any(blobs.valid[1:] & (blobs.areas[1:] > 0.1 * PATCH[0] * PATCH[1])), blobs.areas[blobs.valid]
    # Without it (the first frame taken as background, nothing kept) the patch is no blob of its size.
    res0, _ = _slow_patch_run(protect=False)
    b0 = moving_blobs(res0, noise_floor(res0, CFG), (0, 0, W, H), close_px=3, capacity=CFG.blob_capacity)
    assert not b0.valid.any() or b0.areas[0] < 0.6 * PATCH[0] * PATCH[1], b0.areas[b0.valid]


def test_ellipse_mask_against_the_inscribed_ellipse():
    from fishtrack.tracking.motion_blob import ellipse_mask

    mask, origin = ellipse_mask((10.0, 20.0, 30.0, 12.0), (100, 120))
    assert origin == (10, 20) and mask.shape == (12, 30)
    yy, xx = np.mgrid[20:32, 10:40]
    want = ((xx - 24.5) / 15.0) ** 2 + ((yy - 25.5) / 6.0) ** 2 <= 1.0
    np.testing.assert_array_equal(mask, want)
    clipped, o2 = ellipse_mask((-10.0, -4.0, 30.0, 12.0), (100, 120))
    assert o2 == (0, 0) and clipped.shape == (8, 20)
    off, _ = ellipse_mask((200.0, 0.0, 10.0, 10.0), (100, 120))
    assert off.size == 0


def _crossing_scene(n: int):
    """Two similar textured ellipses (61 × 25 px) swimming at each other 4 px/frame over the
    panning rock, the other one 6 px lower and in front: they overlap on frames ~15–30.
    Frames (n, 240, 320) uint8 and the target's true boxes (tight box of its mask)."""
    import cv2

    w2, h2 = 320, 240
    base = _texture(1, (h2 + 80, w2 + 80))
    skins = [_texture(s, (h2, w2)) * 0.5 + 0.45 for s in (9, 11)]
    shift = np.array([[1, 0, -40], [0, 1, -40], [0, 0, 1.0]])
    yy, xx = np.mgrid[0:h2, 0:w2]
    frames, boxes = [], []
    for k in range(n):
        bg = cv2.warpPerspective(base, _camera(k) @ shift, (w2, h2), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
        target = None
        for i, (cx, cy) in enumerate([(70 + 4.0 * k, 120.0), (250 - 4.0 * k, 126.0)]):
            m = ((xx - cx) / 30) ** 2 + ((yy - cy) / 12) ** 2 <= 1.0
            bg[m] = skins[i][m]
            if i == 0:
                target = m
        rr, cc = np.nonzero(target)
        frames.append(np.clip(np.rint(bg * 255), 0, 255).astype(np.uint8))
        boxes.append((cc.min(), rr.min(), cc.max() - cc.min() + 1, rr.max() - rr.min() + 1))
    return np.stack(frames), np.array(boxes, np.float64)


@pytest.mark.slow
def test_a_similar_fish_crossing_does_not_take_the_track():
    # Identity through a merge: while the two blobs are one, the box coasts on the motion
    # filter; when they part, the blob at the prediction is the target's.
    from fishtrack import SiftTracker

    frames, boxes = _crossing_scene(45)
    inside = {}
    for coast in (0, 30):
        t = SiftTracker(detector="opencv", tracker_config=TrackerConfig(
            motion_blob=True, precompile_shapes=False, **{**ROUND12, "blob_merge_coast_frames": coast}))
        t.init(frames[0], boxes[0])
        got = []
        for k in range(1, len(frames)):
            ok, box = t.update(frames[k])
            c = np.array(box[:2]) + np.array(box[2:]) / 2 if ok else np.full(2, np.nan)
            b = boxes[k]
            got.append(bool(ok and b[0] <= c[0] <= b[0] + b[2] and b[1] <= c[1] <= b[1] + b[3]))
        inside[coast] = np.array(got)
    assert inside[30].mean() >= 0.95 and inside[30][-10:].all(), inside[30]
    # Handed to the keypoints / figure motion / template at the merge, the box stays behind.
    assert inside[0][-10:].mean() <= 0.5, inside[0]


def test_an_area_jump_against_the_last_blob_is_a_merge():
    # A blob no longer than 1.6 box sides but with twice the last blob's area: two fish.
    blobs = moving_blobs(_residual_with([(30, 50, 30, 24)]), 0.1, (0, 0, W, H), 1, 4)
    assert blobs.areas[0] == 720
    args = ((44.5, 61.5), (30, 24), 30.0, 700.0)
    plain = choose_blob(blobs, *args, CFG12)
    assert plain.index == 0  # no reference yet: the side test alone
    c = choose_blob(blobs, *args, CFG12, fish_area=360.0)
    assert c.index == -1 and c.ambiguous and "merged" in c.reason
    assert choose_blob(blobs, *args, CFG12, fish_area=600.0).index == 0  # 1.2×: not a merge
    assert choose_blob(blobs, *args, CFG, fish_area=360.0).index == 0  # the default (math.inf): off
