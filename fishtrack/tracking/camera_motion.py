"""The camera's motion between two frames, from the background (figure and ground).

A hand-held or drifting camera moves the whole image; the fish's image motion is the
camera's plus its own. The camera's part is a homography fitted robustly (OpenCV's
RANSAC, on the host) to corners tracked by pyramidal Lucas–Kanade outside the fish's box:
the background is most of the frame, so the largest consistent motion is the camera's.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig
from fishtrack.core.knn_product import KNN_PRODUCT_TOLERANCE as _KNN_TOLERANCE
from fishtrack.core.knn_product import knn2_by_product, one_blas_thread

__all__ = ["CameraMotion", "camera_image", "camera_carried_keypoints", "estimate_camera_motion",
           "apply_homography", "knn_ratio_match"]


class CameraMotion(NamedTuple):
    """Homography from the previous frame's pixels to the current frame's.

    Attributes:
        homography: (3, 3) float64, previous → current pixel coordinates (pixel centres
            at integers).
        ok: enough background corners agreed (else ``homography`` is the identity).
        n_inliers: corners agreeing with it.
    """

    homography: np.ndarray
    ok: bool
    n_inliers: int


def apply_homography(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, 2) points mapped through the (3, 3) homography ``h``."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    p = np.c_[xy, np.ones(len(xy))] @ np.asarray(h, np.float64).T
    return p[:, :2] / p[:, 2:3]


def _to_u8(gray: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(gray * 255.0), 0, 255).astype(np.uint8)


def camera_image(gray: np.ndarray, config: TrackerConfig | None = None) -> np.ndarray:
    """A gray frame as the camera fit uses it: uint8, scaled to ``camera_width`` (a frame
    is both the current and, next step, the previous one: made once)."""
    import cv2

    cfg = config or TrackerConfig()
    h, w = gray.shape
    s = min(1.0, cfg.camera_width / w)
    size = (max(8, int(round(w * s))), max(8, int(round(h * s))))
    return _to_u8(gray if s == 1.0 else cv2.resize(gray, size, interpolation=cv2.INTER_AREA))


def estimate_camera_motion(prev: np.ndarray, cur: np.ndarray, exclude_box=None,
                           config: TrackerConfig | None = None, *, prev_image: np.ndarray | None = None,
                           cur_image: np.ndarray | None = None) -> CameraMotion:
    """Homography prev → cur of the background, with the fish's box left out.

    Args:
        prev, cur: (H, W) float gray frames in [0, 1].
        exclude_box: optional (x, y, w, h) in ``prev`` whose (grown) area holds no
            corner (the fish).
        config: :class:`TrackerConfig` (``camera_*`` fields).
        prev_image, cur_image: :func:`camera_image` of ``prev`` / ``cur`` where already made.

    Returns:
        :class:`CameraMotion`; the identity with ``ok`` False where too few corners agree.
    """
    import cv2

    cfg = config or TrackerConfig()
    h, w = prev.shape
    a = camera_image(prev, cfg) if prev_image is None else prev_image
    b = camera_image(cur, cfg) if cur_image is None else cur_image
    s = min(1.0, cfg.camera_width / w)  # the scale camera_image used
    size = (a.shape[1], a.shape[0])
    mask = np.full(a.shape, 255, np.uint8)
    if exclude_box is not None:
        x, y, bw, bh = (float(v) for v in exclude_box)
        g = cfg.camera_exclude_margin * max(bw, bh)
        x0, y0 = int(max(0, (x - g) * s)), int(max(0, (y - g) * s))
        x1, y1 = int(min(a.shape[1], (x + bw + g) * s + 1)), int(min(a.shape[0], (y + bh + g) * s + 1))
        mask[y0:y1, x0:x1] = 0
    identity = CameraMotion(np.eye(3), False, 0)
    pts = cv2.goodFeaturesToTrack(a, cfg.camera_corners, 0.01, max(4.0, 0.02 * size[0]), mask=mask, blockSize=5)
    if pts is None or len(pts) < cfg.camera_min_inliers:
        return identity
    nxt, status, _err = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(15, 15), maxLevel=3)
    good = status.reshape(-1).astype(bool)
    if good.sum() < cfg.camera_min_inliers:
        return identity
    src, dst = pts.reshape(-1, 2)[good], nxt.reshape(-1, 2)[good]
    hom, inl = cv2.findHomography(src, dst, cv2.RANSAC, cfg.camera_ransac_px, maxIters=500, confidence=0.995)
    if hom is None or inl is None or int(inl.sum()) < cfg.camera_min_inliers:
        return identity
    # Back to full-resolution pixel centres: x_small = s (x + 0.5) − 0.5.
    t = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    full = np.linalg.inv(t) @ hom @ t
    return CameraMotion(full / full[2, 2], True, int(inl.sum()))


def knn_ratio_match(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """For each row of ``desc_a`` (A, D) its nearest row of ``desc_b`` (B ≥ 2, D) by L2 and
    whether it passes Lowe's ratio test: ((A,) index into ``desc_b``, (A,) bool).

    The answer is OpenCV's brute-force matcher's (``BFMatcher(NORM_L2).knnMatch`` k=2, the
    first of equal distances the lower index), bit for bit, at a fraction of its time: the
    squared distances come from one float32 matrix product (:func:`_knn2_by_product`), and
    the queries whose answer that product cannot settle — the ratio test or the nearest
    neighbour within :data:`KNN_PRODUCT_TOLERANCE` of a tie — are answered by OpenCV's
    matcher itself (its answer for a query does not depend on the other queries). These are
    the figure/ground tests between consecutive frames, whose keypoint counts vary frame to
    frame (the backend's fixed-shape matcher would compile for each pair of counts)."""
    a = np.ascontiguousarray(desc_a, np.float32)
    b = np.ascontiguousarray(desc_b, np.float32)
    if len(a) == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    if len(b) < 2 or len(a) * len(b) < KNN_PRODUCT_MIN_PAIRS:
        return _knn_ratio_match_opencv(a, b, ratio)
    j, good, unsure = _knn2_by_product(a, b, ratio)
    if unsure.any():
        j[unsure], good[unsure] = _knn_ratio_match_opencv(a[unsure], b, ratio)
    return j, good


#: Below this many (query, train) pairs OpenCV's matcher is as quick as the product.
KNN_PRODUCT_MIN_PAIRS = 4096
#: The product's rounding tolerance (:data:`fishtrack.core.knn_product.KNN_PRODUCT_TOLERANCE`).
KNN_PRODUCT_TOLERANCE = _KNN_TOLERANCE
#: The two nearest by one float32 product, and which queries it cannot settle
#: (:func:`fishtrack.core.knn_product.knn2_by_product`; the pose op's host match shares it).
_knn2_by_product = knn2_by_product


def _knn_ratio_match_opencv(a: np.ndarray, b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`knn_ratio_match` by OpenCV's matcher alone (the reference the product defers to)."""
    import cv2

    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(np.ascontiguousarray(a, np.float32),
                                              np.ascontiguousarray(b, np.float32), k=2)
    # knnMatch answers DMatch objects, one pair per query: read out once per frame's matches
    d = np.array([[m[0].distance, m[1].distance] for m in knn], np.float64).reshape(-1, 2)
    j = np.array([m[0].trainIdx for m in knn], np.int64)
    return j, d[:, 0] < ratio * d[:, 1]


#: numpy's OpenBLAS held to one thread (:class:`fishtrack.core.knn_product.one_blas_thread`).
_one_blas_thread = one_blas_thread


def _cells_near(points: np.ndarray, queries: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) bool: a query has some point within ``radius`` (a superset: the 3×3 grid cells
    of side ``radius`` around it hold a point; sorted-key lookups, no loop over points)."""
    if len(points) == 0 or len(queries) == 0:
        return np.zeros(len(queries), bool)
    pc = np.floor(points / radius).astype(np.int64)
    qc = np.floor(queries / radius).astype(np.int64)
    lo = min(int(pc.min()), int(qc.min())) - 2
    span = max(int(pc.max()), int(qc.max())) - lo + 3
    keys = np.unique((pc[:, 0] - lo) * span + (pc[:, 1] - lo))
    near = np.zeros(len(queries), bool)
    base = (qc[:, 0] - lo) * span + (qc[:, 1] - lo)
    for dx in (-1, 0, 1):  # 9 neighbouring cells, each one vectorised lookup
        for dy in (-1, 0, 1):
            k = base + dx * span + dy
            at = np.searchsorted(keys, k)
            near |= keys[np.minimum(at, len(keys) - 1)] == k
    return near


def camera_carried_keypoints(kps, prev, homography: np.ndarray, ground_px: float, ratio: float) -> np.ndarray:
    """(K,) bool: this frame's keypoints that moved with the camera since ``prev``'s frame.

    A valid keypoint of ``kps`` is carried by the camera when its nearest neighbour by
    descriptor among ``prev``'s valid keypoints passes Lowe's ratio test (OpenCV's
    brute-force L2 matcher, ``knnMatch`` k=2: the matches vary in count frame to frame) and
    lies within ``ground_px`` of where ``homography`` (``prev``'s frame → this one) carries it.

    Only keypoints that have some camera-carried ``prev`` keypoint within ``ground_px`` can
    pass, so only those are matched (the matcher's answer for a query does not depend on the
    other queries): the same mask as matching every keypoint, at the cost of the few that
    can be background — about half the matching on the real clip.

    Args:
        kps, prev: keypoints with ``xy`` (K, 2), ``descriptors`` (K, D), ``valid`` (K,) (numpy).
        homography: (3, 3) camera motion ``prev`` → this frame.
        ground_px: the bound, pixels (``TrackerConfig.ground_px``).
        ratio: Lowe's ratio (``RecognitionConfig.ratio``).
    """
    valid = np.asarray(kps.valid, bool)
    out = np.zeros(len(valid), bool)
    ia, ib = np.flatnonzero(valid), np.flatnonzero(np.asarray(prev.valid, bool))
    if len(ia) == 0 or len(ib) < 2:
        return out
    xy = np.asarray(kps.xy)
    moved_all = apply_homography(homography, np.asarray(prev.xy)[ib])
    finite = np.all(np.isfinite(moved_all), axis=1)
    # A little over the bound: the exact test below decides; this only narrows the queries.
    q = ia[_cells_near(moved_all[finite], xy[ia].astype(np.float64), ground_px * 1.01 + 1e-3)]
    if len(q) == 0:
        return out
    j, good = knn_ratio_match(np.asarray(kps.descriptors)[q], np.asarray(prev.descriptors)[ib], ratio)
    moved = apply_homography(homography, np.asarray(prev.xy)[ib[j]])
    out[q] = good & (np.linalg.norm(xy[q] - moved, axis=1) < ground_px)
    return out
