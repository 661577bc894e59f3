"""What stands out of a real scan: contrast relative to the scan's own statistics, less the
static background learned over sweeps (``SonarProcessingConfig(threshold="relative")``).

Backend-neutral numpy, vectorised over a batch of scans on a common polar grid (row r of every
scan at the same bearing, ``scans_to_batch(..., bearing_origin_rad=...)``):

1. :func:`contrast` — each pixel in robust standard deviations above its scan's level at that
   range (median over the scan's bearings, pooled over ``level_window_m`` of range; spread from
   the median absolute deviation). Gain scales the levels and spreading loss / time-varied
   gain bend them with range; the contrast is free of both. Then each ping's own median
   contrast is taken off (a ping brighter along its whole length is a radial streak).
2. :func:`background_cells` — per sweep, the maximum contrast in each bearing × range cell;
   :func:`background_for` / :class:`RunningBackground` — per sweep, what came back near each
   cell in several of the *previous* sweeps (a static return; a moving fish is elsewhere in
   them). Causal: a sweep's background never depends on later sweeps.
3. :func:`foreground` — the image the §4.3.2 chain runs on: the contrast less the background,
   where it reaches ``support_sigma``; after the opening a region counts only when its peak
   reaches ``detect_sigma`` (:func:`region_stands_out`), so a scan where nothing stands out
   has no target.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.ndimage import maximum_filter, uniform_filter1d

from fishtrack.core.config.sonar import SonarProcessingConfig

from .scans import ScanBatch

__all__ = ["contrast", "cell_shape", "background_cells", "background_for", "grow_cells", "RunningBackground",
           "foreground", "region_stands_out"]

#: MAD → standard deviation for Gaussian data (1 / Φ⁻¹(3/4)).
_MAD_TO_SD = 1.4826


def _quiet_nan(fn, *a, **k):
    # All-NaN slices (rows or columns with no data) are expected here; they give NaN.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(*a, **k)


def _scan_level(p: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median and MAD over the valid rows of one scan, per column (NaN where no data).

    Validity is row × column on the processing grid (rows outside the sweep, columns past the
    pings' range), so the median runs over a dense slice of valid rows."""
    W = p.shape[1]
    level = np.full(W, np.nan, np.float32)
    mad = np.full(W, np.nan, np.float32)
    rows = valid.any(axis=1)
    cols = valid.any(axis=0)
    if rows.any() and cols.any():
        sub = p[rows][:, cols]
        m = np.median(sub, axis=0)
        level[cols] = m
        mad[cols] = np.median(np.abs(sub - m[None, :]), axis=0)
    return level, mad


