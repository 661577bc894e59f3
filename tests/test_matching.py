"""Descriptor matching (thesis §3.3): exact NN + Lowe ratio test, JAX and torch twins.

References: brute-force float64 numpy, and OpenCV's ``BFMatcher.knnMatch(k=2)`` on SIFT
descriptors of real photographs (scikit-image ``astronaut``, ``camera``) under a known
rotation.
"""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data

from fishtrack_jax.matching import match_descriptors as match_jax
from _optional import torch_module

torch = torch_module("torch")
_torch_matching = torch_module("fishtrack_torch.matching")

RATIO = 0.8
#: Cases this close to a decision boundary may flip under float32 rounding; skipped.
TIE_EPS = 1e-3


def _np_reference(a, va, b, vb, ratio=RATIO):
    """Float64 brute force: nearest, second nearest, ratio-test mask."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    d[:, ~vb] = np.inf
    order = np.argsort(d, axis=1, kind="stable")
    d1 = np.take_along_axis(d, order[:, :1], 1)[:, 0]
    d2 = np.take_along_axis(d, order[:, 1:2], 1)[:, 0]
    ok = va & np.isfinite(d2) & (d1 < ratio * d2)
    return order[:, 0], d1, d2, ok


def _rot_pair(name):
    img = getattr(skimage.data, name)()
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    img = cv2.resize(img, (256, 256), interpolation=cv2.INTER_AREA)
    rot = cv2.getRotationMatrix2D((127.5, 127.5), 30.0, 1.0)
    img2 = cv2.warpAffine(img, rot, (256, 256), flags=cv2.INTER_LINEAR)
    sift = cv2.SIFT_create(nfeatures=400)
    _, da = sift.detectAndCompute(img, None)
    _, db = sift.detectAndCompute(img2, None)
    return da.astype(np.float32), db.astype(np.float32)


@pytest.fixture(scope="module", params=["astronaut", "camera"])
def photo_pair(request):
    return _rot_pair(request.param)


def _both(a, va, b, vb, **kw):
    mj = match_jax(jnp.asarray(a), jnp.asarray(va), jnp.asarray(b), jnp.asarray(vb), **kw)
    mt = _torch_matching.match_descriptors(torch.from_numpy(a), torch.from_numpy(va), torch.from_numpy(b), torch.from_numpy(vb), **kw)
    return [np.asarray(f) for f in mj], [f.numpy() for f in mt]


def test_nearest_neighbours_are_scipy_ckdtree(photo_pair):
    """The exhaustive search finds the neighbours an exact k-d tree finds (the thesis's BBF
    tree with no check limit), on real SIFT descriptors."""
    from scipy.spatial import cKDTree

    da, db = photo_pair
    d, idx = cKDTree(db.astype(np.float64)).query(da.astype(np.float64), k=2)
    clear = (d[:, 1] - d[:, 0]) > TIE_EPS * d[:, 1]  # no near-tie for the nearest
    va, vb = np.ones(len(da), bool), np.ones(len(db), bool)
    m = match_jax(jnp.asarray(da), jnp.asarray(va), jnp.asarray(db), jnp.asarray(vb))
    kept = np.asarray(m.valid)  # index is -1 where the ratio test rejects
    assert kept[clear].any()
    np.testing.assert_array_equal(np.asarray(m.index)[clear & kept], idx[clear & kept, 0])
    np.testing.assert_array_equal(kept[clear], (d[:, 0] < RATIO * d[:, 1])[clear])
    np.testing.assert_allclose(np.asarray(m.distance), d[:, 0], rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(np.asarray(m.ratio)[clear], (d[:, 0] / d[:, 1])[clear], rtol=1e-4)


@pytest.mark.torch
def test_against_opencv_bfmatcher(photo_pair):
    da, db = photo_pair
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    cv_idx = np.array([m[0].trainIdx for m in knn])
    cv_d1 = np.array([m[0].distance for m in knn])
    cv_d2 = np.array([m[1].distance for m in knn])
    cv_ok = cv_d1 < RATIO * cv_d2
    clear = np.abs(cv_d1 / cv_d2 - RATIO) > TIE_EPS
    va, vb = np.ones(len(da), bool), np.ones(len(db), bool)
    for m in _both(da, va, db, vb):
        index, distance, ratio, valid = m
        assert valid.sum() > 20  # a real rotation gives real matches
        np.testing.assert_array_equal(valid[clear], cv_ok[clear])
        np.testing.assert_array_equal(index[valid & clear], cv_idx[valid & clear])
        np.testing.assert_allclose(distance, cv_d1, rtol=1e-4, atol=1e-2)
        np.testing.assert_allclose(ratio, cv_d1 / cv_d2, rtol=1e-4, atol=1e-5)


@pytest.mark.torch
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_float64_bruteforce_with_masks(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(37, 128)).astype(np.float32)
    b = rng.normal(size=(53, 128)).astype(np.float32)
    b[:10] = a[:10] + 0.05 * rng.normal(size=(10, 128)).astype(np.float32)  # true matches
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    va = rng.random(37) > 0.2
    vb = rng.random(53) > 0.2
    nn, d1, d2, ok = _np_reference(a, va, b, vb)
    for index, distance, ratio, valid in _both(a, va, b, vb):
        np.testing.assert_array_equal(valid, ok)
        np.testing.assert_array_equal(index, np.where(ok, nn, -1))
        np.testing.assert_allclose(distance[va], d1[va], rtol=1e-5, atol=1e-5)
        assert np.all(np.isinf(distance[~va]))
        np.testing.assert_allclose(ratio, d1 / d2, rtol=1e-5, atol=1e-6)
        # Masked-out b entries are never chosen.
        assert np.all(vb[index[valid]])


@pytest.mark.torch
def test_ratio_semantics_and_edge_cases():
    # a0: d1 = 0.5 (b0), d2 = 1.0 (b1) -> ratio 0.5 passes;
    # a1: d1 = 0.7 (b1), d2 = 0.8 (b0) -> ratio 0.875 fails at 0.8.
    a = np.array([[0.0, 0.5], [0.0, 0.8]], np.float32)
    b = np.array([[0.0, 0.0], [0.0, 1.5], [0.0, 1.9], [9.0, 9.0]], np.float32)
    va = np.ones(2, bool)
    vb = np.array([True, True, False, False])
    for index, distance, ratio, valid in _both(a, va, b, vb):
        np.testing.assert_allclose(ratio, [0.5, 0.7 / 0.8], rtol=1e-6)
        np.testing.assert_array_equal(valid, [True, False])
        np.testing.assert_array_equal(index, [0, -1])
    # Strict inequality: ratio exactly 0.5 fails a threshold of 0.5.
    for _, _, _, valid in _both(a, va, b, vb, ratio=0.5):
        assert not valid[0]
    # One valid neighbour only: no second distance, no match.
    vb1 = np.array([True, False, False, False])
    for index, _, ratio, valid in _both(a, va, b, vb1):
        assert not valid.any() and np.all(index == -1) and np.all(np.isinf(ratio))
    # Two identical neighbours at distance zero: ambiguous, ratio 1, no match.
    a0 = np.zeros((1, 2), np.float32)
    b0 = np.zeros((2, 2), np.float32)
    for _, _, ratio, valid in _both(a0, np.ones(1, bool), b0, np.ones(2, bool)):
        assert ratio[0] == 1.0 and not valid[0]


@pytest.mark.torch
def test_mutual_check():
    # b0 is nearest to both a0 and a1, but a1 is nearer to b0 than a0 is.
    a = np.array([[0.0, 0.0], [0.1, 0.0]], np.float32)
    b = np.array([[0.12, 0.0], [5.0, 0.0], [9.0, 0.0]], np.float32)
    va, vb = np.ones(2, bool), np.ones(3, bool)
    for _, _, _, valid in _both(a, va, b, vb):
        np.testing.assert_array_equal(valid, [True, True])
    for index, _, _, valid in _both(a, va, b, vb, mutual=True):
        np.testing.assert_array_equal(valid, [False, True])
        np.testing.assert_array_equal(index, [-1, 0])


@pytest.mark.torch
def test_batched_equals_one_by_one_and_model_broadcast():
    rng = np.random.default_rng(5)
    model = rng.normal(size=(20, 128)).astype(np.float32)
    frames = rng.normal(size=(3, 30, 128)).astype(np.float32)
    frames[:, :8] = model[:8] + 0.1 * rng.normal(size=(3, 8, 128)).astype(np.float32)
    vm = np.ones(20, bool)
    vf = rng.random((3, 30)) > 0.1
    for mutual in (False, True):
        bj = match_jax(model, vm, frames, vf, mutual=mutual)
        bt = _torch_matching.match_descriptors(torch.from_numpy(model), torch.from_numpy(vm), torch.from_numpy(frames),
                         torch.from_numpy(vf), mutual=mutual)
        assert bj.index.shape == (3, 20) and tuple(bt.index.shape) == (3, 20)
        for i in range(3):  # one-by-one: same shapes each time (one compilation)
            one = match_jax(model, vm, frames[i], vf[i], mutual=mutual)
            np.testing.assert_array_equal(np.asarray(bj.index[i]), np.asarray(one.index))
            np.testing.assert_array_equal(bt.index[i].numpy(), np.asarray(one.index))
        if not mutual:  # full batch on both sides too
            both = match_jax(np.broadcast_to(model, (3, 20, 128)), np.ones((3, 20), bool), frames, vf)
            np.testing.assert_array_equal(np.asarray(both.index), np.asarray(bj.index))


@pytest.mark.torch
def test_bad_input():
    with pytest.raises(ValueError, match="desc_a"):
        match_jax(np.zeros(128, np.float32), np.ones((), bool), np.zeros((4, 128)), np.ones(4, bool))
    with pytest.raises(ValueError, match="valid mask"):
        _torch_matching.match_descriptors(torch.zeros(3, 128), torch.ones(4, dtype=torch.bool), torch.zeros(4, 128),
                    torch.ones(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="lengths"):
        match_jax(np.zeros((3, 64)), np.ones(3, bool), np.zeros((4, 128)), np.ones(4, bool))
    with pytest.raises(ValueError, match="at least 2"):
        match_jax(np.zeros((3, 8)), np.ones(3, bool), np.zeros((1, 8)), np.ones(1, bool))
    for match, arr in ((match_jax, np.asarray), (_torch_matching.match_descriptors, torch.as_tensor)):
        for bad in (0.0, 1.5, float("nan")):
            with pytest.raises(ValueError, match="ratio"):
                match(arr(np.zeros((3, 8), np.float32)), arr(np.ones(3, bool)),
                      arr(np.zeros((4, 8), np.float32)), arr(np.ones(4, bool)), bad)
