"""Pings → scans (sweeps), polar images, batches for the accelerator, fan and waterfall views.

A mechanically scanned sonar delivers one beam (ping) at a time; a *scan* is one sweep of the
head across its sector (thesis §4.1.2, §4.4: 90° in about 4 s). This module groups pings into
scans, turns each into a polar image (rows = bearings, columns = range bins, float32 in [0, 1]),
resamples scans onto a fixed bearing grid so that many can be processed as one batch
(``scans_to_batch``), and draws the Cartesian fan image and the waterfall for people to look at.

Conventions: bearing 0 = straight ahead, positive to starboard (radians); range of bin ``i`` is
the bin centre ``(i + 0.5) * bin_spacing_m`` (:func:`bin_range_m`, eq. 5.6).
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Sequence

import cv2
import numpy as np

from ..core import equations
from .ping import SonarPing

__all__ = [
    "Scan",
    "ScanBatch",
    "FanGeometry",
    "bin_range_m",
    "range_to_bin",
    "polar_to_cartesian",
    "split_sweeps",
    "pings_to_scans",
    "scans_to_batch",
    "polar_to_fan",
    "fan_pixel",
    "waterfall",
]

#: A bearing jump larger than this many median steps starts a new scan (a sector scan that
#: always runs one way jumps back from the right limit to the left one).
_MAX_GAP_STEPS = 4.0


def bin_range_m(index: np.ndarray | float, bin_spacing_m: np.ndarray | float) -> np.ndarray:
    """Range in metres of (fractional) 0-based bin ``index``: the bin centre (eq. 5.6).

    Eq. 5.6, ρ = S_r · n_b / N_b with 1-based ``n_b``, is the far edge of bin ``n_b``; with the
    spacing from ADInterval (ADInterval × 640 ns × c / 2) the centre of 0-based bin ``i`` is
    ``(i + 0.5) * spacing``.
    """
    return equations.bin_range_m(np.asarray(index, dtype=np.float64), np.asarray(bin_spacing_m, dtype=np.float64))


def range_to_bin(range_m: np.ndarray | float, bin_spacing_m: np.ndarray | float) -> np.ndarray:
    """Fractional 0-based bin index whose centre lies at ``range_m`` (inverse of bin_range_m)."""
    return np.asarray(range_m, dtype=np.float64) / np.asarray(bin_spacing_m, dtype=np.float64) - 0.5


def polar_to_cartesian(range_m: np.ndarray | float, bearing_rad: np.ndarray | float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Sonar-frame Cartesian position (X forward, Y starboard) of a range and bearing.

    Eq. 5.7 writes X_s = ρ sin(270° − φ_s), Y_s = ρ cos(270° − φ_s) with φ_s the head's own
    bearing, for which straight ahead is 180° (SeaNet's 3200 of 6400). With our bearing
    φ = φ_s − 180° that is X = ρ cos φ, Y = ρ sin φ, which this returns.
    """
    r = np.asarray(range_m, dtype=np.float64)
    b = np.asarray(bearing_rad, dtype=np.float64)
    return r * np.cos(b), r * np.sin(b)


class Scan(NamedTuple):
    """One sweep of the head: its pings in the order they arrived.

    Attributes:
        times_s: (n,) float64 receive time of each ping.
        bearings_rad: (n,) float64 bearing of each ping, unwrapped within the scan (so a
            continuous scan through ±π stays monotonic).
        image: (n, n_bins) float32 in [0, 1], bins / 255, row k = ping k.
        bin_spacing_m: range step between bins (metres).
        range_scale_m: configured range scale (eq. 5.6's S_r).
        direction: +1 when the bearing increases through the scan (to starboard), -1 otherwise.
        first_ping: index of the scan's first ping in the source sequence.
        step_rad: the median bearing step between pings (positive).
    """

    times_s: np.ndarray
    bearings_rad: np.ndarray
    image: np.ndarray
    bin_spacing_m: float
    range_scale_m: float
    direction: int
    first_ping: int
    step_rad: float


