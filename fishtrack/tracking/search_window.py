"""Keypoints where the fish is: full-density detection in a search window, a per-region
budget over the whole frame.

One global top-K over a whole frame leaves a small fish among thousands of background
keypoints with almost none. Here detection runs on

* a **search window** around the predicted box: a square crop at the frame's own
  resolution, its side from the box and the prediction's uncertainty, rounded up to one
  of a few fixed sides (``TrackerConfig.window_sides``: fixed shapes, one compilation
  each) with a capacity proportional to its area (full density); a window larger than
  the largest side is downsampled to it;
* the **whole frame** (re-acquisition): square tiles of ``tile_side`` detected in one
  batched call, each with its own budget ``tile_capacity``, so the total capacity grows
  with the image size (6 tiles at 640×360, 40 at 1920×1080) and no region starves.

The detector is any callable ``(images (B, S, S) float32 [0, 1], capacity) -> keypoints``
with the fields of ``fishtrack.keypoints.SiftKeypoints`` (numpy, JAX or torch).
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig
from fishtrack.tracking.appearance import crop
from fishtrack.tracking.fish_model import to_numpy

__all__ = ["FrameKeypoints", "SearchWindow", "StretchedFrame", "WindowDetector", "concat_keypoints", "lost_search_due",
           "tile_budget", "tile_budget_indices"]


class FrameKeypoints(NamedTuple):
    """One frame's keypoints in frame pixels (numpy), the fields the recogniser uses."""

    xy: np.ndarray  # (K, 2) float32
    scale: np.ndarray  # (K,) float32 σ, pixels
    angle: np.ndarray  # (K,) float32 radians
    descriptors: np.ndarray  # (K, D) float32
    valid: np.ndarray  # (K,) bool
    response: np.ndarray  # (K,) float32


class SearchWindow(NamedTuple):
    """A square crop of the frame: frame pixel x = x0 + (u + 0.5) / zoom − 0.5."""

    x0: int
    y0: int
    side: int  # the crop's side in crop pixels
    zoom: float  # crop pixels per frame pixel (≤ 1)

    @property
    def box(self) -> tuple[float, float, float, float]:
        """The frame area it covers, (x, y, w, h)."""
        s = self.side / self.zoom
        return (float(self.x0), float(self.y0), s, s)


class StretchedFrame:
    """A gray frame and its per-frame percentile stretch to [0, 1] (eq. 2.3), applied only
    where the detector reads: a search window stretches its crop alone (before any
    downsampling), the whole-frame search the frame once. The values are those of
    stretching the whole frame first (the stretch is per pixel); a frame with no keypoint
    step pays nothing (two thirds of the frames at ``keypoint_interval`` 3; at 1920×1080 the
    whole-frame stretch was 8 % of a step).

    Args:
        gray: (H, W) float32 gray in [0, 1].
        percentiles: (low, high) percentiles taken over every 4th pixel (the same stretch,
            a 16th of the sorting), or None: no stretch.
    """

    def __init__(self, gray: np.ndarray, percentiles: tuple[float, float] | None):
        self.gray = gray
        self.shape = gray.shape
        self._percentiles = percentiles
        self._bounds: tuple[Any, Any] | None = None
        self._full: np.ndarray | None = None

    def apply(self, part: np.ndarray) -> np.ndarray:
        """``part`` (pixels of this frame) stretched with this frame's percentiles."""
        if self._percentiles is None:
            return part
        if self._bounds is None:
            lo, hi = np.percentile(self.gray[::4, ::4], self._percentiles)
            self._bounds = (lo, hi - lo if hi - lo > 1e-6 else 1.0)
        lo, span = self._bounds
        return np.clip((part - lo) / span, 0.0, 1.0).astype(np.float32)

    def full(self) -> np.ndarray:
        """The whole frame stretched (made once)."""
        if self._full is None:
            self._full = self.apply(self.gray)
        return self._full

    def crop(self, x0: int, y0: int, w: int, h: int) -> np.ndarray:
        """``crop(full(), x0, y0, w, h)``, stretching only the part inside the frame."""
        if self._full is not None:
            return crop(self._full, x0, y0, w, h)
        hh, ww = self.shape
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(ww, x0 + w), min(hh, y0 + h)
        if cx1 <= cx0 or cy1 <= cy0:
            return np.zeros((h, w), np.float32)
        return crop(self.apply(self.gray[cy0:cy1, cx0:cx1]), x0 - cx0, y0 - cy0, w, h)