def contrast(batch: ScanBatch, config: SonarProcessingConfig) -> np.ndarray:
    """(B, H, W) float32 contrast in robust sigmas (0 on invalid pixels)."""
    p = np.asarray(batch.polar, np.float32)
    B, H, W = p.shape
    level = np.empty((B, W), np.float32)
    mad = np.empty((B, W), np.float32)
    for b in range(B):  # per scan: a median over its valid rows (vectorised over columns)
        level[b], mad[b] = _scan_level(p[b], batch.valid[b])
    col_m = np.asarray(batch.bin_spacing_m, np.float64)
    win = max(1, int(round(config.level_window_m / float(np.min(col_m)))))
    has = np.isfinite(level)
    # Pool along range (NaN-aware running mean), so the level follows the range trend.
    num = uniform_filter1d(np.where(has, level, 0.0), win, axis=1, mode="nearest")
    den = uniform_filter1d(has.astype(np.float64), win, axis=1, mode="nearest")
    lev = np.where(den > 0, num / np.maximum(den, 1e-12), 0.0).astype(np.float32)
    snum = uniform_filter1d(np.where(has, mad, 0.0), win, axis=1, mode="nearest")
    spread = np.maximum(np.where(den > 0, snum / np.maximum(den, 1e-12), 0.0) * _MAD_TO_SD,
                        config.min_spread).astype(np.float32)
    z = (p - lev[:, None, :]) / spread[:, None, :]
    z = np.where(batch.valid, z, 0.0)
    if config.ping_normalise:
        # Each ping's median contrast over its valid bins (rows are whole pings).
        n = np.maximum(batch.valid.sum(axis=2), 1)
        srt = np.sort(np.where(batch.valid, z, np.inf), axis=2)
        mid = np.take_along_axis(srt, ((n - 1) // 2)[:, :, None], axis=2)[:, :, 0]
        row = np.where(batch.valid.any(axis=2), mid, 0.0)
        z = np.where(batch.valid, z - np.maximum(row, 0.0)[:, :, None], 0.0)
    return z.astype(np.float32)


def cell_shape(bearing_step_rad: float, bin_m: float, config: SonarProcessingConfig, *,
               native_step_rad: float | None = None, native_bin_m: float | None = None) -> tuple[int, int]:
    """Background cell size in pixels (rows, columns) on a grid of this pixel size: the
    config's cell, at least ``background_cell_native`` (steps, bins) of the head's own
    resolution when it is given."""
    st, dr = float(bearing_step_rad), float(bin_m)
    deg_rad = math.radians(config.background_cell_deg)
    cell_m = config.background_cell_m
    steps, bins = config.background_cell_native
    if native_step_rad:
        deg_rad = max(deg_rad, steps * float(native_step_rad))
    if native_bin_m:
        cell_m = max(cell_m, bins * float(native_bin_m))
    return (max(1, int(round(deg_rad / st))), max(1, int(round(cell_m / dr))))


def background_cells(z: np.ndarray, valid: np.ndarray, cells: tuple[int, int]) -> np.ndarray:
    """(B, H/ch, W/cw) float32 maximum contrast per cell (NaN where the cell holds no data)."""
    B, H, W = z.shape
    ch, cw = cells
    Hp, Wp = -(-H // ch) * ch, -(-W // cw) * cw
    v = np.full((B, Hp, Wp), np.nan, np.float32)
    v[:, :H, :W] = np.where(valid, z, np.nan)
    v = v.reshape(B, Hp // ch, ch, Wp // cw, cw)
    return _quiet_nan(np.nanmax, v, axis=(2, 4)).astype(np.float32)


def background_for(cells: np.ndarray, indices, k: int, min_sweeps: int, *,
                   history: np.ndarray | None = None) -> np.ndarray:
    """Causal background cells for the sweeps ``indices`` of ``cells`` (sweeps in time order):
    of the k sweeps *before* each one (``history``, then the earlier rows of ``cells``), the
    ``min_sweeps``-th largest of each cell's maximum over its 3 × 3 neighbourhood of cells —
    a return that came back near the same place in at least ``min_sweeps`` past sweeps is
    background (the neighbourhood absorbs the head's and a drifting vehicle's jitter).

    Only past sweeps enter, so a sweep's background, and with it its contact, never changes
    when later sweeps arrive (live on a serial port, a capture read as it grows). Warm-up:
    with fewer than ``min_sweeps`` past sweeps the largest of those there are counts (the
    first sweep has none: 0).

    Args:
        cells: (n, h, w) :func:`background_cells` of consecutive sweeps.
        indices: rows of ``cells`` to give the background of.
        history: (m, h, w) *grown* cells (:func:`grow_cells`) of the sweeps just before
            ``cells[0]``, oldest first (the running state of :class:`RunningBackground`).

    Returns:
        (len(indices), h, w) float32, 0 where unknown (no past sweep, no data)."""
    out = np.zeros((len(indices),) + cells.shape[1:], np.float32)
    if k <= 0:
        return out
    grown = grow_cells(cells)
    past_all = grown if history is None or len(history) == 0 else np.concatenate([history, grown])
    off = past_all.shape[0] - grown.shape[0]
    for o, i in enumerate(indices):  # one partial sort per sweep over (k, cells): vectorised inside
        j = off + int(i)
        past = past_all[max(0, j - k):j]
        if past.shape[0] == 0:
            continue
        m = min(min_sweeps, past.shape[0])
        bg = np.sort(past, axis=0)[past.shape[0] - m]
        out[o] = np.where(np.isfinite(bg), bg, 0.0)
    return out


def grow_cells(cells: np.ndarray) -> np.ndarray:
    """Each cell's maximum over its 3 × 3 neighbourhood of cells (-inf where no data)."""
    return maximum_filter(np.nan_to_num(cells, nan=-np.inf), size=(1, 3, 3), mode="nearest")


class RunningBackground:
    """The causal background model as a running state: the cells of the last k sweeps.

    ``step(cells)`` takes the :func:`background_cells` of the next sweeps (time order) and
    returns their backgrounds from past sweeps only, then remembers them; so sweeps can be fed
    one by one as they come off the head, or a capture batch by batch, with the same result.
    :meth:`exclude_last` keeps a target's cells of the last sweep out of the model (a fish that
    circles in a small area must not become background).
    """

    def __init__(self, k: int, min_sweeps: int) -> None:
        self.k, self.min_sweeps = int(k), int(min_sweeps)
        self._history: np.ndarray | None = None  # raw cells, oldest first

    @property
    def n_past(self) -> int:
        """Past sweeps held (at most k)."""
        return 0 if self._history is None else int(self._history.shape[0])

    def step(self, cells: np.ndarray) -> np.ndarray:
        hist = None if self._history is None else grow_cells(self._history)
        bg = background_for(cells, range(cells.shape[0]), self.k, self.min_sweeps, history=hist)
        if self.k > 0:
            h = cells if self._history is None else np.concatenate([self._history, cells])
            self._history = np.array(h[-self.k:], np.float32)
        return bg

    def exclude_last(self, rows: slice, cols: slice) -> None:
        """Forget the last sweep's cells ``[rows, cols]`` (they hold a target, not background)."""
        if self._history is not None and len(self._history):
            self._history[-1, rows, cols] = np.nan


def foreground(z: np.ndarray, valid: np.ndarray, background: np.ndarray | None,
               cells: tuple[int, int], config: SonarProcessingConfig) -> np.ndarray:
    """(B, H, W) float32 in [0, 1]: the image the §4.3.2 chain runs on (relative mode).

    The contrast less the background of its cell, where that excess reaches
    ``support_sigma`` (0 elsewhere), over ``contrast_full_scale``. Speckle reaches the support
    level in isolated pixels that the opening removes; an echo forms a connected patch. A
    region then counts only when its opened peak reaches ``detect_sigma``
    (:func:`region_stands_out`)."""
    excess = z
    if background is not None:
        B, H, W = z.shape
        up = np.repeat(np.repeat(background, cells[0], axis=1), cells[1], axis=2)[:, :H, :W]
        excess = z - np.maximum(up, 0.0)
    keep = valid & (excess >= config.support_sigma)
    return np.where(keep, np.clip(excess / config.contrast_full_scale, 0.0, 1.0), 0.0).astype(np.float32)


def region_stands_out(peak: np.ndarray, config: SonarProcessingConfig) -> np.ndarray:
    """Regions (by their peak in the opened image) whose excess contrast reaches detect_sigma."""
    return np.asarray(peak) * config.contrast_full_scale >= config.detect_sigma