class ScanBatch(NamedTuple):
    """Scans resampled to a common bearing grid, ready for the batched ops.

    Row ``r`` of scan ``b`` lies at bearing ``bearing0_rad[b] + r * bearing_step_rad[b]``.

    Attributes:
        polar: (B, n_bearings, n_bins) float32 in [0, 1]; invalid pixels are 0.
        valid: (B, n_bearings, n_bins) bool; pixels that hold a measured bin.
        row_times_s: (B, n_bearings) float64; when the beam pointed along each row (NaN for
            invalid rows).
        bearing0_rad: (B,) float64 bearing of row 0.
        bearing_step_rad: (B,) float64 bearing step between rows (positive).
        bin_spacing_m: (B,) float64 range step between columns.
    """

    polar: np.ndarray
    valid: np.ndarray
    row_times_s: np.ndarray
    bearing0_rad: np.ndarray
    bearing_step_rad: np.ndarray
    bin_spacing_m: np.ndarray


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def split_sweeps(bearings_rad: Sequence[float] | np.ndarray,
                 keys: Sequence[object] | None = None) -> list[tuple[int, int]]:
    """Split a ping sequence into sweeps; returns ``[(start, stop), …]`` index ranges.

    A new sweep starts where the head reverses (ping-pong sector scan), where the bearing jumps
    by more than ``_MAX_GAP_STEPS`` median steps (a one-way sector scan flying back to its
    start, or lost pings), where a continuous scan completes a full turn, or where ``keys``
    (e.g. (n_bins, bin spacing) per ping) change. A repeated bearing (zero step) stays in the
    current sweep.

    Args:
        bearings_rad: (n,) ping bearings in radians (any wrapping).
        keys: optional (n,) hashable settings per ping; a change starts a new sweep.
    """
    b = np.asarray(bearings_rad, dtype=np.float64)
    n = b.size
    if n == 0:
        return []
    d = _wrap(np.diff(b))
    nz = np.abs(d[np.abs(d) > 1e-9])
    step = float(np.median(nz)) if nz.size else 0.0
    bounds = [0]
    direction = 0
    turned = 0.0
    for i in range(1, n):
        di = float(d[i - 1])
        new = False
        if keys is not None and keys[i] != keys[i - 1]:
            new = True
        elif step > 0 and abs(di) > _MAX_GAP_STEPS * step:
            new = True
        elif abs(di) > 1e-9:
            s = 1 if di > 0 else -1
            if direction == 0:
                direction = s
            elif s != direction:
                new = True
            elif abs(turned + di) >= 2 * np.pi - 0.5 * step:
                new = True
        if new:
            bounds.append(i)
            direction = 0
            turned = 0.0
        else:
            turned += di if abs(di) > 1e-9 else 0.0
    bounds.append(n)
    return [(bounds[k], bounds[k + 1]) for k in range(len(bounds) - 1)]


def pings_to_scans(pings: Iterable[SonarPing], *, min_pings: int = 2) -> list[Scan]:
    """Group pings into scans (see :func:`split_sweeps`) and build each scan's polar image.

    Args:
        pings: SonarPing objects in arrival order.
        min_pings: scans with fewer pings (fragments at a reversal or a settings change) are
            dropped.

    Returns:
        the scans, in time order.
    """
    pings = list(pings)
    if not pings:
        return []
    keys = [(int(np.asarray(p.bins).size), round(float(p.bin_spacing_m), 9)) for p in pings]
    bearings = np.array([p.bearing_rad for p in pings], dtype=np.float64)
    scans = []
    for start, stop in split_sweeps(bearings, keys):
        if stop - start < min_pings:
            continue
        chunk = pings[start:stop]
        b = np.unwrap(bearings[start:stop])
        img = np.stack([np.asarray(p.bins, dtype=np.uint8) for p in chunk]).astype(np.float32) / 255.0
        d = np.diff(b)
        nz = np.abs(d[np.abs(d) > 1e-9])
        step = float(np.median(nz)) if nz.size else float(abs(chunk[0].step_rad) or 0.0)
        direction = 1 if (b[-1] - b[0]) >= 0 else -1
        scans.append(Scan(
            times_s=np.array([p.time_s for p in chunk], dtype=np.float64),
            bearings_rad=b, image=img, bin_spacing_m=float(chunk[0].bin_spacing_m),
            range_scale_m=float(chunk[0].range_scale_m), direction=direction,
            first_ping=start, step_rad=step))
    return scans


