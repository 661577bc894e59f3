"""Least-squares similarity fitting and verification (the twin of the backends' ``fit_affine``).

A fish is long and thin and its few keypoints often lie near one line, so an affine's
extra freedom is unconstrained where a similarity (shift, rotation, scale) is not.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_similarity", "verify_similarity"]


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares similarity dst ≈ s R src + t (closed form, float64).

    Args:
        src, dst: (N, 2) corresponding points, N ≥ 2.

    Returns:
        ((2, 3) matrix [sR | t], scale s); scale 0 when the points coincide.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - ms, dst - md
    den = float(np.sum(xs * xs))
    if den <= 0:
        return np.hstack([np.eye(2), (md - ms)[:, None]]), 0.0
    a = float(np.sum(xs[:, 0] * xd[:, 0] + xs[:, 1] * xd[:, 1])) / den
    b = float(np.sum(xs[:, 0] * xd[:, 1] - xs[:, 1] * xd[:, 0])) / den
    m = np.array([[a, -b], [b, a]])
    return np.hstack([m, (md - m @ ms)[:, None]]), math.hypot(a, b)


def verify_similarity(src: np.ndarray, dst: np.ndarray, seed: np.ndarray, candidates: np.ndarray,
                      residual_tol: float, *, max_iter: int = 8, min_inliers: int = 3):
    """Fit, clean and verify a similarity pose from matches (the twin of ``fit_affine``).

    Starting from the ``seed`` matches (a Hough cluster), each iteration refits the
    least-squares similarity and drops the matches whose residual exceeds
    ``max(residual_tol, half the largest residual)``; then every candidate within
    ``residual_tol`` joins, the similarity is refitted, and the inliers are the
    candidates within ``residual_tol`` of it.

    Args:
        src, dst: (M, 2) model and frame positions of the matches, pixels.
        seed: (M,) bool, the cluster's members.
        candidates: (M,) bool, matches allowed to join (the valid ones).
        residual_tol: residual bound, pixels.
        max_iter: bound on the outlier-removal iterations.
        min_inliers: matches needed to accept.

    Returns:
        ((2, 3) similarity matrix, (M,) bool inliers), or None when not verified.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    candidates = np.asarray(candidates, bool) & np.all(np.isfinite(src), 1) & np.all(np.isfinite(dst), 1)
    mask = np.asarray(seed, bool) & candidates

    def residuals(m):
        return np.linalg.norm(src @ m[:, :2].T + m[:, 2] - dst, axis=1)

    for _ in range(max_iter):
        if mask.sum() < 2:
            return None
        m, _s = fit_similarity(src[mask], dst[mask])
        r = residuals(m)
        keep = mask & (r <= max(residual_tol, 0.5 * float(r[mask].max())))
        if np.array_equal(keep, mask):
            break
        mask = keep
    if mask.sum() < 2:
        return None
    m, _s = fit_similarity(src[mask], dst[mask])
    join = candidates & (residuals(m) <= residual_tol)
    if join.sum() >= 2:
        m, _s = fit_similarity(src[join], dst[join])
    inliers = candidates & (residuals(m) <= residual_tol)
    if inliers.sum() < min_inliers or _s <= 0:
        return None
    return m, inliers

