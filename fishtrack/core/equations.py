"""The thesis's equations and constants that more than one module uses: one home each.

Plain Python on purpose: the helpers use only ``+`` and ``*``, so the same function serves
numpy arrays, JAX arrays and torch tensors (and floats), and the backends and the
application call it instead of writing the formula again. Config dataclasses take their
defaults from the constants here; functions take theirs from the config.

References are to the thesis's chapters (Gabor path ch. 2, SIFT ch. 3, sonar ch. 4,
estimation ch. 5) and Lowe (2004), "Distinctive image features from scale-invariant
keypoints", IJCV 60(2), doi:10.1023/B:VISI.0000029664.99615.94.
"""

from __future__ import annotations

import math
from typing import TypeVar

__all__ = [
    "THESIS_GRAY_WEIGHTS",
    "THESIS_STRETCH_PERCENTILES",
    "BIN_CENTRE_OFFSET",
    "bin_range_m",
    "LOWE_RATIO",
    "HOUGH_ORIENTATION_BIN_RAD",
    "HOUGH_ORIENTATION_BINS",
    "HOUGH_SCALE_BIN_OCTAVES",
    "HOUGH_LOCATION_BIN_FRACTION",
    "HOUGH_MIN_VOTES",
]

T = TypeVar("T")

# --- ch. 2: the Gabor path's preprocessing ------------------------------------------------
#: Eq. 2.1: luminance I = 0.30 R + 0.59 G + 0.11 B (OpenCV and ITU-R BT.601 use
#: 0.299 / 0.587 / 0.114).
THESIS_GRAY_WEIGHTS: tuple[float, float, float] = (0.30, 0.59, 0.11)
#: Eq. 2.3 (§2.2.2): the contrast stretch maps the 5th..95th percentiles to [0, 1].
THESIS_STRETCH_PERCENTILES: tuple[float, float] = (5.0, 95.0)

# --- ch. 3: SIFT matching and Hough pose clustering --------------------------------------
#: §3.3 (Lowe 2004 §7.1): keep a match when d1 < 0.8 · d2.
LOWE_RATIO: float = 0.8
#: §3.4 (Lowe 2004 §7.3): 30° orientation bins, so 12 around the circle.
HOUGH_ORIENTATION_BIN_RAD: float = math.pi / 6
HOUGH_ORIENTATION_BINS: int = round(2 * math.pi / HOUGH_ORIENTATION_BIN_RAD)
#: §3.4: one scale bin per factor 2.
HOUGH_SCALE_BIN_OCTAVES: float = 1.0
#: §3.4: location bins of 0.25 × the maximum model dimension at the predicted scale.
HOUGH_LOCATION_BIN_FRACTION: float = 0.25
#: §3.4: clusters of fewer than 3 matches are rejected ("as few as 3 features").
HOUGH_MIN_VOTES: int = 3

# --- ch. 5: sonar range ------------------------------------------------------------------
#: Eq. 5.6 gives bin n_b (1-based) the range S_r · n_b / N_b, its far edge; the library
#: reports the bin centre, half a bin nearer.
BIN_CENTRE_OFFSET: float = 0.5


def bin_range_m(index: T, bin_spacing_m) -> T:
    """Range in metres of 0-based bin ``index``: its centre, ``(index + 0.5) · spacing``
    (eq. 5.6 with the spacing from ADInterval × 640 ns × c / 2, its better form).

    ``index`` and ``bin_spacing_m`` broadcast (numpy, JAX, torch or floats); fractional
    indices give fractional positions.

    >>> bin_range_m(0, 0.025), round(bin_range_m(199, 0.025), 6)
    (0.0125, 4.9875)
    """
    return (index + BIN_CENTRE_OFFSET) * bin_spacing_m
