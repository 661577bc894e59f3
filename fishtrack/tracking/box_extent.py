"""The fish's extent: a box that follows its size and shape as it turns and approaches.

The tracker's own box (:class:`fishtrack.SiftTracker`) places the fish well — its centre lies
in the true box on 0.98–1.00 of the frames of real tracks 2–4 — but its size is the size
filter's (the poses' SIFT scale ratios, the template's scale) and its aspect is the box drawn
at ``init``: a fish that turns from head-on to broadside, or approaches, leaves it behind
(real track 4: the reported width 0.3–0.6 × the truth's for a hundred frames while its height
was 1.2–1.8 ×; track 3: both sides 1.7 ×; docs/tracking.md, "The box's extent").

:class:`BoxExtent` measures the extent of the figure around the tracker's centre directly.
By default (``box_extent_cue="motion"``, ``box_extent_method="spread"``) from what moves unlike
the camera: the camera-compensated difference of a region around the centre to the last
frame (:func:`region_motion`; the camera's homography is known), pooled over the last
``box_extent_frames`` frames relative to each frame's centre (a moving fish's residual is
sparse: its texture spots and edges), in a window of ``box_extent_window`` × the extent; the
weighted quantiles q … 1 − q of its columns and rows, scaled back, are the measured width
and height. A measurement with too little weight (a still fish) or a side more than
``box_extent_max_ratio`` off is refused. The extent is filtered in log width and log height,
each frame moving by a gain and by at most ``box_extent_max_step`` (a ×2 approach in 2 s is
1.2 % a frame at 30 Hz; a measurement that jumps ×3 in one frame moves it by the bound only);
without a measurement it holds.

Also here, as settings (judged worse on the real clip, docs/tracking.md): a colour
figure/ground likelihood, p(fish | colour) = h_f / (h_f + h_b + prior) (a histogram of the
fish's pixels against one of its surroundings, as colour trackers do, e.g. Possegger et al.'s
distractor-aware tracker, CVPR 2015), started from the ellipse inscribed in the ``init`` box
against a ring around it and refreshed from each measured frame (``box_extent_cue="colour"``,
or ``"both"``: colour where the motion is), its extent from the thresholded map's connected
component under the centre (``"component"``) or its column and row profiles
(``"projection"``).

Host-side numpy/OpenCV on the region only (a few thousand pixels): a look-up, a blur, a
closing and a labelling; by default a warp, a blur and a min/max of the region, and weighted
quantiles: 2–5 CPU-ms a frame on the real clip (median).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig

__all__ = ["BoxExtent", "ExtentMeasurement", "colour_bins", "region_motion"]


class ExtentMeasurement(NamedTuple):
    """One frame's figure extent.

    Attributes:
        ok: whether a figure component was taken.
        box: (x, y, w, h) of the component (NaN where not ok).
        reason: why none was taken ("" when ok).
        fill: how much figure backs the box: the fraction of the component's box its
            pixels cover (``"component"``), the likelihood's mean over the box
            (``"projection"``), or the figure weight per pooled frame (``"spread"``, the
            default); NaN where nothing was measured.
    """

    ok: bool
    box: np.ndarray
    reason: str
    fill: float


def colour_bins(image: np.ndarray, bins: int) -> np.ndarray:
    """(H, W) int32 bin index of each pixel: ``bins`` levels per channel of a uint8 colour
    image (bins³ bins, channel order as given) or of a gray one (uint8 or float in [0, 1],
    ``bins`` × 8 levels)."""
    f = np.asarray(image)
    if f.ndim == 3 and f.shape[-1] == 1:
        f = f[..., 0]
    if f.ndim == 2:
        levels = bins * 8
        g = f.astype(np.float32) / 255.0 if f.dtype == np.uint8 else f.astype(np.float32)
        return np.clip((g * levels).astype(np.int32), 0, levels - 1)
    if f.ndim != 3 or f.shape[-1] != 3:
        raise ValueError(f"colour_bins: expected an H×W×3 colour or H×W gray image, got shape {f.shape}")
    u = f if f.dtype == np.uint8 else np.clip(np.rint(f.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    q = (u.astype(np.int32) * bins) >> 8
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]


def region_motion(prev_gray: np.ndarray, gray: np.ndarray, homography: np.ndarray, origin, shape,
                  config: TrackerConfig) -> np.ndarray:
    """(h, w) float32 in [0, 1]: how much each pixel of a region of ``gray`` (``origin``
    (x0, y0), ``shape`` (h, w)) moved unlike the camera since ``prev_gray``: the distance of
    the frame outside the camera-warped previous frame's min/max over a (2r+1)² neighbourhood
    (a homography a pixel off leaves no residual on the rock's edges; as
    :func:`fishtrack.tracking.motion_blob.motion_residual`), over twice the region's noise
    floor (its median + 4 robust sd, at least ``min_floor``), clipped to 1.

    Args:
        prev_gray, gray: (H, W) float gray frames in [0, 1].
        homography: (3, 3) previous → current pixel coordinates (pixel centres at integers).
        config: :class:`TrackerConfig` (``box_extent_motion_*``).
    """
    import cv2

    tolerance_px, sigma = config.box_extent_motion_tolerance_px, config.box_extent_motion_sigma
    min_floor = config.box_extent_motion_floor

    x0, y0 = (int(v) for v in origin)
    h, w = (int(v) for v in shape)
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(np.asarray(prev_gray, np.float32), shift @ np.asarray(homography, np.float64),
                                 (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    cur = np.ascontiguousarray(np.asarray(gray, np.float32)[y0:y0 + h, x0:x0 + w])
    if sigma > 0:
        warped = cv2.GaussianBlur(warped, (0, 0), sigma)
        cur = cv2.GaussianBlur(cur, (0, 0), sigma)
    if tolerance_px > 0:
        k = np.ones((2 * tolerance_px + 1, 2 * tolerance_px + 1), np.uint8)
        hi, lo = cv2.dilate(warped, k), cv2.erode(warped, k)
    else:
        hi = lo = warped
    off = float(np.median(cur - warped))
    g = cur - np.float32(off)
    r = np.maximum(np.maximum(g - hi, lo - g), 0.0)
    med = float(np.median(r))
    sd = 1.4826 * float(np.median(np.abs(r - med)))
    floor = max(med + 4.0 * sd, min_floor)
    return np.clip(r / (2.0 * floor), 0.0, 1.0).astype(np.float32)


def _n_bins(image: np.ndarray, bins: int) -> int:
    f = np.asarray(image)
    return bins ** 3 if f.ndim == 3 and f.shape[-1] == 3 else bins * 8


def _ellipse(shape, box, origin) -> np.ndarray:
    """(h, w) bool: pixels of a window (``origin`` (x0, y0), ``shape``) inside the ellipse
    inscribed in ``box`` (x, y, w, h), pixel (i, j) covering [j, j+1) × [i, i+1)."""
    h, w = shape
    x0, y0 = origin
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    yy, xx = np.ogrid[y0:y0 + h, x0:x0 + w]
    return ((xx + 0.5 - cx) / max(box[2] / 2, 0.5)) ** 2 + ((yy + 0.5 - cy) / max(box[3] / 2, 0.5)) ** 2 <= 1.0


def _inside(shape, box, origin, grow: float = 1.0) -> np.ndarray:
    h, w = shape
    x0, y0 = origin
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    hw, hh = grow * box[2] / 2, grow * box[3] / 2
    yy, xx = np.ogrid[y0:y0 + h, x0:x0 + w]
    return (np.abs(xx + 0.5 - cx) <= hw) & (np.abs(yy + 0.5 - cy) <= hh)


class BoxExtent:
    """The fish's box size and shape from a colour figure/ground segmentation around the
    tracker's centre (module docstring).

    Args:
        image: the ``init`` frame, H×W×3 uint8 (any fixed channel order) or gray.
        box: the fish's (x, y, w, h) there, pixels.
        config: :class:`fishtrack.core.config.TrackerConfig` (``box_extent_*``).
    """

    def __init__(self, image, box, config: TrackerConfig):
        self.config = c = config
        b = np.asarray(box, np.float64).reshape(4)
        self.size = b[2:].copy()
        self.n_bins = _n_bins(image, c.box_extent_bins)
        bins, origin = self._region(image, b[:2] + b[2:] / 2, b[2:], c.box_extent_ring)
        fish = _ellipse(bins.shape, b, origin)
        ring = ~_inside(bins.shape, b, origin)
        self.fish_hist = self._hist(bins[fish])
        self.ground_hist = self._hist(bins[ring])
        self.last = ExtentMeasurement(False, np.full(4, np.nan), "not measured", float("nan"))
        # (relative positions, weights) of the figure near the centre, last frames first.
        self._history: list[tuple[np.ndarray, np.ndarray]] = []
        self._tracker_size = b[2:].copy()

    # ------------------------------------------------------------------ parts
    def _hist(self, values: np.ndarray) -> np.ndarray:
        h = np.bincount(values.ravel(), minlength=self.n_bins).astype(np.float64)
        return h / max(h.sum(), 1.0)

    @staticmethod
    def _region_bounds(frame_shape, centre, size, factor: float):
        """(x0, y0, x1, y1) of the region of side ``factor`` × the larger side around
        ``centre`` (x, y of the box's centre in corner coordinates), clipped to the frame."""
        H, W = frame_shape[:2]
        side = factor * float(max(size))
        x0 = int(max(0, math.floor(centre[0] - side / 2)))
        y0 = int(max(0, math.floor(centre[1] - side / 2)))
        x1 = int(min(W, math.ceil(centre[0] + side / 2)))
        y1 = int(min(H, math.ceil(centre[1] + side / 2)))
        return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)

    def _region(self, image, centre, size, factor: float):
        """Bin indices of the region (:meth:`_region_bounds`); its origin."""
        f = np.asarray(image)
        x0, y0, x1, y1 = self._region_bounds(f.shape, centre, size, factor)
        return colour_bins(f[y0:y1, x0:x1], self.config.box_extent_bins), (x0, y0)

    def likelihood(self) -> np.ndarray:
        """p(fish | colour bin) = h_f / (h_f + h_b + prior): a colour neither histogram has
        seen is ground (the region around the fish is mostly ground)."""
        hf, hb = self.fish_hist, self.ground_hist
        return hf / (hf + hb + self.config.box_extent_prior / self.n_bins)

    # ------------------------------------------------------------------ per frame
    def measure(self, image, centre, tracker_size, motion=None) -> ExtentMeasurement:
        """The figure component around ``centre`` (x, y, corner coordinates) in ``image``
        (same kind as ``init``'s), searched in a region sized from the larger of the current
        extent and ``tracker_size``. ``motion``: None, or a callable (origin, shape) → the
        region's :func:`region_motion` map (the ``box_extent_cue`` "motion" / "both" need it)."""
        import cv2

        c = self.config
        ref = np.maximum(self.size, np.asarray(tracker_size, np.float64))
        cue = c.box_extent_cue
        if cue != "colour" and motion is None:
            return self._done(ExtentMeasurement(False, np.full(4, np.nan), "the camera's motion is unknown",
                                                float("nan")))
        if cue == "motion":
            # The default cue needs only the region's place: no colour binning per frame.
            x0, y0, x1, y1 = self._region_bounds(np.shape(image), centre, ref, c.box_extent_region)
            bins, origin = None, (x0, y0)
            p = motion(origin, (y1 - y0, x1 - x0))
        else:
            bins, origin = self._region(image, centre, ref, c.box_extent_region)
            p = self.likelihood().astype(np.float32)[bins]
        if cue == "both":
            m = motion(origin, bins.shape)
            # Colour where the figure moved (the motion map dilated over the closing's
            # reach: a smooth body's interior moves without a residual).
            kd = max(1, int(round(c.box_extent_close * float(max(self.size)))) | 1)
            spread = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kd, kd))) if kd > 1 else m
            p = p * spread
        side = float(max(self.size))
        k = max(1, int(round(c.box_extent_blur * side)) | 1)
        if k > 1:
            p = cv2.blur(p, (k, k))
        self._bins, self._origin = bins, origin
        if c.box_extent_method == "spread":
            return self._done(self._spread(p, origin, centre))
        if c.box_extent_method == "projection":
            return self._done(self._projection(p, origin, centre, np.asarray(image).shape[:2]))
        mask = (p > c.box_extent_threshold).astype(np.uint8)
        kc = max(1, int(round(c.box_extent_close * side)) | 1)
        if kc > 1:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kc, kc)))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        self._bins, self._origin, self._labels = bins, origin, labels
        nan = np.full(4, np.nan)
        if n <= 1:
            return self._done(ExtentMeasurement(False, nan, "no figure pixels in the region", float("nan")))
        ix = int(math.floor(centre[0])) - origin[0]
        iy = int(math.floor(centre[1])) - origin[1]
        h, w = labels.shape
        pick = int(labels[iy, ix]) if 0 <= iy < h and 0 <= ix < w else 0
        if pick == 0:
            # The centre on a hole (a stripe, the eye): the component overlapping the
            # current extent (centred at the tracker's centre) most.
            cur = _inside(labels.shape, np.r_[np.asarray(centre) - self.size / 2, self.size], origin)
            counts = np.bincount(labels[cur].ravel(), minlength=n)
            counts[0] = 0
            pick = int(np.argmax(counts))
            if counts[pick] == 0:
                return self._done(ExtentMeasurement(False, nan, "no figure component at the centre", float("nan")))
        self._pick = pick
        # The component within a window of ``box_extent_window`` × the extent around the
        # centre (a leak along a trunk or into another fish does not carry the box away:
        # growth is bounded by the window, and the filter's step), its extent the
        # ``box_extent_quantile`` .. 1 − that quantiles of its pixels' columns and rows.
        half = 0.5 * c.box_extent_window * self.size
        wx0 = int(max(0, math.floor(centre[0] - half[0]) - origin[0]))
        wy0 = int(max(0, math.floor(centre[1] - half[1]) - origin[1]))
        wx1 = int(min(w, math.ceil(centre[0] + half[0]) - origin[0]))
        wy1 = int(min(h, math.ceil(centre[1] + half[1]) - origin[1]))
        ys, xs = np.nonzero(labels[wy0:wy1, wx0:wx1] == pick)
        if len(xs) < 8:
            return self._done(ExtentMeasurement(False, nan, "too few figure pixels at the centre", float("nan")))
        q = c.box_extent_quantile
        gx0, gx1 = np.quantile(xs, (q, 1 - q)) if q > 0 else (xs.min(), xs.max())
        gy0, gy1 = np.quantile(ys, (q, 1 - q)) if q > 0 else (ys.min(), ys.max())
        scale = 1.0 / (1.0 - 2.0 * q)  # the quantiles of a uniform spread, back to its extent
        mx, my = (gx0 + gx1 + 1) / 2, (gy0 + gy1 + 1) / 2
        bw, bh = scale * (gx1 - gx0 + 1), scale * (gy1 - gy0 + 1)
        box = np.array([wx0 + origin[0] + mx - bw / 2, wy0 + origin[1] + my - bh / 2, bw, bh], np.float64)
        fill = len(xs) / float(max(bw * bh, 1.0))
        ratio = np.array([bw, bh], np.float64) / self.size
        if np.any(ratio > c.box_extent_max_ratio) or np.any(ratio < 1.0 / c.box_extent_max_ratio):
            return self._done(ExtentMeasurement(False, box, f"the figure's box {bw:.0f}×{bh:.0f} is implausible "
                                                f"against the extent {self.size[0]:.0f}×{self.size[1]:.0f}", fill))
        if fill < c.box_extent_min_fill:
            return self._done(ExtentMeasurement(False, box, f"the figure fills {fill:.2f} of its box", fill))
        if fill > c.box_extent_max_fill:
            return self._done(ExtentMeasurement(False, box, f"the figure fills {fill:.2f} of its box: it fills the "
                                                "window (ground taken for the fish)", fill))
        return self._done(ExtentMeasurement(True, box, "", fill))

    def _spread(self, p: np.ndarray, origin, centre) -> ExtentMeasurement:
        """The extent from the spread of the figure's weight around the centre: the weighted
        quantiles q … 1 − q (``box_extent_quantile``) of its columns and rows within a window
        of ``box_extent_window`` × the extent, scaled back by 1 / (1 − 2q), over this frame's
        and the last ``box_extent_frames`` − 1 frames' weights (relative to each frame's
        centre: a moving fish's sparse residual — its texture spots — densified). The window
        starts at the tracker's centre and moves to the weight's mean ``box_extent_iterations``
        times (mean shift: a centre near the fish's head must not cut its tail off); the
        reported box stays at the tracker's centre."""
        c = self.config
        nan = np.full(4, np.nan)
        ys, xs = np.nonzero(p > c.box_extent_min_weight)
        wts = p[ys, xs].astype(np.float64)
        rel = np.c_[xs + origin[0] + 0.5 - centre[0], ys + origin[1] + 0.5 - centre[1]]
        half = 0.5 * c.box_extent_window * self.size
        # Each frame's weight within its own window about its centre (the window of the
        # extent then): pooled, only what lies in this frame's window counts as well.
        h, w = p.shape
        wx0 = int(max(0, math.floor(centre[0] - half[0]) - origin[0]))
        wy0 = int(max(0, math.floor(centre[1] - half[1]) - origin[1]))
        wx1 = int(min(w, math.ceil(centre[0] + half[0]) - origin[0]))
        wy1 = int(min(h, math.ceil(centre[1] + half[1]) - origin[1]))
        own = (xs >= wx0) & (xs < wx1) & (ys >= wy0) & (ys < wy1)
        self._history.append((rel[own], wts[own]))
        del self._history[:-c.box_extent_frames]
        rel = np.concatenate([r for r, _ in self._history])
        wts = np.concatenate([v for _, v in self._history])
        shift = np.zeros(2)
        for _ in range(c.box_extent_iterations):
            keep = np.all(np.abs(rel - shift) <= half, axis=1)
            if wts[keep].sum() <= 0:
                break
            shift = np.average(rel[keep], axis=0, weights=wts[keep])
        keep = np.all(np.abs(rel - shift) <= half, axis=1)
        rel, wts = rel[keep], wts[keep]
        mass = float(wts.sum())
        need = c.box_extent_min_mass * float(self.size[0] * self.size[1]) * len(self._history)
        if mass < need:
            return ExtentMeasurement(False, nan, f"too little figure weight near the centre ({mass:.1f} < "
                                     f"{need:.1f})", float("nan"))
        q = c.box_extent_quantile
        lo, hi = np.empty(2), np.empty(2)
        for k in range(2):
            order = np.argsort(rel[:, k], kind="stable")
            cw = np.cumsum(wts[order]) / mass
            v = rel[order, k]
            lo[k] = v[min(int(np.searchsorted(cw, q)), len(v) - 1)]
            hi[k] = v[min(int(np.searchsorted(cw, 1 - q)), len(v) - 1)]
        scale = c.box_extent_gain / (1.0 - 2.0 * q)
        mid = (lo + hi) / 2
        size = np.maximum(scale * (hi - lo + 1.0), 1.0)
        box = np.r_[np.asarray(centre, np.float64) + mid - size / 2, size]
        ratio = size / self.size
        if np.any(ratio > c.box_extent_max_ratio) or np.any(ratio < 1.0 / c.box_extent_max_ratio):
            return ExtentMeasurement(False, box, f"the figure's box {size[0]:.0f}×{size[1]:.0f} is implausible "
                                     f"against the extent {self.size[0]:.0f}×{self.size[1]:.0f}", mass)
        edge = c.box_extent_edge_fraction
        if edge > 0 and np.any(np.maximum(-(lo - shift), hi - shift) >= (1.0 - edge) * half):
            # The weight's quantiles reach the window's edge: what moves runs on past the
            # fish (a trunk's parallax, another fish) — a fish this much larger than the
            # extent cannot have grown in the frames the bounded step needs.
            return ExtentMeasurement(False, box, "the figure's weight runs to the window's edge", mass)
        return ExtentMeasurement(True, box, "", mass / len(self._history))

    def _projection(self, p: np.ndarray, origin, centre, frame_shape) -> ExtentMeasurement:
        """The extent from the likelihood's column and row profiles in a window around the
        centre: each profile (the mean over the window's other axis) less its own low
        quantile (the ground's level), its extent the run around the centre above
        ``box_extent_profile_fraction`` of its peak. A thin leak (a trunk's edge, a fin)
        adds little to a mean across the window, unlike to a component's bounding box."""
        c = self.config
        h, w = p.shape
        half = 0.5 * c.box_extent_window * self.size
        wx0 = int(max(0, math.floor(centre[0] - half[0]) - origin[0]))
        wy0 = int(max(0, math.floor(centre[1] - half[1]) - origin[1]))
        wx1 = int(min(w, math.ceil(centre[0] + half[0]) - origin[0]))
        wy1 = int(min(h, math.ceil(centre[1] + half[1]) - origin[1]))
        nan = np.full(4, np.nan)
        if wx1 - wx0 < 3 or wy1 - wy0 < 3:
            return ExtentMeasurement(False, nan, "the window around the centre is off the frame", float("nan"))
        win = p[wy0:wy1, wx0:wx1]
        ix = min(max(int(math.floor(centre[0])) - origin[0] - wx0, 0), wx1 - wx0 - 1)
        iy = min(max(int(math.floor(centre[1])) - origin[1] - wy0, 0), wy1 - wy0 - 1)
        # The other axis restricted to the current extent (the fish's band), not the window.
        ey0 = max(0, iy - int(round(self.size[1] / 2)))
        ey1 = min(win.shape[0], iy + int(round(self.size[1] / 2)) + 1)
        ex0 = max(0, ix - int(round(self.size[0] / 2)))
        ex1 = min(win.shape[1], ix + int(round(self.size[0] / 2)) + 1)
        spans = []
        for prof, at in ((win[ey0:ey1].mean(axis=0), ix), (win[:, ex0:ex1].mean(axis=1), iy)):
            ground = float(np.quantile(prof, c.box_extent_ground_quantile))
            prof = prof - ground
            core = prof[max(0, at - 1):at + 2]
            peak = float(core.max()) if core.size else 0.0
            if not peak > c.box_extent_min_contrast:
                return ExtentMeasurement(False, nan, f"no figure at the centre (contrast {peak:.2f} <= "
                                         f"{c.box_extent_min_contrast})", float("nan"))
            above = prof >= c.box_extent_profile_fraction * peak
            # The run of ``above`` through ``at`` (``at`` itself counted in): from the
            # last gap before it to the first gap after it.
            gaps_before = np.flatnonzero(~above[:at])
            gaps_after = np.flatnonzero(~above[at + 1:])
            lo = int(gaps_before[-1]) + 1 if gaps_before.size else 0
            hi = at + int(gaps_after[0]) if gaps_after.size else len(prof) - 1
            spans.append((lo, hi + 1))
        (x0, x1), (y0, y1) = spans
        box = np.array([wx0 + origin[0] + x0, wy0 + origin[1] + y0, x1 - x0, y1 - y0], np.float64)
        fill = float(win[y0:y1, x0:x1].mean())
        ratio = box[2:] / self.size
        if np.any(ratio > c.box_extent_max_ratio) or np.any(ratio < 1.0 / c.box_extent_max_ratio):
            return ExtentMeasurement(False, box, f"the figure's box {box[2]:.0f}×{box[3]:.0f} is implausible "
                                     f"against the extent {self.size[0]:.0f}×{self.size[1]:.0f}", fill)
        return ExtentMeasurement(True, box, "", fill)

    def _done(self, m: ExtentMeasurement) -> ExtentMeasurement:
        self.last = m
        return m

    def update(self, m: ExtentMeasurement, tracker_size=None) -> None:
        """Move the extent towards a measurement (log width and height, by the gain, by at
        most ``box_extent_max_step`` a frame) and refresh the two histograms. Without a
        measurement and with ``box_extent_follow_tracker``, the extent changes by the
        tracker's own box's relative size change since the last update (``tracker_size``:
        the pose's scale where nothing moves sideways — a fish swimming straight at the
        camera), bounded the same way."""
        c = self.config
        if m.ok:
            step = c.box_extent_rate * (np.log(m.box[2:]) - np.log(self.size))
            step = np.clip(step, -c.box_extent_max_step, c.box_extent_max_step)
            self.size = self.size * np.exp(step)
        elif c.box_extent_follow_tracker and tracker_size is not None and self._tracker_size is not None:
            step = float(np.log(float(tracker_size[0]) / float(self._tracker_size[0])))
            step = float(np.clip(step, -c.box_extent_max_step, c.box_extent_max_step))
            self.size = self.size * math.exp(step)
        if tracker_size is not None:
            self._tracker_size = np.asarray(tracker_size, np.float64).copy()
        if c.box_extent_hist_rate > 0 and c.box_extent_cue != "motion" and getattr(self, "_bins", None) is not None:
            bins, origin = self._bins, self._origin
            if m.ok:
                fish = _ellipse(bins.shape, m.box, origin)
                if c.box_extent_method == "component" and getattr(self, "_labels", None) is not None:
                    fish &= self._labels == self._pick
                ground = ~_inside(bins.shape, m.box, origin, c.box_extent_ground_margin)
                r = c.box_extent_hist_rate
                if ground.sum() >= 16:
                    self.ground_hist = (1 - r) * self.ground_hist + r * self._hist(bins[ground])
                if fish.sum() >= 16:
                    self.fish_hist = (1 - r) * self.fish_hist + r * self._hist(bins[fish])
        self._bins = None

    def set_size(self, size) -> None:
        """Take a size measured elsewhere (the moving blob's box, ``motion_blob``) as the
        extent's size and as the tracker size the next ``update`` follows from."""
        self.size = np.asarray(size, np.float64).copy()
        self._tracker_size = self.size.copy()

    def reset_history(self) -> None:
        """Forget the last frames' figure weights (after a loss: another centre)."""
        self._history = []

    def box_at(self, centre) -> np.ndarray:
        """The extent's box (x, y, w, h) centred at ``centre`` (corner coordinates)."""
        return np.r_[np.asarray(centre, np.float64) - self.size / 2, self.size]
