"""The ping: one beam of a mechanically scanned sonar, the unit every reader yields."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class SonarPing(NamedTuple):
    """One sonar ping (one mtHeadData packet's beam), in SI units.

    Every reader (live driver, our own capture files, SeaNet ``.V4LOG``, the UDP-hub CSV)
    yields these, so everything downstream is source-agnostic.

    Attributes:
        time_s: receive time in seconds (capture clock; seconds since the recording start
            for synthetic dives, POSIX seconds for live captures).
        bearing_rad: transducer bearing in radians, 0 = straight ahead, positive to starboard
            (converted from the head's 1/16-gradian units at the codec boundary:
            (bearing - 3200) * 2π / 6400).
        bins: echo strength per range bin, uint8 array shaped (n_bins,), bin 0 nearest.
            4-bit data are expanded to one bin per array element (values 0–15 scaled to 0–255).
        bin_spacing_m: range step between bins in metres, from ADInterval × 640 ns × c / 2.
        range_scale_m: the configured range scale in metres (eq. 5.6's S_r).
        left_limit_rad, right_limit_rad: the sector limits, same convention as bearing_rad.
        step_rad: the mechanical step between pings, radians (positive).
        gain: the receiver gain byte as sent by the head (0–255).
        hd_ctrl: the HdCtrl bit field (scan direction, continuous/sector, 8-bit, …).
        offset: byte offset of the packet's ``@`` in the source stream or file (-1 if unknown),
            so that errors and contacts can point back into the capture.
    """

    time_s: float
    bearing_rad: float
    bins: np.ndarray
    bin_spacing_m: float
    range_scale_m: float
    left_limit_rad: float = float("nan")
    right_limit_rad: float = float("nan")
    step_rad: float = float("nan")
    gain: int = 0
    hd_ctrl: int = 0
    offset: int = -1