def scans_to_batch(scans: Sequence[Scan], n_bearings: int, n_bins: int, *,
                   bearing_step_rad: float | None = None,
                   bin_spacing_m: float | None = None,
                   bearing_origin_rad: float | None = None) -> ScanBatch:
    """Resample scans onto a per-scan uniform polar grid of fixed size, for batching.

    Row 0 is the scan's smallest bearing, so a ping-pong sweep running to port is flipped
    into ascending bearing order. Two modes:

    * native (``bearing_step_rad`` and ``bin_spacing_m`` None): rows step by the scan's median
      ping step and each row takes the nearest ping (no interpolation: the bins stay measured
      values); a row with no ping within half a step is invalid; columns are the scan's bins.
    * resampled: rows step by ``bearing_step_rad`` and columns by ``bin_spacing_m`` (column j
      centred at (j + 0.5) · bin_spacing_m), bilinear between neighbouring pings and bins.
      This sets the pixel size the fixed-radius opening (eq. 4.5–4.7) works at.

    Rows past the scan's bearing span and columns past its last bin are invalid (0); a longer
    scan is cropped at the far bearing, longer pings at the far range.

    Args:
        scans: B scans.
        n_bearings: rows of the batch (capacity).
        n_bins: columns of the batch.
        bearing_step_rad, bin_spacing_m: the resampled grid, or None for native (both or none).
        bearing_origin_rad: resampled mode only: row 0 of *every* scan lies at this bearing
            (rows outside a scan's span are invalid), so that a row is the same bearing in every
            scan (the background model compares scans pixel by pixel). Default: each scan's own
            smallest bearing.

    Returns:
        a :class:`ScanBatch` with arrays shaped (B, n_bearings, n_bins) and (B, n_bearings).
    """
    if n_bearings < 1 or n_bins < 1:
        raise ValueError(f"scans_to_batch: n_bearings and n_bins must be >= 1, got {n_bearings}, {n_bins}")
    if (bearing_step_rad is None) != (bin_spacing_m is None):
        raise ValueError("scans_to_batch: give both bearing_step_rad and bin_spacing_m, or neither")
    B = len(scans)
    polar = np.zeros((B, n_bearings, n_bins), np.float32)
    valid = np.zeros((B, n_bearings, n_bins), bool)
    row_t = np.full((B, n_bearings), np.nan)
    b0 = np.zeros(B)
    step = np.zeros(B)
    dr = np.zeros(B)
    for k, s in enumerate(scans):
        order = np.argsort(s.bearings_rad, kind="stable")
        bs = s.bearings_rad[order]
        img = s.image[order]
        ts = s.times_s[order]
        if bearing_step_rad is None:
            st = s.step_rad if s.step_rad > 0 else 1.0
            grid = bs[0] + st * np.arange(n_bearings)
            j = np.clip(np.searchsorted(bs, grid), 1, max(bs.size - 1, 1))
            if bs.size > 1:
                left_closer = np.abs(grid - bs[j - 1]) <= np.abs(bs[j] - grid)
                nearest = np.where(left_closer, j - 1, j)
            else:
                nearest = np.zeros(n_bearings, int)
            ok = np.abs(bs[nearest] - grid) <= 0.5 * st + 1e-9
            nb = min(n_bins, img.shape[1])
            polar[k, :, :nb] = np.where(ok[:, None], img[nearest, :nb], 0.0)
            valid[k, :, :nb] = ok[:, None]
            row_t[k] = np.where(ok, ts[nearest], np.nan)
            b0[k], step[k], dr[k] = bs[0], st, s.bin_spacing_m
            continue
        st, sp = float(bearing_step_rad), float(bin_spacing_m)
        origin = bs[0] if bearing_origin_rad is None else float(bearing_origin_rad)
        grid = origin + st * np.arange(n_bearings)
        ok = (grid <= bs[-1] + 1e-9) & (grid >= bs[0] - 1e-9)
        fr = np.interp(grid, bs, np.arange(bs.size, dtype=np.float64))
        r0 = np.clip(np.floor(fr).astype(int), 0, bs.size - 1)
        r1 = np.minimum(r0 + 1, bs.size - 1)
        wr = (fr - r0)[:, None]
        rows = img[r0] * (1 - wr) + img[r1] * wr
        fc = range_to_bin(equations.bin_range_m(np.arange(n_bins), sp), s.bin_spacing_m)
        okc = fc <= img.shape[1] - 1 + 1e-9
        fc = np.clip(fc, 0.0, img.shape[1] - 1)
        c0 = np.floor(fc).astype(int)
        c1 = np.minimum(c0 + 1, img.shape[1] - 1)
        wc = (fc - c0)[None, :]
        vals = rows[:, c0] * (1 - wc) + rows[:, c1] * wc
        v = ok[:, None] & okc[None, :]
        polar[k] = np.where(v, vals, 0.0)
        valid[k] = v
        row_t[k] = np.where(ok, np.interp(fr, np.arange(bs.size), ts), np.nan)
        b0[k], step[k], dr[k] = origin, st, sp
    return ScanBatch(polar, valid, row_t, b0, step, dr)


