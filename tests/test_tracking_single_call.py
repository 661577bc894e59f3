"""The whole-frame search from one OpenCV SIFT call (``TrackerConfig.whole_frame_single_call``,
round 16): the tiles' budgets applied to one detection of the frame.

``tile_budget`` is checked against a brute-force reference (per tile: sort the keypoints inside
it by response, keep the strongest ``capacity``, then those in its core) on keypoints with
ties; ``whole_frame_single`` against the tiles' own batched call on a real photograph, where
both are OpenCV's SIFT: the same layout, and nearly all the same keypoints (position, σ,
angle and descriptor bit for bit) away from the tiles' edges.
"""

from __future__ import annotations

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.sift_tracker import opencv_sift, opencv_sift_all
from fishtrack.tracking.search_window import FrameKeypoints, WindowDetector, tile_budget

skimage_data = pytest.importorskip("skimage.data")


def _reference(kps, wins, bounds, capacity, shape):
    """Per tile, as a loop over keypoints: inside the tile, the strongest first (earlier on
    ties), the first ``capacity``, then those in the core and the frame."""
    h, w = shape
    out = []
    for wnd, (xlo, xhi, ylo, yhi) in zip(wins, bounds):
        inside = [i for i in range(len(kps.xy)) if kps.valid[i]
                  and wnd.x0 - 0.5 <= kps.xy[i, 0] < wnd.x0 + wnd.side - 0.5
                  and wnd.y0 - 0.5 <= kps.xy[i, 1] < wnd.y0 + wnd.side - 0.5]
        best = sorted(sorted(inside, key=lambda i: -float(kps.response[i]))[:capacity])
        out.append([i for i in best if xlo <= kps.xy[i, 0] < xhi and ylo <= kps.xy[i, 1] < yhi
                    and -0.5 <= kps.xy[i, 0] < w - 0.5 and -0.5 <= kps.xy[i, 1] < h - 0.5])
    return out


def test_tile_budget_equals_the_per_tile_reference_with_ties():
    rng = np.random.default_rng(3)
    shape = (200, 330)
    n = 900
    kps = FrameKeypoints(
        xy=np.c_[rng.uniform(-20, 350, n), rng.uniform(-20, 220, n)].astype(np.float32),
        scale=rng.uniform(1, 9, n).astype(np.float32), angle=rng.uniform(0, 6, n).astype(np.float32),
        descriptors=rng.random((n, 128)).astype(np.float32), valid=rng.random(n) > 0.05,
        # few distinct responses: many ties at every tile's budget boundary
        response=rng.integers(0, 12, n).astype(np.float32))
    det = WindowDetector(opencv_sift, TrackerConfig(tile_side=128))
    wins, bounds = det._tiles(shape)
    cap = 40
    got = tile_budget(kps, wins, bounds, cap, shape)
    want = _reference(kps, wins, bounds, cap, shape)
    assert got.xy.shape == (len(wins) * cap, 2) and got.descriptors.shape == (len(wins) * cap, 128)
    assert sum(len(t) for t in want) > 0.5 * len(wins) * cap * 0.5  # the budget binds
    for t, idx in enumerate(want):
        sl = slice(t * cap, (t + 1) * cap)
        k = len(idx)
        assert got.valid[sl].tolist() == [True] * k + [False] * (cap - k)
        np.testing.assert_array_equal(got.xy[sl][:k], kps.xy[idx])
        np.testing.assert_array_equal(got.descriptors[sl][:k], kps.descriptors[idx])
        np.testing.assert_array_equal(got.response[sl][:k], kps.response[idx])
        np.testing.assert_array_equal(got.scale[sl][k:], 1.0)  # padding: finite log-scale votes
    # the cores partition the frame: no keypoint kept twice
    kept = np.concatenate([np.asarray(i, int) for i in want])
    assert len(np.unique(kept)) == len(kept)