def concat_keypoints(parts: list[FrameKeypoints]) -> FrameKeypoints:
    return FrameKeypoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in FrameKeypoints._fields))


def _unpack(kps: Any, i: int, win: SearchWindow) -> FrameKeypoints:
    """Keypoints of batch item ``i`` mapped from crop to frame pixels."""
    xy = to_numpy(kps.xy)[i].astype(np.float64)
    resp = getattr(kps, "response", None)
    valid = to_numpy(kps.valid)[i].astype(bool)
    return FrameKeypoints(
        xy=(np.array([win.x0, win.y0]) + (xy + 0.5) / win.zoom - 0.5).astype(np.float32),
        scale=(to_numpy(kps.scale)[i] / win.zoom).astype(np.float32),
        angle=to_numpy(kps.angle)[i].astype(np.float32),
        descriptors=to_numpy(kps.descriptors)[i].astype(np.float32),
        valid=valid,
        response=(np.zeros(len(valid), np.float32) if resp is None else to_numpy(resp)[i].astype(np.float32)),
    )


class WindowDetector:
    """Detect keypoints in a search window or over the whole frame in tiles.

    Args:
        detect: ``(images (B, S, S) float32, capacity) -> keypoints``.
        config: :class:`TrackerConfig`.
        detect_all: ``(image (H, W) float32, keep) -> FrameKeypoints``: the keypoints of
            one image (no budget; image pixels), where ``keep(xy, response, valid)``, if
            the detector calls it, returns the sorted indices of the detected keypoints
            worth describing (the rest may be left out): with
            ``config.whole_frame_single_call`` the whole frame is detected in one such call
            and each tile's budget applied to it (:meth:`whole_frame`). None: the tiles'
            batched call.
    """

    def __init__(self, detect: Callable[[np.ndarray, int], Any], config: TrackerConfig | None = None,
                 detect_all: Callable[[np.ndarray], FrameKeypoints] | None = None):
        self._detect = detect
        self._detect_all = detect_all
        self.config = config or TrackerConfig()

    def capacity(self, side: int) -> int:
        """Keypoint capacity of a crop of ``side`` (full density: proportional to area)."""
        return max(64, int(math.ceil(side * side / 1000.0 * self.config.window_keypoints_per_kpx / 32.0)) * 32)

    def required_side(self, box_side: float, reach: float = 0.0) -> float:
        """The square to search around the prediction for a fish of ``box_side``: its box
        grown by ``window_factor`` (margin capped at ``window_max_margin`` for a box side of
        at least ``window_max_margin_from_side``) plus ``reach``."""
        cfg = self.config
        if box_side < cfg.window_max_margin_from_side:
            return cfg.window_factor * box_side + reach
        return min(cfg.window_factor * box_side, box_side + cfg.window_max_margin) + reach

    def plan(self, centre, required_side: float) -> SearchWindow:
        """The crop that covers a square of ``required_side`` around ``centre``."""
        sides = self.config.window_sides
        side = next((s for s in sides if s >= required_side), sides[-1])
        zoom = min(1.0, side / max(required_side, 1.0))
        span = side / zoom
        x0 = int(round(centre[0] + 0.5 - span / 2))
        y0 = int(round(centre[1] + 0.5 - span / 2))
        return SearchWindow(x0, y0, side, zoom)

    def _crop(self, gray: "np.ndarray | StretchedFrame", win: SearchWindow) -> np.ndarray:
        import cv2

        span = int(round(win.side / win.zoom))
        if isinstance(gray, StretchedFrame):
            part = gray.crop(win.x0, win.y0, span, span)
        else:
            part = crop(gray, win.x0, win.y0, span, span)
        if span != win.side:
            part = cv2.resize(part, (win.side, win.side), interpolation=cv2.INTER_AREA)
        return part.astype(np.float32)

    def window(self, gray: "np.ndarray | StretchedFrame", win: SearchWindow) -> FrameKeypoints:
        """Full-density keypoints in one search window, in frame pixels; those detected
        on the replicated border outside the frame are dropped."""
        kps = self._detect(self._crop(gray, win)[None], self.capacity(win.side))
        out = _unpack(kps, 0, win)
        return out._replace(valid=out.valid & _inside(out.xy, gray.shape))

    def _tiles(self, shape) -> tuple[list[SearchWindow], list[tuple[float, float, float, float]]]:
        """The whole frame's tiles and the core (x lo, x hi, y lo, y hi) each keeps."""
        t = self.config.tile_side
        h, w = shape
        # Tiles overlap by a margin so keypoints near a tile's edge keep their full
        # descriptor support in the neighbour tile.
        margin = t // 8
        step = t - 2 * margin
        xs = list(range(-margin, max(w - t + margin, 0) + 1, step)) or [-margin]
        ys = list(range(-margin, max(h - t + margin, 0) + 1, step)) or [-margin]
        if xs[-1] + t - margin < w:
            xs.append(w - t + margin)
        if ys[-1] + t - margin < h:
            ys.append(h - t + margin)
        # Each tile keeps only the keypoints in its core: [its start, the next tile's
        # start) shifted by the margin, so the cores partition the frame (no duplicates
        # across the overlap: a duplicate would fail the ratio test of its own match).
        def cores(starts):
            lo = [-np.inf] + [s + margin - 0.5 for s in starts[1:]]
            return list(zip(lo, lo[1:] + [np.inf]))

        wins, bounds = [], []
        for y, (ylo, yhi) in zip(ys, cores(ys)):
            for x, (xlo, xhi) in zip(xs, cores(xs)):
                wins.append(SearchWindow(x, y, t, 1.0))
                bounds.append((xlo, xhi, ylo, yhi))
        return wins, bounds

    def whole_frame(self, gray: "np.ndarray | StretchedFrame") -> FrameKeypoints:
        """Keypoints over the whole frame, ``tile_capacity`` per tile, one batched call
        (or, with ``whole_frame_single_call`` and a ``detect_all``, one call on the frame
        and the tiles' budgets applied to it: :meth:`whole_frame_single`)."""
        if isinstance(gray, StretchedFrame):
            gray = gray.full()  # the tiles cover the frame (and overlap): stretched once
        if self._detect_all is not None and self.config.whole_frame_single_call:
            return self.whole_frame_single(gray)
        wins, bounds = self._tiles(gray.shape)
        kps = self._detect(np.stack([self._crop(gray, wnd) for wnd in wins]), self.config.tile_capacity)
        parts = []
        for i, (wnd, (xlo, xhi, ylo, yhi)) in enumerate(zip(wins, bounds)):
            p = _unpack(kps, i, wnd)
            core = (p.xy[:, 0] >= xlo) & (p.xy[:, 0] < xhi) & (p.xy[:, 1] >= ylo) & (p.xy[:, 1] < yhi)
            parts.append(p._replace(valid=p.valid & core & _inside(p.xy, gray.shape)))
        return concat_keypoints(parts)

    def whole_frame_single(self, gray: np.ndarray) -> FrameKeypoints:
        """:meth:`whole_frame`'s keypoints from one ``detect_all`` call on the frame.

        The frame is padded by the tiles' margin with its edge replicated (what the tiles
        at the frame's edges see), detected once, and each tile's budget applied as its own
        call would: the tile's ``tile_capacity`` strongest keypoints (by response, ties in
        the detector's order; OpenCV's own budget breaks them in its sort's order) among those
    inside the tile, of which those in its core (and
        in the frame) are kept. The layout is the tiles' (``tile_capacity`` slots per tile,
        in tile order, ``valid`` False padding with σ = 1), so the recognition step meets
        the same shape."""
        import cv2

        if self._detect_all is None:
            raise ValueError("WindowDetector.whole_frame_single needs detect_all")
        wins, bounds = self._tiles(gray.shape)
        h, w = gray.shape
        x_lo, y_lo = min(wn.x0 for wn in wins), min(wn.y0 for wn in wins)
        x_hi = max(wn.x0 + wn.side for wn in wins)
        y_hi = max(wn.y0 + wn.side for wn in wins)
        padded = cv2.copyMakeBorder(np.ascontiguousarray(gray, np.float32), max(0, -y_lo), max(0, y_hi - h),
                                    max(0, -x_lo), max(0, x_hi - w), cv2.BORDER_REPLICATE)
        shift = np.array([min(0, x_lo), min(0, y_lo)], np.float32)
        cap = self.config.tile_capacity

        def keep(xy, response, valid):  # the detector describes only what some tile keeps
            per_tile = tile_budget_indices(np.asarray(xy, np.float32) + shift, valid, response, wins, bounds, cap,
                                           gray.shape)
            return np.unique(np.concatenate(per_tile)) if per_tile else np.zeros(0, np.int64)

        allk = self._detect_all(padded, keep)
        xy = (np.asarray(allk.xy, np.float32) + shift).astype(np.float32)
        return tile_budget(allk._replace(xy=xy), wins, bounds, cap, gray.shape)

    # ------------------------------------------------------------------ fixed shapes
    def whole_frame_capacity(self, shape) -> int:
        """Keypoints :meth:`whole_frame` returns for a frame of ``shape`` (H, W)."""
        return len(self._tiles(shape)[0]) * self.config.tile_capacity

    def keypoint_buckets(self, shape) -> tuple[int, ...]:
        """The few keypoint counts the recognition step is compiled for, frames of ``shape``.

        A window's capacity follows its side (six sides: six counts) and the whole frame's
        its tile count; each is padded (``valid`` False) up to the capacity of the first of
        ``TrackerConfig.keypoint_bucket_sides`` that holds it, else kept as it is. Padding
        changes no result (the matcher never takes an invalid keypoint), only how many
        shapes a compiled backend meets."""
        buckets = sorted({self.capacity(s) for s in self.config.keypoint_bucket_sides})
        counts = {self.capacity(s) for s in self.config.window_sides} | {self.whole_frame_capacity(shape)}
        return tuple(sorted({next((b for b in buckets if b >= k), k) for k in counts}))

    def warm_up(self, shape) -> int:
        """Run the detector once on blank crops of every window side and on the whole
        frame's tile batch (a compiled detector compiles each shape here, not on a later
        frame). Returns the number of shapes run."""
        wins, _ = self._tiles(shape)
        for side in self.config.window_sides:
            self._detect(np.zeros((1, side, side), np.float32), self.capacity(side))
        t = self.config.tile_side
        self._detect(np.zeros((len(wins), t, t), np.float32), self.config.tile_capacity)
        return len(self.config.window_sides) + 1