class FanGeometry(NamedTuple):
    """Where the sonar sits in a fan image: apex pixel (x, y) and metres per pixel.

    Forward (bearing 0) points up the image, starboard to the right.
    """

    apex_x: float
    apex_y: float
    m_per_px: float


def fan_pixel(range_m: np.ndarray | float, bearing_rad: np.ndarray | float,
              geometry: FanGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (x, y) of a point at ``range_m`` / ``bearing_rad`` in a fan image."""
    X, Y = polar_to_cartesian(range_m, bearing_rad)
    return geometry.apex_x + Y / geometry.m_per_px, geometry.apex_y - X / geometry.m_per_px


def polar_to_fan(image: np.ndarray, bearings_rad: np.ndarray, bin_spacing_m: float, *,
                 width: int = 400, max_range_m: float | None = None,
                 interpolation: int = cv2.INTER_LINEAR) -> tuple[np.ndarray, FanGeometry]:
    """Cartesian (plan-view) fan image of one scan, vectorised with ``cv2.remap``.

    Args:
        image: (n, n_bins) polar image, row k at ``bearings_rad[k]``; any float or uint8.
        bearings_rad: (n,) bearings of the rows (any order; need not be uniform).
        bin_spacing_m: range step between columns.
        width: output width in pixels; the height follows from the sector.
        max_range_m: range at the fan's edge (default: the last bin's far edge).
        interpolation: cv2 interpolation flag (``INTER_NEAREST`` keeps bins crisp).

    Returns:
        (fan, geometry): fan image (H, width) float32 (0 outside the fan) and the
        :class:`FanGeometry` to place points with :func:`fan_pixel`.
    """
    img = np.asarray(image, dtype=np.float32)
    b = np.asarray(bearings_rad, dtype=np.float64)
    if img.ndim != 2 or img.shape[0] != b.size:
        raise ValueError(f"polar_to_fan: image {img.shape} does not match {b.size} bearings")
    order = np.argsort(b)
    img, b = img[order], b[order]
    rmax = float(max_range_m) if max_range_m else img.shape[1] * bin_spacing_m
    lo, hi = float(b[0]), float(b[-1])
    # Extent of the fan in metres: lateral from the sector's sides, forward from the ranges.
    angles = np.concatenate([np.linspace(lo, hi, 64), [0.0] if lo < 0 < hi else []])
    ys = rmax * np.sin(angles)
    xs = rmax * np.cos(angles)
    y_min, y_max = min(0.0, ys.min()), max(0.0, ys.max())
    x_min, x_max = min(0.0, xs.min()), max(0.0, xs.max())
    mpp = (y_max - y_min) / max(width - 1, 1)
    height = int(math.ceil((x_max - x_min) / mpp)) + 1
    geom = FanGeometry(apex_x=-y_min / mpp, apex_y=x_max / mpp, m_per_px=mpp)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    Y = (xx - geom.apex_x) * mpp
    X = (geom.apex_y - yy) * mpp
    rho = np.hypot(X, Y)
    phi = np.arctan2(Y, X)
    col = range_to_bin(rho, bin_spacing_m)
    # Row coordinate: fractional index into the (sorted) bearings; outside the sector → -1.
    half = 0.5 * (np.median(np.diff(b)) if b.size > 1 else 0.0)
    row = np.interp(phi, b, np.arange(b.size, dtype=np.float64))
    outside = (phi < lo - half) | (phi > hi + half) | (rho > rmax)
    row = np.where(outside, -10.0, row)
    fan = cv2.remap(img, col.astype(np.float32), row.astype(np.float32), interpolation,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return fan, geom


def waterfall(pings: Iterable[SonarPing], n_bins: int | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Waterfall view: one row per ping in time order, bins along the columns.

    Args:
        pings: SonarPing objects.
        n_bins: columns (default: the longest ping); shorter pings are zero-padded.

    Returns:
        (image (n, n_bins) float32 in [0, 1], times_s (n,), bearings_rad (n,)).
    """
    pings = list(pings)
    if n_bins is None:
        n_bins = max((np.asarray(p.bins).size for p in pings), default=0)
    out = np.zeros((len(pings), n_bins), np.float32)
    for k, p in enumerate(pings):
        v = np.asarray(p.bins, dtype=np.float32)[:n_bins] / 255.0
        out[k, :v.size] = v
    return (out, np.array([p.time_s for p in pings], dtype=np.float64),
            np.array([p.bearing_rad for p in pings], dtype=np.float64))
