"""The figure/ground matcher (``camera_motion.knn_ratio_match``): OpenCV's ``BFMatcher``
answer bit for bit, from a float32 product with OpenCV deciding the near ties."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from fishtrack.tracking import camera_motion as cm  # noqa: E402


def _opencv(a, b, ratio):
    """The reference: BFMatcher(NORM_L2).knnMatch k=2 and the ratio test, as the tracker had it."""
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(np.ascontiguousarray(a, np.float32),
                                              np.ascontiguousarray(b, np.float32), k=2)
    d = np.array([[m[0].distance, m[1].distance] for m in knn], np.float64).reshape(-1, 2)
    j = np.array([m[0].trainIdx for m in knn], np.int64)
    return j, d[:, 0] < ratio * d[:, 1]


def _unit(rng, n, d=128):
    x = np.abs(rng.normal(size=(n, d))).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("shape", [(700, 900), (120, 300), (40, 30), (1, 2)])
@pytest.mark.parametrize("ratio", [0.7, 0.8, 0.99])
def test_equals_opencv_on_random_descriptors_with_ties(shape, ratio):
    rng = np.random.default_rng(shape[0] * 7 + int(ratio * 100))
    na, nb = shape
    a, b = _unit(rng, na), _unit(rng, nb)
    if nb >= 10 and na >= 60:
        b[5] = b[7]                     # an exact duplicate among the train rows: a tie
        a[3] = b[5]                     # a query on the duplicate (distance 0 twice)
        a[4] = b[9]                     # a query at distance 0 from one row
        # Queries near some train rows (the ratio test passes), some at the threshold.
        a[10:40] = b[:30] + np.float32(0.03) * rng.normal(size=(30, 128)).astype(np.float32)
        a[40:60] = 0.5 * (b[30:50] + b[50:70])  # two equally near rows (near ties)
    j, good = cm.knn_ratio_match(a, b, ratio)
    j0, good0 = _opencv(a, b, ratio)
    assert j.dtype == np.int64 and good.dtype == bool
    np.testing.assert_array_equal(j, j0)
    np.testing.assert_array_equal(good, good0)


def test_the_product_defers_near_ties_to_opencv_and_is_exact_elsewhere():
    rng = np.random.default_rng(3)
    a, b = _unit(rng, 400), _unit(rng, 500)
    a[:50] = 0.5 * (b[:50] + b[50:100])        # ties of the nearest two
    j, good, unsure = cm._knn2_by_product(a, b, 0.8)
    assert unsure[:50].all()                  # the ties are OpenCV's to decide
    assert 0 < unsure.sum() < len(a) // 4     # and few others are
    j0, good0 = _opencv(a, b, 0.8)
    np.testing.assert_array_equal(j[~unsure], j0[~unsure])
    np.testing.assert_array_equal(good[~unsure], good0[~unsure])


def test_equals_opencv_on_real_sift_descriptors_of_two_frames():
    """OpenCV SIFT on a textured image and its shifted, noisy copy (consecutive frames)."""
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur((rng.random((240, 320)) * 255).astype(np.uint8), (0, 0), 2.0)
    nxt = np.roll(base, (2, 3), axis=(0, 1)).astype(np.int16) + rng.integers(-3, 4, base.shape)
    nxt = np.clip(nxt, 0, 255).astype(np.uint8)
    sift = cv2.SIFT_create()
    _, da = sift.detectAndCompute(base, None)
    _, db = sift.detectAndCompute(nxt, None)
    da = da / np.linalg.norm(da, axis=1, keepdims=True)  # unit norm, as fishtrack.keypoints makes them
    db = db / np.linalg.norm(db, axis=1, keepdims=True)
    assert len(da) > 100 and len(db) > 100
    for ratio in (0.8, 0.9):
        j, good = cm.knn_ratio_match(da, db, ratio)
        j0, good0 = _opencv(da, db, ratio)
        np.testing.assert_array_equal(j, j0)
        np.testing.assert_array_equal(good, good0)
        assert good.sum() > 50


def test_no_queries_and_the_blas_threads_are_restored():
    j, good = cm.knn_ratio_match(np.zeros((0, 128), np.float32), np.ones((5, 128), np.float32), 0.8)
    assert j.shape == (0,) and good.shape == (0,)
    lib = cm._one_blas_thread._find()
    if lib is None:
        pytest.skip("numpy's OpenBLAS thread setter not found: the product runs on its default threads")
    before = int(lib.scipy_openblas_get_num_threads64_())
    with cm._one_blas_thread():
        assert int(lib.scipy_openblas_get_num_threads64_()) == 1
    assert int(lib.scipy_openblas_get_num_threads64_()) == before
