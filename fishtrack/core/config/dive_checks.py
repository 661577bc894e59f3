"""Plausible ranges for a dive's metadata and clocks (`fishtrack.dive`), checked on opening.

Not from the thesis: limits found by a bad-input probe (issue 14), where values far outside
these gave all-NaN results with exit status 0.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DiveBounds"]


@dataclass(frozen=True)
class DiveBounds:
    """Limits on a dive's metadata; outside them the dive is refused when opened.

    Attributes:
        fps_min_hz, fps_max_hz: frame rate. No underwater camera records below one frame in
            10 s or above 1 kHz; 1e-300 or 1e300 Hz made every time NaN or infinite.
        principal_point_margin: cx may lie in [−m·width, (1 + m)·width] (likewise cy with
            height): a principal point more than one image size outside the image is a typo
            (cx = 1e9 made every bearing ±90° and the estimate NaN).
        focal_px_max_per_width: focal_px ≤ this × width (a 0.06° field of view); larger is
            a unit error (mm or µm given as pixels).
        clock_tolerance_s: the sonar pings' time span is widened by this on each side before
            it is compared with the video's (one Micron sweep takes a few seconds; clocks
            drift by less).
        clock_min_overlap: when the two spans overlap by less than this fraction of the
            shorter one, the sonar and video clocks are reported as mismatched (a capture
            started a little before or after the video still overlaps most of it).
    """

    fps_min_hz: float = 0.1
    fps_max_hz: float = 1000.0
    principal_point_margin: float = 1.0
    focal_px_max_per_width: float = 1000.0
    clock_tolerance_s: float = 2.0
    clock_min_overlap: float = 0.5