@pytest.fixture(scope="module")
def photo():
    g = skimage_data.astronaut().mean(axis=2)[::2, ::2][:180, :256]  # 180 × 256, real texture
    return (g / 255.0).astype(np.float32)


def test_single_call_gives_the_tiles_layout_and_their_keypoints_where_the_pyramids_agree(photo):
    tc = TrackerConfig(tile_side=128, tile_capacity=2000, whole_frame_single_call=False)  # no budget binds
    tiles = WindowDetector(opencv_sift, tc).whole_frame(photo)
    one = WindowDetector(opencv_sift, TrackerConfig(tile_side=128, tile_capacity=2000, whole_frame_single_call=True),
                         detect_all=opencv_sift_all).whole_frame(photo)
    assert one.xy.shape == tiles.xy.shape and one.valid.dtype == bool
    a = {tuple(np.r_[tiles.xy[i], tiles.scale[i], tiles.angle[i]].round(4)): i for i in np.flatnonzero(tiles.valid)}
    b = {tuple(np.r_[one.xy[i], one.scale[i], one.angle[i]].round(4)): i for i in np.flatnonzero(one.valid)}
    # Small keypoints (σ ≤ 2 px: octaves −1 and 0, whose pyramid levels are aligned with
    # every tile's) far from every tile's edge (≥ 24 px) are, nearly all, the same
    # keypoints with the same descriptors bit for bit. Not all: each pyramid level is
    # blurred from the last, so a level's pixels depend on the image ~60 px away, and a
    # tile's replicated edge moves a few DoG values by rounding, enough to flip a
    # threshold now and then (6 of 91 here).
    det = WindowDetector(opencv_sift, tc)
    wins, _ = det._tiles(photo.shape)

    def far(xy):
        d = min(min(xy[0] - w.x0, w.x0 + w.side - 1 - xy[0], xy[1] - w.y0, w.y0 + w.side - 1 - xy[1])
                for w in wins if w.x0 <= xy[0] < w.x0 + w.side and w.y0 <= xy[1] < w.y0 + w.side)
        return d >= 24

    small_a = {k: i for k, i in a.items() if tiles.scale[i] <= 2.0 and far(tiles.xy[i])}
    assert len(small_a) >= 30
    same = [k for k, i in small_a.items() if k in b and np.array_equal(one.descriptors[b[k]], tiles.descriptors[i])]
    assert len(same) >= 0.9 * len(small_a), f"{len(same)} of {len(small_a)} interior small tile keypoints"
    # and over all keypoints, most agree (the rest: a tile's edge or a coarse octave)
    assert len(set(a) & set(b)) >= 0.8 * len(a)


def test_describing_only_the_kept_keypoints_changes_nothing(photo):
    # opencv_sift_all(keep=...) runs OpenCV's detect, then compute on the keypoints some
    # tile keeps: bit for bit what describing every keypoint (detectAndCompute) and then
    # choosing gives.
    tc = TrackerConfig(tile_side=128, tile_capacity=48, whole_frame_single_call=True)  # the budgets bind
    kept = WindowDetector(opencv_sift, tc, detect_all=opencv_sift_all).whole_frame(photo)
    every = WindowDetector(opencv_sift, tc, detect_all=lambda img, keep: opencv_sift_all(img)).whole_frame(photo)
    assert kept.valid.sum() > 100
    for f in kept._fields:
        np.testing.assert_array_equal(getattr(kept, f), getattr(every, f), err_msg=f)


def test_single_call_is_off_by_default_and_needs_opencv():
    assert TrackerConfig().whole_frame_single_call is False
    det = WindowDetector(opencv_sift, TrackerConfig(whole_frame_single_call=True))  # no detect_all
    with pytest.raises(ValueError, match="whole_frame_single needs detect_all"):
        det.whole_frame_single(np.zeros((64, 64), np.float32))
    with pytest.raises(ValueError, match=r"opencv_sift_all: expected an \(H, W\) gray image, got shape \(1, 8, 8\)"):
        opencv_sift_all(np.zeros((1, 8, 8), np.float32))