def lost_search_due(config: TrackerConfig, lost_frames: int) -> bool:
    """Whether the whole frame is searched on the ``lost_frames``-th frame of a loss
    (1, 2, …): every ``reacquire_every``-th frame, every ``reacquire_slow_every``-th once
    more than ``reacquire_slow_after`` frames are lost, and every
    ``reacquire_slower_every``-th once more than ``reacquire_slower_after`` (each 0: never
    slower) — the frames whose count the period divides."""
    period = config.reacquire_every
    if 0 < config.reacquire_slow_after < lost_frames:
        period = config.reacquire_slow_every
    if 0 < config.reacquire_slower_after < lost_frames:
        period = config.reacquire_slower_every
    return lost_frames % period == 0


def tile_budget_indices(xy: np.ndarray, valid: np.ndarray, response: np.ndarray, wins: list[SearchWindow], bounds,
                        capacity: int, shape) -> list[np.ndarray]:
    """:func:`tile_budget`'s choice: per tile, the sorted indices of the keypoints it keeps."""
    xy = np.asarray(xy, np.float32)
    valid = np.asarray(valid, bool)
    resp = np.asarray(response, np.float32)
    frame_in = _inside(xy, shape)
    out = []
    for wnd, (xlo, xhi, ylo, yhi) in zip(wins, bounds):
        s = wnd.side / wnd.zoom
        # OpenCV's pt inside the tile's image, as the tile's own call sees it: frame
        # x = x0 + u (zoom 1), u in [-0.5, side - 0.5).
        in_tile = (valid & (xy[:, 0] >= wnd.x0 - 0.5) & (xy[:, 0] < wnd.x0 + s - 0.5)
                   & (xy[:, 1] >= wnd.y0 - 0.5) & (xy[:, 1] < wnd.y0 + s - 0.5))
        idx = np.flatnonzero(in_tile)
        if idx.size > capacity:
            order = np.argsort(-resp[idx], kind="stable")[:capacity]
            idx = np.sort(idx[order])
        core = ((xy[idx, 0] >= xlo) & (xy[idx, 0] < xhi) & (xy[idx, 1] >= ylo) & (xy[idx, 1] < yhi)
                & frame_in[idx])
        out.append(idx[core])
    return out


