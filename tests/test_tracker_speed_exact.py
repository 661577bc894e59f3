"""The tracker's speed-ups that must not change a result: each equals the plain computation.

* :func:`fishtrack.tracking.camera_motion.camera_carried_keypoints` (the figure/ground test of a
  frame's keypoints, matching only those with a camera-carried neighbour) against matching
  every keypoint with OpenCV's brute-force matcher and testing each match's displacement;
* :class:`fishtrack.tracking.search_window.StretchedFrame` (the contrast stretch applied to a
  window's crop only) against stretching the whole frame with numpy and cropping it;
* :func:`fishtrack.keypoints.from_cv2_keypoints` (whole-array conversion) against the
  per-keypoint formulas on OpenCV's own keypoints of a real photograph.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fishtrack.keypoints import from_cv2_keypoints
from fishtrack.tracking.camera_motion import apply_homography, camera_carried_keypoints
from fishtrack.tracking.search_window import SearchWindow, StretchedFrame, WindowDetector

cv2 = pytest.importorskip("cv2")


class _Kps:
    def __init__(self, xy, desc, valid):
        self.xy, self.descriptors, self.valid = xy.astype(np.float32), desc.astype(np.float32), valid


def _reference_carried(kps, prev, hom, ground_px, ratio):
    """Every valid keypoint matched (BFMatcher k=2, ratio test), then the displacement test."""
    out = np.zeros(len(kps.valid), bool)
    ia, ib = np.flatnonzero(kps.valid), np.flatnonzero(prev.valid)
    if len(ia) == 0 or len(ib) < 2:
        return out
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(kps.descriptors[ia], prev.descriptors[ib], k=2)
    for i, (m0, m1) in zip(ia, knn):
        if not m0.distance < ratio * m1.distance:
            continue
        p = prev.xy[ib[m0.trainIdx]].astype(np.float64)
        q = hom @ np.array([p[0], p[1], 1.0])
        out[i] = math.hypot(kps.xy[i, 0] - q[0] / q[2], kps.xy[i, 1] - q[1] / q[2]) < ground_px
    return out


def _scene(seed: int, n_prev: int = 300, n_cur: int = 260, carried: int = 150):
    """prev keypoints; the current frame holds ``carried`` of them moved by a homography
    (descriptors slightly perturbed, positions within ±1 px of the exact motion) and new ones."""
    rng = np.random.default_rng(seed)
    hom = np.array([[1.01, 0.02, 5.3], [-0.015, 0.99, -3.1], [1e-5, -2e-5, 1.0]])
    p_xy = rng.uniform(0, 640, (n_prev, 2))
    p_desc = rng.random((n_prev, 128)) ** 3
    p_desc /= np.linalg.norm(p_desc, axis=1, keepdims=True)
    pick = rng.choice(n_prev, carried, replace=False)
    c_xy = np.concatenate([apply_homography(hom, p_xy[pick]) + rng.uniform(-1.0, 1.0, (carried, 2)),
                           rng.uniform(0, 640, (n_cur - carried, 2))])
    c_desc = np.concatenate([p_desc[pick] + rng.normal(0, 0.03, (carried, 128)), rng.random((n_cur - carried, 128)) ** 3])
    c_desc /= np.linalg.norm(c_desc, axis=1, keepdims=True)
    prev = _Kps(p_xy, p_desc, rng.random(n_prev) > 0.1)
    cur = _Kps(c_xy, c_desc, rng.random(n_cur) > 0.1)
    return cur, prev, hom


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("ground_px", [0.5, 0.75, 2.0])
def test_camera_carried_keypoints_equal_matching_every_keypoint(seed, ground_px):
    cur, prev, hom = _scene(seed)
    want = _reference_carried(cur, prev, hom, ground_px, 0.8)
    got = camera_carried_keypoints(cur, prev, hom, ground_px, 0.8)
    assert 10 < want.sum() < cur.valid.sum()  # the scene has both kinds
    np.testing.assert_array_equal(got, want)


def test_camera_carried_keypoints_edge_cases():
    cur, prev, hom = _scene(7, n_prev=40, n_cur=30, carried=20)
    none_valid = _Kps(cur.xy, cur.descriptors, np.zeros(30, bool))
    assert not camera_carried_keypoints(none_valid, prev, hom, 0.75, 0.8).any()
    one_prev = _Kps(prev.xy, prev.descriptors, np.arange(40) == 3)  # < 2: no ratio test
    assert not camera_carried_keypoints(cur, one_prev, hom, 0.75, 0.8).any()
    far = np.array([[1.0, 0, 5000.0], [0, 1.0, 0], [0, 0, 1.0]])  # carried out of reach
    assert not camera_carried_keypoints(cur, prev, far, 0.75, 0.8).any()


@pytest.fixture(scope="module")
def gray():
    skimage_data = pytest.importorskip("skimage.data")
    return (skimage_data.camera()[100:340, 50:370].astype(np.float32) / 255.0) * 0.6 + 0.2


@pytest.mark.parametrize("win", [SearchWindow(-50, -40, 96, 1.0), SearchWindow(100, 60, 128, 0.7),
                                 SearchWindow(250, 150, 128, 1.0), SearchWindow(-900, 10, 96, 1.0),
                                 SearchWindow(10, 5, 192, 0.9)])
def test_stretched_frame_window_crop_equals_stretching_the_whole_frame(gray, win):
    lo, hi = np.percentile(gray[::4, ::4], (1.0, 99.0))
    whole = np.clip((gray - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    det = WindowDetector(lambda images, capacity: images)
    np.testing.assert_array_equal(det._crop(StretchedFrame(gray, (1.0, 99.0)), win), det._crop(whole, win))
    frame = StretchedFrame(gray, (1.0, 99.0))
    np.testing.assert_array_equal(frame.full(), whole)
    np.testing.assert_array_equal(det._crop(frame, win), det._crop(whole, win))  # after full()
    np.testing.assert_array_equal(StretchedFrame(gray, None).crop(0, 0, 50, 40), gray[:40, :50])


def test_from_cv2_keypoints_equals_the_per_keypoint_formulas():
    skimage_data = pytest.importorskip("skimage.data")
    img = skimage_data.astronaut()[::2, ::2].mean(axis=2).astype(np.uint8)
    kps, desc = cv2.SIFT_create().detectAndCompute(img, None)
    assert len(kps) > 100
    k = len(kps) + 5
    got = from_cv2_keypoints(list(kps), desc, k, offset=0.25)
    for i, p in enumerate(kps):
        assert got.xy[i, 0] == np.float32(p.pt[0] - 0.25) and got.xy[i, 1] == np.float32(p.pt[1] - 0.25)
        assert got.scale[i] == np.float32(p.size / 2.0)
        assert got.angle[i] == np.float32(math.radians(p.angle % 360.0))
        assert got.response[i] == np.float32(p.response)
        o = p.octave & 255
        assert got.octave[i] == (o - 256 if o >= 128 else o) and got.layer[i] == (p.octave >> 8) & 255
    assert got.valid.sum() == len(kps) and not got.valid[len(kps):].any()
    assert np.all(got.xy[len(kps):] == 0) and np.all(got.octave[len(kps):] == 0)
    empty = from_cv2_keypoints([], None, 4)
    assert not empty.valid.any() and empty.xy.shape == (4, 2)
