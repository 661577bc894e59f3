"""Detector/descriptor quality under a known homography (Mikolajczyk & Schmid, IJCV 2005).

Backend-neutral numpy helpers, shared by the JAX and torch SIFT tests:

* :func:`random_pair` warps a uint8 image by a random known homography (rotation, scale,
  slight perspective, optional blur and brightness change);
* :func:`repeatability`: the fraction of keypoints (of the smaller set, both restricted to
  the region visible in both images) that have a one-to-one partner in the other image
  within ``tol`` px after reprojection;
* :func:`matching_score`: nearest-neighbour descriptor matches (Lowe ratio ≤ 0.8) that are
  correct (reprojection error ≤ ``tol`` px), over the same denominator;
* :func:`centre_square_photo`: a scikit-image photograph as the SIFT tests' uint8 input.
"""

from __future__ import annotations

import numpy as np


def project(h: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply the 3×3 homography ``h`` to (N, 2) points."""
    p = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ h.T
    return p[:, :2] / p[:, 2:3]


def random_homography(rng: np.random.Generator, shape: tuple[int, int], *, scale=(0.5, 2.0),
                      max_angle=np.pi, perspective=2e-4) -> np.ndarray:
    """A homography about the image centre: rotation, isotropic scale, small perspective."""
    h, w = shape
    c = np.array([[1, 0, -(w - 1) / 2], [0, 1, -(h - 1) / 2], [0, 0, 1]], float)
    ang = rng.uniform(-max_angle, max_angle)
    s = float(np.exp(rng.uniform(np.log(scale[0]), np.log(scale[1]))))
    r = np.array([[s * np.cos(ang), -s * np.sin(ang), 0], [s * np.sin(ang), s * np.cos(ang), 0],
                  [0, 0, 1]])
    p = np.eye(3)
    p[2, :2] = rng.uniform(-perspective, perspective, 2)
    t = np.array([[1, 0, rng.uniform(-0.05, 0.05) * w], [0, 1, rng.uniform(-0.05, 0.05) * h],
                  [0, 0, 1]])
    return np.linalg.inv(c) @ t @ p @ r @ c


def random_pair(img: np.ndarray, rng: np.random.Generator, *, blur: float = 0.0,
                gain: float = 1.0, bias: float = 0.0, **kw):
    """(warped uint8 image, H) with pixel x' ~ H x (pixel centres at integers)."""
    import cv2

    hmat = random_homography(rng, img.shape, **kw)
    out = cv2.warpPerspective(img, hmat, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out = out.astype(np.float32)
    if blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    out = np.clip(out * gain + bias, 0, 255).round().astype(np.uint8)
    return out, hmat


def _common(xy1, h, shape2, margin=0.0):
    p = project(h, xy1)
    hh, ww = shape2
    return (p[:, 0] >= margin) & (p[:, 0] <= ww - 1 - margin) & (p[:, 1] >= margin) & (
        p[:, 1] <= hh - 1 - margin)


def _restrict(xy1, xy2, h, shape1, shape2):
    m1 = _common(xy1, h, shape2)
    m2 = _common(xy2, np.linalg.inv(h), shape1)
    return m1, m2


def repeatability(xy1, xy2, h, shape1, shape2, tol: float = 3.0) -> float:
    """One-to-one (greedy by distance) correspondences within ``tol`` px / min(n1, n2)."""
    m1, m2 = _restrict(xy1, xy2, h, shape1, shape2)
    a, b = xy1[m1], xy2[m2]
    if len(a) == 0 or len(b) == 0:
        return 0.0
    d = np.linalg.norm(project(h, a)[:, None] - b[None], axis=-1)
    pairs = np.argwhere(d <= tol)
    order = np.argsort(d[pairs[:, 0], pairs[:, 1]], kind="stable")
    used1, used2, n = set(), set(), 0
    for i, j in pairs[order]:
        if i not in used1 and j not in used2:
            used1.add(i)
            used2.add(j)
            n += 1
    return n / min(len(a), len(b))


def matching_score(xy1, d1, xy2, d2, h, shape1, shape2, tol: float = 3.0,
                   ratio: float = 0.8) -> float:
    """Correct ratio-test nearest-neighbour matches / min(n1, n2) in the common region."""
    m1, m2 = _restrict(xy1, xy2, h, shape1, shape2)
    a, b, da, db = xy1[m1], xy2[m2], d1[m1], d2[m2]
    if len(a) < 1 or len(b) < 2:
        return 0.0
    dist = np.linalg.norm(da[:, None] - db[None], axis=-1)
    nn = np.argsort(dist, axis=1)[:, :2]
    best = dist[np.arange(len(a)), nn[:, 0]]
    second = dist[np.arange(len(a)), nn[:, 1]]
    keep = best <= ratio * second
    err = np.linalg.norm(project(h, a) - b[nn[:, 0]], axis=-1)
    return float(np.sum(keep & (err <= tol))) / min(len(a), len(b))


def centre_square_photo(name: str, size: int) -> np.ndarray:
    """scikit-image's photograph ``name`` in gray, its centre square resized to size×size
    (uint8; area interpolation)."""
    import cv2
    import skimage.data

    img = getattr(skimage.data, name)()
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    h, w = img.shape
    s = min(h, w)
    img = img[(h - s) // 2:(h - s) // 2 + s, (w - s) // 2:(w - s) // 2 + s]
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
