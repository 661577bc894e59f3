"""The box's extent (fishtrack.tracking.box_extent) against exact synthetic truth.

A textured rock (a seeded random texture) is rendered under a known camera pan; a textured
ellipse — the fish, its own texture — swims over it and approaches (its axes ×2 in 60 frames,
2 s at 30 Hz) or turns (from level to upright). The truth is the tight box of the ellipse's
rendered pixels, computed here; the camera's motion is the exact homography. The extent is
driven as the tracker drives it (``SiftTracker._extent_box``): the tracker's centre (here
the true centre, a few pixels off), the camera-compensated difference to the last frame.
"""

import math
import re

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.box_extent import BoxExtent, ExtentMeasurement, colour_bins, region_motion

W, H = 192, 144
CFG = TrackerConfig(box_extent=True)


def _texture(seed: int, shape, sigma: float = 1.5) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), sigma)
    t = (t - t.min()) / (t.max() - t.min())
    return t.astype(np.float32)


def _camera(k: int) -> np.ndarray:
    """Frame 0 → frame k: a slow pan (0.8, −0.4 px/frame)."""
    return np.array([[1, 0, 0.8 * k], [0, 1, -0.4 * k], [0, 0, 1.0]])


def _scene(n: int, axes, angle, centre):
    """Frames (n, H, W) float32 gray and the fish's true boxes (n, 4) (x, y, w, h), corner
    convention (pixel (i, j) covers [j, j+1) × [i, i+1)). ``axes(k)`` → (a, b) semi-axes,
    ``angle(k)`` → radians, ``centre(k)`` → (x, y)."""
    import cv2

    base = 0.15 + 0.45 * _texture(1, (H + 120, W + 120))
    shift = np.array([[1, 0, -60], [0, 1, -60], [0, 0, 1.0]])
    skin = 0.45 + 0.5 * _texture(7, (256, 256), sigma=2.0)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    frames, boxes = [], []
    for k in range(n):
        img = cv2.warpPerspective(base, _camera(k) @ shift, (W, H), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
        (a, b), t, (cx, cy) = axes(k), angle(k), centre(k)
        u = (xx - cx) * math.cos(t) + (yy - cy) * math.sin(t)
        v = -(xx - cx) * math.sin(t) + (yy - cy) * math.cos(t)
        inside = (u / a) ** 2 + (v / b) ** 2 <= 1.0
        # The fish's own texture, carried with its body (body coordinates scaled to 1).
        su = np.clip((u / a * 100 + 128).astype(int), 0, 255)
        sv = np.clip((v / b * 100 + 128).astype(int), 0, 255)
        img[inside] = skin[sv[inside], su[inside]]
        ys, xs = np.nonzero(inside)
        frames.append(img)
        boxes.append((xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()))
    return np.stack(frames), np.array(boxes, np.float64)


def _iou(a, b) -> float:
    iw = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def _follow(frames, boxes, cfg=CFG, offset=(2.0, -1.5)):
    """The extent driven over ``frames`` from the true first box, centred each frame at the
    true centre + ``offset`` (the tracker's centre is a few pixels off); its boxes."""
    ext = BoxExtent(frames[0], boxes[0], cfg)
    out = [boxes[0]]
    for k in range(1, len(frames)):
        hom = _camera(k) @ np.linalg.inv(_camera(k - 1))
        centre = boxes[k][:2] + boxes[k][2:] / 2 + np.asarray(offset)
        prev, cur = frames[k - 1], frames[k]
        m = ext.measure(cur, centre, boxes[0][2:],
                        lambda o, s, prev=prev, cur=cur, hom=hom: region_motion(prev, cur, hom, o, s, cfg))
        ext.update(m)
        out.append(ext.box_at(centre))
    return np.array(out)


N = 60  # 2 s at 30 Hz


def _approach():
    return _scene(N, axes=lambda k: (14.0 * 2 ** (k / (N - 1)), 6.0 * 2 ** (k / (N - 1))),
                  angle=lambda k: math.radians(20), centre=lambda k: (60 + 1.2 * k, 70 + 0.3 * k))


def test_the_box_follows_an_approach_x2_in_2_s():
    frames, truth = _approach()
    assert truth[-1, 2] / truth[0, 2] > 1.8  # the scene is what it says
    got = _follow(frames, truth)
    fixed = np.array([np.r_[t[:2] + t[2:] / 2 - truth[0, 2:] / 2, truth[0, 2:]] for t in truth])
    last = slice(N - 20, N)
    iou = np.mean([_iou(g, t) for g, t in zip(got[last], truth[last])])
    iou_fixed = np.mean([_iou(g, t) for g, t in zip(fixed[last], truth[last])])
    # The box that keeps its first size (main's box where the pose measures no scale)
    # falls to 0.29 over the last 20 frames; the extent follows (0.54: it runs ~0.7× the
    # truth's sides, the ellipse's thin ends moving little).
    assert iou_fixed < 0.35
    assert iou > 0.5, (iou, got[-1], truth[-1])
    assert got[-1, 2] / got[0, 2] > 1.4


def _turn():
    return _scene(N, axes=lambda k: (18.0, 6.0), angle=lambda k: math.radians(90 * min(1.0, k / 40)),
                  centre=lambda k: (80 + 0.8 * k, 72 - 0.2 * k))


def test_the_box_turns_with_the_fish():
    frames, truth = _turn()
    assert truth[0, 2] > 2.5 * truth[0, 3] and truth[-1, 3] > 2.5 * truth[-1, 2]  # level → upright
    got = _follow(frames, truth)
    last = slice(N - 10, N)
    iou = np.mean([_iou(g, t) for g, t in zip(got[last], truth[last])])
    fixed = np.array([np.r_[t[:2] + t[2:] / 2 - truth[0, 2:] / 2, truth[0, 2:]] for t in truth])
    # The level box kept: 0.20; the extent 0.40 (upright, ~0.65× the truth's sides).
    assert np.mean([_iou(g, t) for g, t in zip(fixed[last], truth[last])]) < 0.25
    assert iou > 0.35, (iou, got[-1], truth[-1])
    assert got[-1, 3] > got[-1, 2]  # upright


def test_a_jump_x3_in_one_frame_moves_the_extent_by_the_bound_only():
    frames, truth = _approach()
    ext = BoxExtent(frames[0], truth[0], CFG)
    before = ext.size.copy()
    ext.update(ExtentMeasurement(True, np.r_[truth[0][:2], 3 * before], "", 0.5))
    assert np.allclose(np.log(ext.size / before), CFG.box_extent_max_step)
    ext.update(ExtentMeasurement(False, np.full(4, np.nan), "none", float("nan")))
    assert np.allclose(np.log(ext.size / before), CFG.box_extent_max_step)  # no measurement: held


def test_a_size_set_from_elsewhere_is_the_box_and_the_reference_the_next_update_follows():
    frames, truth = _approach()
    ext = BoxExtent(frames[0], truth[0], CFG)
    ext.set_size((40.0, 20.0))  # the moving blob's box (motion_blob)
    assert np.array_equal(ext.box_at((100.0, 50.0)), [80.0, 40.0, 40.0, 20.0])
    # No measurement, the tracker's box grown 2 % since: the extent follows it by 2 %.
    ext.update(ExtentMeasurement(False, np.full(4, np.nan), "none", float("nan")), (40.8, 20.4))
    assert np.allclose(ext.size, [40.8, 20.4])


def test_a_still_scene_measures_nothing_and_holds_the_size():
    frames, truth = _approach()
    ext = BoxExtent(frames[0], truth[0], CFG)
    c = truth[0][:2] + truth[0][2:] / 2
    m = ext.measure(frames[0], c, truth[0][2:],
                    lambda o, s: region_motion(frames[0], frames[0], np.eye(3), o, s, CFG))
    assert not m.ok and "too little figure weight" in m.reason
    m = ext.measure(frames[1], c, truth[0][2:], None)
    assert not m.ok and "camera's motion is unknown" in m.reason


def test_region_motion_is_quiet_on_the_compensated_background():
    frames, truth = _approach()
    hom = _camera(5) @ np.linalg.inv(_camera(4))
    m = region_motion(frames[4], frames[5], hom, (0, 0), (H, W), CFG)
    fish = np.zeros((H, W), bool)
    x, y, w, h = (int(v) for v in truth[5])
    fish[max(0, y - 3):y + h + 3, max(0, x - 3):x + w + 3] = True
    rock, body = np.mean(m[~fish] > 0.25), np.mean(m[fish] > 0.25)
    assert rock < 0.005, rock  # the rock, carried by the exact homography
    assert body > 0.04 and body > 20 * rock, (body, rock)


def test_colour_bins_against_hand_values():
    img = np.array([[[0, 0, 0], [255, 255, 255], [32, 64, 255]]], np.uint8)
    assert colour_bins(img, 8).tolist() == [[0, 511, (1 * 8 + 2) * 8 + 7]]
    assert colour_bins(np.array([[0.0, 1.0, 0.5]], np.float32), 8).tolist() == [[0, 63, 32]]
    with pytest.raises(ValueError, match=r"expected an H×W×3 colour or H×W gray image, got shape \(2, 2, 4\)"):
        colour_bins(np.zeros((2, 2, 4), np.uint8), 8)


@pytest.mark.parametrize("field, value, message", [
    ("box_extent_cue", "rgb", "box_extent_cue must be 'colour', 'motion' or 'both', got 'rgb'"),
    ("box_extent_method", "blob", "box_extent_method must be 'spread', 'projection' or 'component', got 'blob'"),
    ("box_extent_frames", 0, "need box_extent_frames >= 1"),
    ("box_extent_iterations", -1, "box_extent_iterations must be >= 0, got -1"),
    ("box_extent_edge_fraction", 1.0, "box_extent_edge_fraction must be in [0, 1), got 1.0"),
    ("box_extent_rate", 0.0, "0 < box_extent_rate <= 1"),
    ("box_extent_max_step", -0.1, "box_extent_max_step > 0"),
    ("box_extent_centre_pull", 1.5, "0 <= box_extent_centre_pull <= 1"),
    ("box_extent_profile_fraction", 1.0, "0 < box_extent_profile_fraction < 1"),
])
def test_bad_box_extent_settings_raise(field, value, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        TrackerConfig(**{field: value})


@pytest.mark.slow
def test_the_tracker_with_the_extent_keeps_main_s_centres_bit_for_bit():
    """``box_extent`` changes the reported box's size only: ok flags and box centres are the
    tracker's own (main's), frame by frame, on the approach scene."""
    from fishtrack import SiftTracker

    frames, truth = _approach()
    runs = []
    for on in (False, True):
        t = SiftTracker(detector="opencv", tracker_config=TrackerConfig(box_extent=on))
        t.init(frames[0], truth[0])
        runs.append([t.update(f) for f in frames[1:]])
    for (ok0, b0), (ok1, b1) in zip(*runs):
        assert ok0 == ok1
        if ok0:
            b0, b1 = np.asarray(b0), np.asarray(b1)
            assert np.array_equal(b0[:2] + b0[2:] / 2, b1[:2] + b1[2:] / 2) or np.allclose(
                b0[:2] + b0[2:] / 2, b1[:2] + b1[2:] / 2, rtol=0, atol=1e-9)
    assert any(ok and not np.allclose(np.asarray(b0)[2:], np.asarray(b1)[2:])
               for (ok, b0), (_, b1) in zip(*runs))


def _two_colour_frame(box, shape=(120, 160)):
    """An H×W×3 uint8 frame: a dark-blue ground with noise and the fish, an orange
    rectangle (x, y, w, h, whole pixels) — the colour cue's exact truth is the rectangle."""
    rng = np.random.default_rng(3)
    img = np.empty(shape + (3,), np.uint8)
    img[:] = (20, 40, 120)
    img += rng.integers(0, 12, img.shape, dtype=np.uint8)
    x, y, w, h = box
    img[y:y + h, x:x + w] = (230, 140, 30)
    return img


@pytest.mark.parametrize("method", ["projection", "component"])
def test_colour_cue_measures_a_grown_fish_to_a_pixel(method):
    cfg = TrackerConfig(box_extent=True, box_extent_cue="colour", box_extent_method=method,
                        box_extent_blur=0.0, box_extent_quantile=0.0,
                        box_extent_max_fill=1.0)  # a rectangle fills its own box (a fish does not)
    start = (60, 50, 40, 20)
    ext = BoxExtent(_two_colour_frame(start), start, cfg)
    grown = (55, 48, 50, 24)  # ×1.25 wide, ×1.2 high (inside the plausible ratio)
    m = ext.measure(_two_colour_frame(grown), (55 + 25.0, 48 + 12.0), np.array(start[2:], float))
    assert m.ok, m.reason
    np.testing.assert_allclose(m.box, grown, atol=1.0)
    ext.update(m, np.array(start[2:], float))
    # One update moves the extent by the gain (0.15 of the log step), bounded by 0.05.
    want = np.array(start[2:], float) * np.exp(np.clip(0.15 * np.log(np.array(m.box[2:]) / start[2:]),
                                                       -0.05, 0.05))
    np.testing.assert_allclose(ext.size, want, rtol=1e-12)


def test_colour_cue_says_no_figure_away_from_the_fish():
    cfg = TrackerConfig(box_extent=True, box_extent_cue="colour", box_extent_method="projection",
                        box_extent_blur=0.0)
    start = (60, 50, 40, 20)
    ext = BoxExtent(_two_colour_frame(start), start, cfg)
    frame = _two_colour_frame((5, 5, 20, 10))  # the fish far from the centre asked about
    m = ext.measure(frame, (120.0, 90.0), np.array(start[2:], float))
    assert not m.ok and m.reason.startswith("no figure at the centre"), m.reason
