"""The whole-frame template search (``AppearanceModel.match`` / ``distinct_match``).

* ``match`` computes each placement's centre on 1-D column / row arrays; it must equal
  main's plain computation on ``np.mgrid`` maps (written out here) bit for bit, runner-up
  included — main's loop overwrote the window's width with the frame's, so its second and
  third scales searched to the frame's right edge, which stays the default — and with
  ``template_window_exact`` every scale's best centre must lie in the window asked for;
* ``distinct_match`` with ``template_search="coarse_to_fine"`` (the frame's own resolution,
  then the best peaks refined) must find a planted fish where it was planted (exact truth),
  say a second identical fish is as good (no margin), and agree with the full search.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fishtrack.core.config import TrackerConfig
from fishtrack.tracking.appearance import _SCALES, AppearanceModel, crop

cv2 = pytest.importorskip("cv2")


def _reference_match(model: AppearanceModel, gray, size, window, prior_centre=None, prior_sd=math.inf,
                     exact: bool = False):
    """The search as main wrote it: centres on full ``np.mgrid`` maps, and (``exact`` False)
    the window's width overwritten by the frame's after the first scale, as main's loop did;
    returns the best (centre, scale, ncc, score) and each scale's (score, far-away best ncc)."""
    cfg = model.config
    bw, bh = (float(v) for v in size)
    wx, wy, ww, wh = (float(v) for v in window)
    best, runner = None, []
    for rel in _SCALES:
        f = cfg.template_side / (max(bw, bh) * rel)
        rx0, ry0 = int(math.floor(wx - bw * rel / 2)), int(math.floor(wy - bh * rel / 2))
        rw, rh = int(math.ceil(ww + bw * rel)) + 1, int(math.ceil(wh + bh * rel)) + 1
        region = crop(gray, rx0, ry0, rw, rh)
        small = cv2.resize(region, (max(model.shape[1] + 1, int(round(rw * f))),
                                    max(model.shape[0] + 1, int(round(rh * f)))), interpolation=cv2.INTER_AREA)
        ncc = cv2.matchTemplate(small, model.template, cv2.TM_CCOEFF_NORMED, mask=model.mask)
        ncc = np.nan_to_num(ncc, nan=-1.0, posinf=-1.0, neginf=-1.0)
        ncc[np.abs(ncc) > 1.0 + 1e-4] = -1.0
        fx, fy = small.shape[1] / rw, small.shape[0] / rh
        th, tw = model.shape
        ys, xs = np.mgrid[0:ncc.shape[0], 0:ncc.shape[1]]
        cx, cy = rx0 + (xs + tw / 2) / fx - 0.5, ry0 + (ys + th / 2) / fy - 0.5
        score = ncc.copy()
        hh, wwf = gray.shape
        if not exact:
            ww = wwf  # main's `hh, ww = gray.shape` in this loop
        score[(cx < -0.5) | (cx > wwf - 0.5) | (cy < -0.5) | (cy > hh - 0.5)] = -np.inf
        if prior_centre is not None and math.isfinite(prior_sd):
            d2 = ((cx - prior_centre[0]) ** 2 + (cy - prior_centre[1]) ** 2) / max(prior_sd, 1.0) ** 2
            score = score - cfg.prior_weight * d2 / 2
        iy, ix = divmod(int(np.argmax(score)), score.shape[1])
        cand = (np.array([cx[iy, ix], cy[iy, ix]]), rel, float(ncc[iy, ix]), float(score[iy, ix]))
        far = (cx - cand[0][0]) ** 2 + (cy - cand[0][1]) ** 2 > (max(bw, bh) * rel) ** 2
        runner.append((cand[3], float(ncc[far].max()) if far.any() else -1.0))
        if best is None or cand[3] > best[3]:
            best = cand
    return best, runner


def _fish_patch(rng, w: int, h: int) -> np.ndarray:
    """A textured ellipse on mid gray: a fish-like blob that correlates only with itself."""
    yy, xx = np.mgrid[0:h, 0:w]
    inside = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2 <= 1
    tex = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.0)
    return np.where(inside, 0.2 + 0.8 * tex, 0.5).astype(np.float32)


