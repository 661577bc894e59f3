"""Static plans shared by both backends: shapes, blur schedules, weights and layouts.

Everything here is computed on the host from configuration and image sizes only (numpy and
Python numbers, never a traced or device array), so that :mod:`fishtrack_jax` and
:mod:`fishtrack_torch` build the same static structure from one definition: the SIFT octave
shapes and blur schedule (thesis §3.2, OpenCV's ``createInitialImage`` / ``buildGaussianPyramid``),
the flat octave buffer layout, the descriptor's spatial weights (§3.2.4), the sonar opening's
disk footprint (eq. 4.5–4.7) and the packed-key layout of the Hough pose vote (§3.4).

:func:`cube_derivatives` is the one piece of traced math here: the SIFT refinement's central
differences (eq. 3.7–3.8), written with indexing and arithmetic only, so that the same code
runs on JAX arrays and torch tensors.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config.sift import SiftConfig

__all__ = [
    "FlatLayout",
    "flat_layout",
    "octave_shapes",
    "level_sigmas",
    "spatial_weights",
    "disk_footprint",
    "cube_derivatives",
    "HOUGH_SCALE_HALF",
    "HOUGH_LOCATION_HALF",
    "HOUGH_INVALID_KEY",
]

# Extrema need a 3×3 neighbourhood `border` samples away from every edge; smaller octaves
# cannot hold one and are not built.
_MIN_EXTRA = 3

#: Packed Hough key layout (§3.4): scale bins in [-16, 16), location bins in [-512, 512) per
#: axis; votes outside these ranges are dropped (a prediction > 512 bins away is an outlier).
HOUGH_SCALE_HALF = 16
HOUGH_LOCATION_HALF = 512
#: Key of a vote that does not count (int32 max: sorts after every real key).
HOUGH_INVALID_KEY = 2**31 - 1


class FlatLayout(NamedTuple):
    """Static (numpy) layout of a flat buffer: per octave, base offset, levels, rows, cols.

    A sample of octave o, level l, row r, column c sits at ``base[o] + (l·H_o + r)·W_o + c``.
    """

    base: np.ndarray  # (O,) int
    levels: np.ndarray  # (O,)
    heights: np.ndarray  # (O,)
    widths: np.ndarray  # (O,)


def flat_layout(shapes: list[tuple[int, int, int]]) -> FlatLayout:
    """Layout of octaves of ``(L, H_o, W_o)`` samples concatenated in order."""
    sizes = [l * h * w for l, h, w in shapes]
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    return FlatLayout(base=base, levels=np.array([l for l, _, _ in shapes]),
                      heights=np.array([h for _, h, _ in shapes]),
                      widths=np.array([w for _, _, w in shapes]))


def octave_shapes(height: int, width: int, config: SiftConfig) -> list[tuple[int, int]]:
    """Static ``(H_o, W_o)`` of every octave for an input of ``height × width``.

    OpenCV's count, round(log2(min side of the base)) − 2 (+1 for the doubled base), limited
    to octaves with at least ``2·border + 3`` samples per side (smaller ones cannot hold an
    accepted extremum). May be empty for tiny inputs.
    """
    h0, w0 = (2 * height, 2 * width) if config.double_image else (height, width)
    if min(h0, w0) < 1:
        return []
    if config.n_octaves is not None:
        n = config.n_octaves
    else:
        n = int(round(math.log2(min(h0, w0)) - 2)) + (1 if config.double_image else 0)
    shapes = []
    h, w = h0, w0
    for _ in range(max(n, 0)):
        if min(h, w) < 2 * config.border + _MIN_EXTRA:
            break
        shapes.append((h, w))
        h, w = h // 2, w // 2
    return shapes


def level_sigmas(config: SiftConfig) -> tuple[float, list[float]]:
    """(blur of the base image, incremental blurs of levels 1 … S + 2), in samples.

    The base blur is sqrt(max(σ0² − b², 0.01)) with b = 2·assumed_blur for a doubled image
    (OpenCV's ``createInitialImage``); level i adds sqrt(σ_i² − σ_{i−1}²), σ_i = σ0·2^(i/S).
    """
    s = config.n_scales_per_octave
    b = config.assumed_blur * (2.0 if config.double_image else 1.0)
    base = math.sqrt(max(config.sigma0**2 - b * b, 0.01))
    k = 2.0 ** (1.0 / s)
    inc = []
    for i in range(1, s + 3):
        prev = config.sigma0 * k ** (i - 1)
        inc.append(math.sqrt((prev * k) ** 2 - prev**2))
    return base, inc


def spatial_weights(config: SiftConfig) -> tuple[np.ndarray, np.ndarray]:
    """Sample coordinates (n,) in cells and the (n, d) tent × Gaussian weights of one axis."""
    d = config.desc_width
    m = config.desc_samples_per_cell
    n = (d + 1) * m
    u = -(d + 1) / 2 + (np.arange(n) + 0.5) / m  # cell units, keypoint at 0
    ubin = u + d / 2 - 0.5  # cell centres at 0 … d − 1
    tent = np.maximum(0.0, 1.0 - np.abs(ubin[:, None] - np.arange(d)[None, :]))
    gauss = np.exp(-(u * u) / (2.0 * (d / 2) ** 2))
    return u.astype(np.float32), (tent * gauss[:, None]).astype(np.float32)


def disk_footprint(radius: int) -> np.ndarray:
    """Disk structuring element {(m, n): m² + n² <= r²}, bool (2r+1, 2r+1) (skimage ``disk``)."""
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return (x * x + y * y) <= radius * radius


def cube_derivatives(v):
    """Value, gradient (x, y, σ) and Hessian of 3×3×3 DoG cubes (central differences).

    Args:
        v: (..., 27) samples of each cube, index ``(dl + 1)·9 + (dr + 1)·3 + (dc + 1)`` for the
            offsets dl (layer), dr (row), dc (column) in {−1, 0, 1}; any array type with
            ``...`` indexing and arithmetic (JAX, torch, numpy).

    Returns:
        (D, (dx, dy, dσ), (dxx, dyy, dσσ, dxy, dxσ, dyσ)), each (...) — the Taylor terms of
        eq. 3.7–3.8 in octave samples and layers.
    """
    def at(dl, dr, dc):
        return v[..., (dl + 1) * 9 + (dr + 1) * 3 + (dc + 1)]

    c = at(0, 0, 0)
    dx = 0.5 * (at(0, 0, 1) - at(0, 0, -1))
    dy = 0.5 * (at(0, 1, 0) - at(0, -1, 0))
    ds = 0.5 * (at(1, 0, 0) - at(-1, 0, 0))
    dxx = at(0, 0, 1) + at(0, 0, -1) - 2 * c
    dyy = at(0, 1, 0) + at(0, -1, 0) - 2 * c
    dss = at(1, 0, 0) + at(-1, 0, 0) - 2 * c
    dxy = 0.25 * (at(0, 1, 1) - at(0, 1, -1) - at(0, -1, 1) + at(0, -1, -1))
    dxs = 0.25 * (at(1, 0, 1) - at(1, 0, -1) - at(-1, 0, 1) + at(-1, 0, -1))
    dys = 0.25 * (at(1, 1, 0) - at(1, -1, 0) - at(-1, 1, 0) + at(-1, -1, 0))
    return c, (dx, dy, ds), (dxx, dyy, dss, dxy, dxs, dys)