def tile_budget(kps: FrameKeypoints, wins: list[SearchWindow], bounds, capacity: int, shape) -> FrameKeypoints:
    """Per-tile budgets applied to one detection of the whole frame (frame pixels).

    For each tile (``wins[i]``, core ``bounds[i]`` = (x lo, x hi, y lo, y hi)): the
    ``capacity`` keypoints of largest response among those inside the tile's square (ties:
    the earlier in ``kps`` first), then only those in its core and inside the frame
    ``shape`` valid. Returns ``len(wins) × capacity`` slots, tile by tile, the kept
    keypoints first in ``kps``' order, then padding (``valid`` False, zeros, σ = 1).
    Applied again to the keypoints it kept, it keeps the same (fewer rivals in each tile)."""
    per_tile = tile_budget_indices(kps.xy, kps.valid, kps.response, wins, bounds, capacity, shape)
    d = np.asarray(kps.descriptors).shape[1]
    parts = []
    for idx in per_tile:
        n = idx.size
        part = FrameKeypoints(
            xy=np.zeros((capacity, 2), np.float32), scale=np.ones(capacity, np.float32),
            angle=np.zeros(capacity, np.float32), descriptors=np.zeros((capacity, d), np.float32),
            valid=np.arange(capacity) < n, response=np.zeros(capacity, np.float32))
        part.xy[:n] = np.asarray(kps.xy, np.float32)[idx]
        part.scale[:n] = np.asarray(kps.scale, np.float32)[idx]
        part.angle[:n] = np.asarray(kps.angle, np.float32)[idx]
        part.descriptors[:n] = np.asarray(kps.descriptors, np.float32)[idx]
        part.response[:n] = np.asarray(kps.response, np.float32)[idx]
        parts.append(part)
    return concat_keypoints(parts)


def _inside(xy: np.ndarray, shape) -> np.ndarray:
    h, w = shape
    return (xy[:, 0] >= -0.5) & (xy[:, 0] < w - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] < h - 0.5)
