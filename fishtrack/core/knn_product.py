"""Nearest-neighbour descriptor matching on the host by one float32 product, with a rounding bound.

Two exact answers are reproduced here at a fraction of their cost, bit for bit, by the same
device: a float32 product ``|b|² − 2 a·b`` gives every squared distance to within a bound of
float32 rounding (:data:`KNN_PRODUCT_TOLERANCE`), so wherever the two nearest (and Lowe's
ratio test) lie farther than that bound from a tie, *any* float32 computation of the same
distances — OpenCV's brute-force matcher, XLA's product in the pose op's ``match_frame`` —
chooses the same nearest neighbour and the same ratio-test outcome. Where a query lies within
the bound it is "unsure", and the caller asks the reference itself:

- :func:`fishtrack.tracking.camera_motion.knn_ratio_match` (OpenCV's ``knnMatch`` k=2 for the
  figure/ground test) asks OpenCV for the unsure queries alone;
- :func:`match_on_host` (the tracker's pose op, ``fishtrack_jax.backend.JaxBackend.pose_candidates``)
  gives up for the whole call (None) and the compiled program runs as before.

Numpy only (no backend): both the application layer and the backends use it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["KNN_PRODUCT_TOLERANCE", "POSE_MATCH_TOLERANCE", "knn2_by_product", "match_on_host", "one_blas_thread"]

#: How far the product's squared distances may lie from another float32 computation's,
#: relative to D · 2⁻²⁴ · (|a|² + max |b|²): the float32 rounding bound of either computation
#: is about D · 2⁻²⁴ · (|a| + |b|)² ≤ 2 D · 2⁻²⁴ (|a|² + |b|²); four times the sum of the two.
KNN_PRODUCT_TOLERANCE = 16.0
#: The tolerance :func:`match_on_host` uses, in the same unit: 6, not 16. Every float32
#: computation of a squared distance |a − b|² by the product form (|a|² + |b|² − 2 a·b, any
#: summation order, with or without fused multiply-adds) lies within 2 D u (|a|² + |b|²) of
#: it (u = 2⁻²⁴; Σ|a_k b_k| ≤ |a| |b| ≤ (|a|² + |b|²) / 2 bounds the product's terms);
#: the host's and the compiled program's estimates thus differ by at most 4 D u (…), and the
#: nearest is certain where the two smallest estimates lie more than twice that apart (the
#: test is d₂ − d₁ > 2 · tolerance: 4 suffices). The program's ratio test compares distances
#: recomputed from the differences (relative error about (D + 3) u), so the host's estimate
#: of d₁² − ratio² d₂² is certain beyond (2 D + 2 (D + 3)) u (…) (1 + ratio²): 4 (D + 1.5) u.
#: 6 leaves half as much again; 16 (OpenCV's matcher's) answered 0.8 % of the tracker's model
#: keypoints unsure, a fifth of its pose calls.
POSE_MATCH_TOLERANCE = 6.0


def knn2_by_product(a: np.ndarray, b: np.ndarray, ratio: float,
                    tolerance: float = KNN_PRODUCT_TOLERANCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two nearest rows of ``b`` (B ≥ 2, D) for each row of ``a`` (A, D) by |b|² − 2 a·b
    (one float32 product, BLAS on one thread: :class:`one_blas_thread`): ((A,) nearest index,
    the first of equal estimates the lower; (A,) ratio test d₁ < ratio · d₂; (A,) unsure:
    where the nearest two or the ratio test lie within the rounding tolerance of a tie, or a
    distance is not finite, so that the reference must decide). ``tolerance``: in units of
    D · 2⁻²⁴ · (|a|² + max |b|²) (:data:`KNN_PRODUCT_TOLERANCE`)."""
    n = len(a)
    rows = np.arange(n)
    b2 = b * np.float32(-2.0)
    with one_blas_thread():
        part = a @ b2.T
    part += np.einsum("ij,ij->i", b, b)[None, :]
    i0 = part.argmin(axis=1)
    v0 = part[rows, i0].astype(np.float64)
    part[rows, i0] = np.inf
    v1 = part[rows, part.argmin(axis=1)].astype(np.float64)
    na = np.einsum("ij,ij->i", a, a).astype(np.float64)
    d0, d1 = np.maximum(na + v0, 0.0), np.maximum(na + v1, 0.0)
    r2 = float(ratio) * float(ratio)
    tol = float(tolerance) * a.shape[1] * 2.0 ** -24 * (na + float(np.max(np.einsum("ij,ij->i", b, b))))
    unsure = (~np.isfinite(d0) | ~np.isfinite(d1) | (np.abs(d0 - r2 * d1) <= tol * (1.0 + r2))
              | (d1 - d0 <= 2.0 * tol))
    return i0.astype(np.int64), d0 < r2 * d1, unsure


