"""Scale-space extrema and their fixed-capacity compaction (thesis §3.2.1, Fig. 3.2).

Reference: a float64 numpy/scipy implementation of the 26-neighbour test (``maximum_filter``
and ``minimum_filter`` over the 3×3×3 cube) and ``np.nonzero`` in raster order, on random DoG
stacks whose widths are not multiples of the compaction chunk.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy import ndimage

from fishtrack.core.config import SiftConfig
from fishtrack_jax import sift

CFG = SiftConfig(border=2)
# Jitted as the detector calls them (inside its program): called eagerly, each of their few
# hundred operations compiled one by one (494 compiles for this file). The capacity and the
# batch are the program's shape: the tests share (2 frames, 256) where the case allows.
find_extrema = jax.jit(sift.find_extrema, static_argnames=("config", "capacity"))
extrema_mask = jax.jit(sift.extrema_mask, static_argnames=("config",))
SHAPES = [(29, 45), (14, 22), (7, 11)]  # octave sizes; 45 and 22 are not multiples of 32


def _dogs(seed: int, b: int = 2) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    s = CFG.n_scales_per_octave
    # Smooth-ish random stacks with a few strong peaks, so that extrema are sparse.
    out = []
    for h, w in SHAPES:
        d = rng.normal(0, 0.004, (b, s + 2, h, w))
        n = max(3, h * w // 40)
        idx = (rng.integers(0, b, n), rng.integers(0, s + 2, n), rng.integers(0, h, n),
               rng.integers(0, w, n))
        d[idx] += rng.choice([-1, 1], n) * rng.uniform(0.02, 0.1, n)
        out.append(d.astype(np.float32))
    return out


def _reference(dogs: list[np.ndarray]) -> list[list[tuple[int, int, int, int]]]:
    """Per frame, (octave, layer, row, col) of every extremum in raster order."""
    thr = CFG.effective_pre_threshold
    bd = CFG.border
    s = CFG.n_scales_per_octave
    frames = []
    for f in range(dogs[0].shape[0]):
        found = []
        for o, d in enumerate(dogs):
            v = d[f].astype(np.float64)
            mx = ndimage.maximum_filter(v, size=3, mode="nearest")
            mn = ndimage.minimum_filter(v, size=3, mode="nearest")
            h, w = v.shape[1:]
            ok = ((v > thr) & (v >= mx)) | ((v < -thr) & (v <= mn))
            inside = np.zeros_like(ok)
            inside[1:s + 1, bd:h - bd, bd:w - bd] = True
            for l, r, c in zip(*np.nonzero(ok & inside)):
                found.append((o, int(l), int(r), int(c)))
        frames.append(found)
    return frames


@pytest.mark.parametrize("seed", [0, 1])
def test_find_extrema_matches_numpy_in_raster_order(seed):
    dogs = _dogs(seed)
    ref = _reference(dogs)
    assert all(len(r) > 5 for r in ref)
    cand = find_extrema(dogs, config=CFG, capacity=256)
    for f, r in enumerate(ref):
        n = int(cand.count[f])
        assert n == len(r)
        got = list(zip(*(np.asarray(a[f])[:n].tolist() for a in
                         (cand.octave, cand.layer, cand.row, cand.col))))
        assert got == r
        assert np.all(np.asarray(cand.valid[f]) == (np.arange(256) < n))


def test_find_extrema_capacity_keeps_the_first_in_raster_order():
    dogs = _dogs(2)
    ref = _reference(dogs)
    cap = 4
    cand = find_extrema(dogs, config=CFG, capacity=cap)
    for f, r in enumerate(ref):
        assert int(cand.count[f]) == len(r) > cap  # the count reports the overflow
        got = list(zip(*(np.asarray(a[f]).tolist() for a in
                         (cand.octave, cand.layer, cand.row, cand.col))))
        assert got == r[:cap]
        assert bool(np.all(cand.valid[f]))


def test_extrema_mask_matches_numpy():
    dogs = _dogs(3)
    thr = CFG.effective_pre_threshold
    for d in dogs:
        m = np.asarray(extrema_mask(d, config=CFG))
        v = d.astype(np.float64)
        mx = ndimage.maximum_filter(v, size=(1, 3, 3, 3), mode="nearest")
        mn = ndimage.minimum_filter(v, size=(1, 3, 3, 3), mode="nearest")
        ok = ((v > thr) & (v >= mx)) | ((v < -thr) & (v <= mn))
        bd = CFG.border
        h, w = d.shape[2:]
        ref = np.zeros_like(ok)
        ref[:, 1:-1, bd:h - bd, bd:w - bd] = ok[:, 1:-1, bd:h - bd, bd:w - bd]
        np.testing.assert_array_equal(m, ref[:, 1:-1])


def test_no_extrema_gives_no_valid_slot():
    dogs = [np.zeros((2, CFG.n_scales_per_octave + 2, h, w), np.float32) for h, w in SHAPES]
    cand = find_extrema(dogs, config=CFG, capacity=256)  # the raster-order test's program
    assert np.all(np.asarray(cand.count) == 0) and not bool(cand.valid.any())


def test_find_extrema_is_non_strict_on_plateaus():
    # Quantised DoG values tie often: a sample equal to its largest (smallest) neighbour is
    # still a maximum (minimum), as in OpenCV; both signs are exercised.
    dogs = [np.round(d / 0.02) * 0.02 for d in _dogs(3)]
    dogs = [d.astype(np.float32) for d in dogs]
    ref = _reference(dogs)
    cand = find_extrema(dogs, config=CFG, capacity=2048)
    ties = 0
    for f, r in enumerate(ref):
        n = int(cand.count[f])
        got = list(zip(*(np.asarray(a[f])[:n].tolist() for a in
                         (cand.octave, cand.layer, cand.row, cand.col))))
        assert got == r
        for o, l, row, col in r:
            cube = dogs[o][f, l - 1:l + 2, row - 1:row + 2, col - 1:col + 2].ravel()
            ties += int(np.sum(cube == dogs[o][f, l, row, col]) > 1)
    assert ties > 0  # the case under test occurred