def _scene(seed: int, fish_at, w: int = 24, h: int = 12, size=(200, 140), fish: int = 0):
    rng = np.random.default_rng(seed)
    gray = cv2.GaussianBlur(rng.random(size[::-1]).astype(np.float32), (0, 0), 2.0) * 0.6 + 0.2
    patch = _fish_patch(np.random.default_rng(1000 + fish), w, h)  # the same fish in every scene
    for x0, y0 in fish_at:
        gray[y0:y0 + h, x0:x0 + w] = patch
    return gray


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("prior", [False, True])
@pytest.mark.parametrize("exact", [False, True])
def test_match_equals_the_mgrid_computation(seed, prior, exact):
    gray = _scene(seed, [(60, 50)])
    model = AppearanceModel(gray, (60, 50, 24, 12), TrackerConfig(template_window_exact=exact))
    rng = np.random.default_rng(seed)
    target = _scene(seed + 10, [(int(rng.integers(0, 170)), int(rng.integers(0, 120)))])
    for size, window in [((24.0, 12.0), (0.0, 0.0, 200.0, 140.0)), ((30.5, 15.2), (-20.0, 40.0, 90.3, 77.7)),
                         ((60.0, 30.0), (100.0, -5.0, 120.0, 60.0))]:
        pc, sd = ((71.3, 55.9), 9.0) if prior else (None, math.inf)
        runner: list = []
        got = model.match(target, size, window, pc, sd, _runner_up=runner)
        ref, ref_runner = _reference_match(model, target, size, window, pc, sd, exact)
        assert np.array_equal(got.centre, ref[0]) and got.scale == ref[1]
        assert got.ncc == ref[2] and got.score == ref[3]
        assert runner == ref_runner


def test_match_keeps_every_scale_inside_the_window():
    """``template_window_exact``: the fish lies right of the window, in the frame: no scale
    may find it there (main's search, the default, finds it at its second scale)."""
    first = _scene(0, [(40, 40)])
    model = AppearanceModel(first, (40, 40, 24, 12), TrackerConfig(template_window_exact=True))
    gray = _scene(3, [(150, 60)])  # the fish's centre at x = 161.5
    window = (10.0, 30.0, 60.0, 60.0)
    runner: list = []
    best = model.match(gray, (24.0, 12.0), window, _runner_up=runner)
    assert best.ncc < 0.9 and best.centre[0] <= window[0] + window[2] + 1.0
    assert all(sc < 0.9 for sc, _ in runner)  # every scale's best is in the window, not the fish
    wide = model.match(gray, (24.0, 12.0), (0.0, 0.0, 200.0, 140.0))
    assert wide.ncc > 0.9 and abs(wide.centre[0] - 161.5) <= 1.0  # the fish itself, found
    main = AppearanceModel(first, (40, 40, 24, 12)).match(gray, (24.0, 12.0), window)
    assert main.ncc > 0.9 and main.centre[0] > window[0] + window[2]


@pytest.fixture(scope="module")
def coarse():
    return dataclasses.replace(TrackerConfig(), template_search="coarse_to_fine")


@pytest.mark.parametrize("seed", range(3))
def test_coarse_to_fine_finds_the_planted_fish(seed, coarse):
    rng = np.random.default_rng(seed)
    x0, y0 = int(rng.integers(5, 170)), int(rng.integers(5, 125))
    first = _scene(seed, [(40, 40)])
    model = AppearanceModel(first, (40, 40, 24, 12), coarse)
    gray = _scene(seed + 20, [(x0, y0)])
    best, second = model.distinct_match(gray, (24.0, 12.0))
    truth = np.array([x0 + 11.5, y0 + 5.5])  # box centre, pixel centres at integers
    assert np.hypot(*(best.centre - truth)) <= 1.0
    assert best.ncc > 0.9 and best.ncc - second > 0.3  # unique in the frame
    plain = AppearanceModel(first, (40, 40, 24, 12))
    full, full_second = plain.distinct_match(gray, (24.0, 12.0))
    assert np.hypot(*(best.centre - full.centre)) <= 1.5 and abs(best.ncc - full.ncc) < 0.02


def test_coarse_to_fine_sees_a_twin_as_no_margin(coarse):
    """Two identical fish: the runner-up one box away correlates as well as the best."""
    first = _scene(0, [(40, 40)])
    model = AppearanceModel(first, (40, 40, 24, 12), coarse)
    gray = _scene(5, [(20, 30), (140, 100)])
    best, second = model.distinct_match(gray, (24.0, 12.0))
    assert best.ncc > 0.9 and best.ncc - second < 0.02
    assert min(np.hypot(*(best.centre - c)) for c in ([31.5, 35.5], [151.5, 105.5])) <= 1.0


def test_a_box_as_large_as_the_template_is_searched_in_full(coarse):
    """No box smaller than the template: coarse_to_fine is the full search, bit for bit."""
    first = _scene(1, [(40, 40)], w=60, h=30)
    a = AppearanceModel(first, (40, 40, 60, 30), coarse).distinct_match(first, (60.0, 30.0))
    b = AppearanceModel(first, (40, 40, 60, 30)).distinct_match(first, (60.0, 30.0))
    assert np.array_equal(a[0].centre, b[0].centre) and a[0].ncc == b[0].ncc and a[1] == b[1]


def test_bad_template_search_is_named():
    with pytest.raises(ValueError, match="template_search must be 'full' or 'coarse_to_fine'.*'fine'"):
        TrackerConfig(template_search="fine")
    with pytest.raises(ValueError, match="template_coarse_peaks >= 1"):
        TrackerConfig(template_coarse_peaks=0)
