"""k-d tree Best-Bin-First search (thesis §3.3): exact when unbounded, good recall at 200.

References: float64 brute force; the exhaustive JAX matcher; SIFT descriptors of a real
photograph (OpenCV, scikit-image ``astronaut``) under a known rotation.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data
from hypothesis import given, settings
from hypothesis import strategies as st

from fishtrack.kdtree import KDTree, bbf_match
from fishtrack_jax.matching import match_descriptors


def _brute(points, queries, k):
    d = np.sqrt(((queries[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, idx, 1), idx


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 120),
    dim=st.integers(1, 12),
    leaf_size=st.integers(1, 6),
    k=st.integers(1, 3),
    integer=st.booleans(),
)
def test_unbounded_bbf_is_exact(seed, n, dim, leaf_size, k, integer):
    rng = np.random.default_rng(seed)
    if integer:  # many ties and repeated coordinates
        pts = rng.integers(0, 4, size=(n, dim)).astype(np.float64)
        qs = rng.integers(0, 4, size=(15, dim)).astype(np.float64)
    else:
        pts = rng.normal(size=(n, dim))
        qs = rng.normal(size=(15, dim))
    tree = KDTree(pts, leaf_size=leaf_size)
    dist, idx = tree.query(qs, k=k, max_checks=None)
    kk = min(k, n)
    ref_d, ref_i = _brute(pts, qs, kk)
    np.testing.assert_allclose(dist[:, :kk], ref_d, rtol=0, atol=1e-12)
    # Indices must be *a* set of nearest points: their true distances match.
    true_d = np.sqrt(((qs[:, None, :] - pts[idx[:, :kk]]) ** 2).sum(-1))
    np.testing.assert_allclose(true_d, ref_d, atol=1e-12)
    if k > n:
        assert np.all(idx[:, n:] == -1) and np.all(np.isinf(dist[:, n:]))
    # Distinct points per query.
    for row in idx[:, :kk]:
        assert len(set(row.tolist())) == kk


@pytest.fixture(scope="module")
def sift_pair():
    img = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)  # 512 x 512
    rot = cv2.getRotationMatrix2D((255.5, 255.5), 20.0, 0.9)
    img2 = cv2.warpAffine(img, rot, (512, 512))
    sift = cv2.SIFT_create(nfeatures=1500)
    _, da = sift.detectAndCompute(img, None)
    _, db = sift.detectAndCompute(img2, None)
    da = da / np.linalg.norm(da, axis=1, keepdims=True)
    db = db / np.linalg.norm(db, axis=1, keepdims=True)
    return da[:300].astype(np.float32), db.astype(np.float32)


def test_bbf_exact_equals_exhaustive_matcher(sift_pair):
    da, db = sift_pair
    da = da[:60]  # exact search in 128-D visits most of the tree: keep it short
    va, vb = np.ones(len(da), bool), np.ones(len(db), bool)
    ref = match_descriptors(da, va, db, vb)
    got = bbf_match(da, va, db, vb, max_checks=None, leaf_size=8)
    np.testing.assert_array_equal(got.valid, np.asarray(ref.valid))
    np.testing.assert_array_equal(got.index, np.asarray(ref.index))
    np.testing.assert_allclose(got.distance, np.asarray(ref.distance), rtol=1e-5)


def test_bbf_recall_at_200_checks(sift_pair):
    """Beis & Lowe: BBF with 200 checks finds the true NN for most *distinctive* queries.

    Beis & Lowe report about 95 % correct nearest neighbours for distinctive queries at
    a few hundred checks in far larger sets; here (~1000 points, 200 checks) at least
    95 % of the ratio-test matches and 80 % of all queries must get their exact nearest
    neighbour.
    """
    da, db = sift_pair
    n = len(db)
    assert n > 800  # OpenCV finds ~970 on the 512 x 512 astronaut
    va, vb = np.ones(len(da), bool), np.ones(n, bool)
    exact = match_descriptors(da, va, db, vb, ratio=1.0)  # every query, no ratio filter
    distinctive = np.asarray(match_descriptors(da, va, db, vb).valid)
    tree = KDTree(db.astype(np.float64))
    _, idx = tree.query(da, k=2, max_checks=200)
    hit = idx[:, 0] == np.asarray(exact.index)
    assert distinctive.sum() > 50
    assert hit[distinctive].mean() >= 0.95
    assert hit.mean() >= 0.80
    # A smaller budget finds fewer: the budget is what bounds the search.
    _, idx_less = tree.query(da[:100], k=2, max_checks=20)
    assert (idx_less[:, 0] == np.asarray(exact.index)[:100]).mean() < hit[:100].mean()


def test_bad_input():
    with pytest.raises(ValueError, match="N >= 1"):
        KDTree(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="finite"):
        KDTree(np.array([[np.nan, 1.0]]))
    tree = KDTree(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="queries"):
        tree.query(np.zeros((2, 3)))
    # Masked-out sides give no matches, not errors.
    m = bbf_match(np.zeros((2, 4)), np.ones(2, bool), np.zeros((3, 4)), np.zeros(3, bool))
    assert not m.valid.any() and np.all(m.index == -1)