def match_on_host(m_desc, m_valid, f_desc, f_valid, ratio) -> tuple[np.ndarray, np.ndarray] | None:
    """The pose op's descriptor match (``fishtrack_jax.matching.match_descriptors``, not
    mutual) of the model's (C, D) descriptors to the frame's (K, D): ((C,) int32 index into
    the frame, −1 where no match; (C,) bool valid), or None where its answer is not certain.

    The compiled match takes, for each valid model keypoint, the nearest valid frame keypoint
    by its own float32 product (the first of equal distances the lower index) and keeps it
    when the two nearest pass Lowe's ratio test d₁ < ratio · d₂ (distances recomputed from
    the differences). Here the valid frame keypoints alone are compared by
    :func:`knn2_by_product`: where no valid model keypoint is unsure, every nearest index and
    ratio-test outcome is the compiled program's (the rounding of both lies well inside the
    tolerance), so the answer is its answer bit for bit; a single unsure model keypoint, a
    non-finite descriptor, or fewer than two valid frame keypoints: None (ask the program).

    ``ratio``: as the program receives it (a float32 is taken, as it is traced)."""
    m_valid = np.asarray(m_valid, bool)
    f_valid = np.asarray(f_valid, bool)
    im, jf = np.flatnonzero(m_valid), np.flatnonzero(f_valid)
    if len(jf) < 2:
        return None
    index = np.full(len(m_valid), -1, np.int32)
    valid = np.zeros(len(m_valid), bool)
    if len(im) == 0:
        return index, valid
    a = np.ascontiguousarray(np.asarray(m_desc, np.float32)[im])
    b = np.ascontiguousarray(np.asarray(f_desc, np.float32)[jf])
    j, good, unsure = knn2_by_product(a, b, float(np.float32(ratio)), POSE_MATCH_TOLERANCE)
    if unsure.any():
        return None
    valid[im] = good
    index[im[good]] = jf[j[good]]
    return index, valid


class one_blas_thread:
    """Context: numpy's OpenBLAS on one thread (restored after), where its thread setter can
    be found; else nothing changes. A tracker-sized product (10⁸ multiply-adds) is cheaper
    in CPU time on one thread, and on a loaded machine the pool's waiting threads spin."""

    _lib = None
    _looked = False

    def __enter__(self):
        lib = one_blas_thread._find()
        self._old = None
        if lib is not None:
            self._old = int(lib.scipy_openblas_get_num_threads64_())
            if self._old != 1:
                lib.scipy_openblas_set_num_threads64_(1)
        return self

    def __exit__(self, *exc):
        if self._old not in (None, 1):
            one_blas_thread._lib.scipy_openblas_set_num_threads64_(self._old)
        return False

    @staticmethod
    def _find():
        if not one_blas_thread._looked:
            one_blas_thread._looked = True
            try:
                import ctypes
                import glob
                import os

                libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
                for path in sorted(glob.glob(os.path.join(libs, "libscipy_openblas64_*.so*"))):
                    lib = ctypes.CDLL(path)
                    if hasattr(lib, "scipy_openblas_set_num_threads64_") and hasattr(
                            lib, "scipy_openblas_get_num_threads64_"):
                        one_blas_thread._lib = lib
                        break
            except OSError:
                one_blas_thread._lib = None
        return one_blas_thread._lib
