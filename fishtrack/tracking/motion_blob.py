"""The fish as the blob that moves unlike the background (figure and ground, taken literally).

The camera's motion is known (the background homography, ``camera_motion``), so a running
background can be kept *in the current frame's coordinates*: each frame the last background
is warped by the homography and the new frame blended in: at once where the frame did not
change since the last one (rock, light), not at all where it changed (``blob_background_rate``,
0: a passing fish leaves no wake), and not on the fish's mask until a pixel has been the
fish's for ``blob_fish_frames`` frames (so the rock behind it stays rock; a fish that stays
is absorbed). What differs from it is what moves on its
own. The residual is the frame's distance *outside* the background's min/max over a small
neighbourhood (``blob_tolerance_px``: a homography off by a pixel leaves no residual on the
rock's edges), thresholded at a multiple of its own robust sd over the frame (the noise
floor), closed (a smooth body's edge and texture pieces joined), and labelled in a window
around the prediction. :func:`choose_blob` then takes the component the prediction (its
distance), the size prior (the running area) and the appearance (a correlation per blob)
support best — or none: a blob too large for one fish is a merge (two similar fish, or fish
and wake), and a still fish gives no blob; the tracker's other measurements take over then.

Host-side numpy/OpenCV: a warp, a blur and two 3×3 min/max filters of the frame, the
labelling on the window only. Blobs come as fixed-capacity arrays with a ``valid`` mask.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig

__all__ = ["BlobChoice", "MotionBackground", "MotionBlobs", "box_iou", "choose_blob", "clip_blobs", "ellipse_mask",
           "moving_blobs", "motion_residual", "noise_floor"]

#: A normal sample's median absolute deviation times this is its standard deviation.
MAD_TO_SD = 1.4826
#: The noise floor is measured on every this-th pixel in each direction (a 16th of the
#: frame: the median of a 640×360 frame's residual to well under 1 %).
_FLOOR_STRIDE = 4


class MotionBlobs(NamedTuple):
    """Connected regions that move unlike the background, in frame pixels.

    Attributes:
        boxes: (N, 4) float64 tight boxes (x, y, w, h) of each blob's pixels (pixel (i, j)
            covers [j, j+1) × [i, i+1), the evaluation's convention).
        centroids: (N, 2) float64 centroid (x, y) of each blob's pixels.
        areas: (N,) int64 pixel counts.
        valid: (N,) bool; N = ``TrackerConfig.blob_capacity`` (largest blobs first).
        labels: (h, w) int32 label image of the window (0: no blob; blob i is label
            ``label_ids[i]``).
        label_ids: (N,) int32 labels in ``labels`` of each slot (0 where not valid).
        origin: (x0, y0) of the window in the frame.
        floor: the threshold used (gray levels).
    """

    boxes: np.ndarray
    centroids: np.ndarray
    areas: np.ndarray
    valid: np.ndarray
    labels: np.ndarray
    label_ids: np.ndarray
    origin: tuple[int, int]
    floor: float

    def mask(self, i: int) -> np.ndarray:
        """(h, w) bool mask of blob ``i`` in the window."""
        return self.labels == self.label_ids[i]

    def contains(self, i: int, xy: np.ndarray) -> np.ndarray:
        """(K,) bool: which of the (K, 2) frame points (pixel centres at integers) lie on blob ``i``."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if not self.valid[i]:
            return np.zeros(len(xy), bool)
        c = np.rint(xy[:, 0]).astype(np.int64) - self.origin[0]
        r = np.rint(xy[:, 1]).astype(np.int64) - self.origin[1]
        h, w = self.labels.shape
        inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out = np.zeros(len(xy), bool)
        out[inside] = self.labels[r[inside], c[inside]] == self.label_ids[i]
        return out


def motion_residual(gray: np.ndarray, background: np.ndarray, tolerance_px: int) -> np.ndarray:
    """(H, W) float32 ≥ 0: how far each pixel of ``gray`` lies outside the range of
    ``background`` over its (2r+1)² neighbourhood (r = ``tolerance_px``), after removing
    the median offset (a global brightness change). Both blurred already."""
    import cv2

    d = gray - background
    off = float(np.median(d[::_FLOOR_STRIDE, ::_FLOOR_STRIDE]))
    g = gray - np.float32(off)
    if tolerance_px > 0:
        k = np.ones((2 * tolerance_px + 1, 2 * tolerance_px + 1), np.uint8)
        hi, lo = cv2.dilate(background, k), cv2.erode(background, k)
    else:
        hi = lo = background
    return np.maximum(np.maximum(g - hi, lo - g), 0.0).astype(np.float32)


def noise_floor(residual: np.ndarray, config: TrackerConfig) -> float:
    """The blob threshold: ``blob_noise_sigmas`` × the residual's robust sd over the frame
    (most of it is background), at least ``blob_min_residual``."""
    r = residual[::_FLOOR_STRIDE, ::_FLOOR_STRIDE]
    med = float(np.median(r))
    sd = MAD_TO_SD * float(np.median(np.abs(r - med)))
    return max(med + config.blob_noise_sigmas * sd, config.blob_min_residual)


def moving_blobs(residual: np.ndarray, floor: float, window, close_px: int, capacity: int, *,
                 fill_holes: bool = False) -> MotionBlobs:
    """Threshold, close and label the residual in ``window`` (x0, y0, w, h; clipped to the frame).

    Args:
        residual: (H, W) float32 from :func:`motion_residual`.
        floor: threshold (gray levels).
        window: (x0, y0, w, h) pixels.
        close_px: closing kernel side (odd ≥ 1; 1: none).
        capacity: blobs kept (largest first).
        fill_holes: fill what each blob's outline encloses (``TrackerConfig.blob_fill_holes``).
    """
    import cv2

    hh, ww = residual.shape
    x0, y0 = max(0, int(math.floor(window[0]))), max(0, int(math.floor(window[1])))
    x1 = min(ww, int(math.ceil(window[0] + window[2])))
    y1 = min(hh, int(math.ceil(window[1] + window[3])))
    boxes = np.zeros((capacity, 4))
    cents = np.zeros((capacity, 2))
    areas = np.zeros(capacity, np.int64)
    valid = np.zeros(capacity, bool)
    ids = np.zeros(capacity, np.int32)
    if x1 <= x0 or y1 <= y0:
        return MotionBlobs(boxes, cents, areas, valid, np.zeros((0, 0), np.int32), ids, (x0, y0), float(floor))
    m = (residual[y0:y1, x0:x1] > floor).astype(np.uint8)
    # An opening drops single-pixel noise; the closing joins a body's pieces.
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    if close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)))
    if fill_holes:
        # A fish is solid: what its outline encloses (a smooth or slow body's interior,
        # unchanged frame to frame) is the fish too. Background = reachable from the border.
        pad = np.pad(m, 1)
        reach = np.zeros((pad.shape[0] + 2, pad.shape[1] + 2), np.uint8)
        cv2.floodFill(pad, reach, (0, 0), 2)
        m = (pad[1:-1, 1:-1] != 2).astype(np.uint8)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_32S)
    if n > 1:
        order = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")[:capacity]
        k = len(order)
        boxes[:k] = stats[order, :4] + np.array([x0, y0, 0, 0])
        cents[:k] = centroids[order] + np.array([x0, y0])
        areas[:k] = stats[order, cv2.CC_STAT_AREA]
        valid[:k] = True
        ids[:k] = order
    return MotionBlobs(boxes, cents, areas, valid, labels, ids, (x0, y0), float(floor))


class BlobChoice(NamedTuple):
    """What :func:`choose_blob` decided.

    Attributes:
        index: the chosen slot of the :class:`MotionBlobs`, −1 where none.
        box: (4,) its box (x, y, w, h), NaN where none.
        centre: (2,) its box centre (pixel centres at integers), NaN where none.
        ambiguous: a blob in the gate is too large for one fish (a merge).
        reason: why none was chosen ("" when one was).
    """

    index: int
    box: np.ndarray
    centre: np.ndarray
    ambiguous: bool
    reason: str


def _none(reason: str, ambiguous: bool = False) -> BlobChoice:
    return BlobChoice(-1, np.full(4, np.nan), np.full(2, np.nan), ambiguous, reason)


def box_centre(box) -> np.ndarray:
    """Centre (x, y) of a box (x, y, w, h), pixel centres at integers."""
    b = np.asarray(box, np.float64)
    return np.array([b[0] + b[2] / 2 - 0.5, b[1] + b[3] / 2 - 0.5])


def clip_blobs(blobs: MotionBlobs, clip_box) -> MotionBlobs:
    """The blobs' pixels inside ``clip_box`` (x, y, w, h) only: boxes, centroids and areas
    recomputed, the label image cut to it (blobs left with no pixel become invalid)."""
    hh, ww = blobs.labels.shape
    x0, y0 = blobs.origin
    c0 = int(np.clip(math.floor(clip_box[0]) - x0, 0, ww))
    r0 = int(np.clip(math.floor(clip_box[1]) - y0, 0, hh))
    c1 = int(np.clip(math.ceil(clip_box[0] + clip_box[2]) - x0, 0, ww))
    r1 = int(np.clip(math.ceil(clip_box[1] + clip_box[3]) - y0, 0, hh))
    labels = np.zeros_like(blobs.labels)
    labels[r0:r1, c0:c1] = blobs.labels[r0:r1, c0:c1]
    boxes, cents, areas, valid = blobs.boxes.copy(), blobs.centroids.copy(), blobs.areas.copy(), blobs.valid.copy()
    sub = labels[r0:r1, c0:c1]
    for i in np.flatnonzero(blobs.valid):  # at most blob_capacity blobs
        rr, cc = np.nonzero(sub == blobs.label_ids[i])
        if len(rr) == 0:
            valid[i], areas[i] = False, 0
            continue
        boxes[i] = (x0 + c0 + cc.min(), y0 + r0 + rr.min(), cc.max() - cc.min() + 1, rr.max() - rr.min() + 1)
        cents[i] = (x0 + c0 + cc.mean(), y0 + r0 + rr.mean())
        areas[i] = len(rr)
    return blobs._replace(boxes=boxes, centroids=cents, areas=areas, valid=valid, labels=labels)


def ellipse_mask(box, shape) -> tuple[np.ndarray, tuple[int, int]]:
    """The ellipse inscribed in ``box`` (x, y, w, h) as a window mask: ((h, w) bool, (x0, y0)
    its origin), clipped to a frame of ``shape`` (H, W); an empty mask where the box is off it."""
    hh, ww = shape
    b = np.asarray(box, np.float64)
    x0, y0 = max(0, int(math.floor(b[0]))), max(0, int(math.floor(b[1])))
    x1, y1 = min(ww, int(math.ceil(b[0] + b[2]))), min(hh, int(math.ceil(b[1] + b[3])))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), bool), (0, 0)
    cx, cy = b[0] + b[2] / 2 - 0.5, b[1] + b[3] / 2 - 0.5
    yy, xx = np.ogrid[y0:y1, x0:x1]
    return ((xx - cx) / (b[2] / 2)) ** 2 + ((yy - cy) / (b[3] / 2)) ** 2 <= 1.0, (x0, y0)


def box_iou(boxes: np.ndarray, box) -> np.ndarray:
    """(N,) intersection over union of (N, 4) boxes (x, y, w, h) with one box."""
    b = np.asarray(box, np.float64)
    bs = np.asarray(boxes, np.float64).reshape(-1, 4)
    iw = np.clip(np.minimum(bs[:, 0] + bs[:, 2], b[0] + b[2]) - np.maximum(bs[:, 0], b[0]), 0, None)
    ih = np.clip(np.minimum(bs[:, 1] + bs[:, 3], b[1] + b[3]) - np.maximum(bs[:, 1], b[1]), 0, None)
    inter = iw * ih
    union = bs[:, 2] * bs[:, 3] + b[2] * b[3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def choose_blob(blobs: MotionBlobs, predicted_centre, current_size, gate: float, expected_area: float,
                config: TrackerConfig, appearance: np.ndarray | None = None,
                whole: MotionBlobs | None = None, fish_area: float | None = None) -> BlobChoice:
    """The blob that is the fish: near the prediction, of the expected size, looking like it.

    A blob is a candidate when its box centre lies within ``gate`` of the prediction, its
    area within [1/r, r] × ``expected_area`` (r = ``blob_area_ratio``) and each side of its
    box within ``blob_max_side_step`` of the current box's larger/smaller extent allows
    (a turning fish swaps them over several frames), and its box overlaps the predicted
    box (``current_size`` at the prediction) by IoU ≥ ``blob_min_iou``. Among candidates the lowest score
    (distance² / gate² + log(area / expected)² / 2 − ``blob_appearance_weight`` × NCC) wins.
    If the blob nearest the prediction is larger than ``blob_max_side_factor`` × the box's
    larger side (or than ``blob_merge_area_ratio`` × ``fish_area``), fish have merged:
    ambiguous, none.

    Args:
        blobs: :class:`MotionBlobs`.
        predicted_centre: (2,) pixels.
        current_size: (w, h) of the current box, pixels.
        gate: pixels.
        expected_area: pixels.
        config: :class:`TrackerConfig`.
        appearance: optional (N,) correlation of the template at each blob's box.
        whole: where ``blobs`` were clipped (:func:`clip_blobs`), the blobs before it: the
            merge test looks at their full extent.
        fish_area: the area of the last blob taken as the fish (None before any): a blob
            under the prediction larger than ``blob_merge_area_ratio`` × it is a merge too.
    """
    if not blobs.valid.any():
        return _none("no moving blob near the prediction")
    pred = np.asarray(predicted_centre, np.float64)
    centres = blobs.boxes[:, :2] + blobs.boxes[:, 2:] / 2 - 0.5
    dist = np.linalg.norm(centres - pred, axis=1)
    side = float(max(current_size))
    near = blobs.valid & (dist <= gate)
    if not near.any():
        return _none("no moving blob within the gate")
    # A merge: the blob under the prediction spans more than one fish.
    full = blobs if whole is None else whole
    # ... or holds more than ``blob_merge_area_ratio`` × the fish's running area (the box
    # follows the blob, so a merge that grows over a few frames stays within the side test).
    big = near & (full.boxes[:, 2:].max(axis=1) > config.blob_max_side_factor * side)
    if fish_area is not None:
        big = big | (near & (full.areas > config.blob_merge_area_ratio * max(fish_area, 1.0)))
    nearest = int(np.argmin(np.where(near, dist, np.inf)))
    if big[nearest]:
        return _none("the blob at the prediction is larger than one fish (merged)", ambiguous=True)
    log_area = np.log(np.maximum(blobs.areas, 1) / max(expected_area, 1.0))
    r = math.log(config.blob_area_ratio)
    long_side, short_side = max(current_size), min(current_size)
    step = config.blob_max_side_step
    bmax, bmin = blobs.boxes[:, 2:].max(axis=1), blobs.boxes[:, 2:].min(axis=1)
    shape_ok = (bmax <= step * long_side) & (bmax >= short_side / step) & (bmin >= short_side / step)
    pbox = np.r_[pred + 0.5 - np.asarray(current_size, np.float64) / 2, current_size]
    overlap = box_iou(blobs.boxes, pbox) >= config.blob_min_iou
    cand = near & ~big & (np.abs(log_area) <= r) & shape_ok & overlap
    if not cand.any():
        return _none("no moving blob of the fish's size and shape near the prediction")
    score = (dist / max(gate, 1e-6)) ** 2 + 0.5 * log_area ** 2
    if appearance is not None:
        score = score - config.blob_appearance_weight * np.nan_to_num(np.asarray(appearance, np.float64), nan=-1.0)
    i = int(np.argmin(np.where(cand, score, np.inf)))
    return BlobChoice(i, blobs.boxes[i].copy(), centres[i].copy(), False, "")


class MotionBackground:
    """A running background in the current frame's coordinates (the stateful part).

    Args:
        gray: (H, W) float32 first frame in [0, 1].
        config: :class:`TrackerConfig` (``blob_*`` fields).
        unknown: optional (mask, (x0, y0)) window of pixels whose first background is not
            the background (the box drawn on the fish: the fish is there). A pixel there
            unchanged over ``blob_stable_lag`` frames is taken even on the fish's mask
            (the rock the fish uncovered; a moving fish's interior changes).
    """

    def __init__(self, gray: np.ndarray, config: TrackerConfig, unknown=None):
        self.config = config
        self.background = self._blur(gray)
        self.current = self.background
        self._stable = np.ones(self.background.shape, bool)
        # Frames each pixel has been the fish's in a row (carried with the background).
        self._age = np.zeros(self.background.shape, np.float32)
        # Where the background was seen (not the first frame's fish): False in ``unknown``.
        self._known = np.ones(self.background.shape, bool)
        if unknown is not None:
            self._known[_frame_mask(unknown, self.background.shape)] = False
        # The last ``blob_stable_lag`` blurred frames, each with the homography from its
        # frame to the current one (one warp a frame: only the oldest is compared).
        self._past: list[tuple[np.ndarray, np.ndarray]] = []
        self._stable_long = np.zeros(self.background.shape, bool)
        self._residual = np.zeros(self.background.shape, np.float32)

    def _blur(self, gray: np.ndarray) -> np.ndarray:
        import cv2

        g = np.asarray(gray, np.float32)
        s = self.config.blob_blur_sigma
        return cv2.GaussianBlur(g, (0, 0), s) if s > 0 else g

    def carry(self, gray: np.ndarray, homography: np.ndarray | None) -> np.ndarray:
        """Warp the background (and the last frame) by the camera's motion (previous → this
        frame) and return this frame's residual against the background. An unknown motion
        restarts the background from this frame (no residual: no blob)."""
        import cv2

        cur = self._blur(gray)
        h, w = cur.shape
        lag = self.config.blob_stable_lag
        if homography is None:
            self.background = cur
            self._stable = np.ones(cur.shape, bool)
            self._age = np.zeros(cur.shape, np.float32)
            self._past = []
            self._stable_long = np.zeros(cur.shape, bool)
            self._known = np.ones(cur.shape, bool)
        else:
            hom = np.asarray(homography, np.float64)
            both = cv2.warpPerspective(np.dstack([self.background, self.current, np.ones_like(cur), self._age]), hom,
                                       (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            self._age = np.where(both[..., 2] > 0.999, both[..., 3], 0.0).astype(np.float32)
            # New pixels from outside the last frame count as seen (as before).
            self._known = cv2.warpPerspective((~self._known).astype(np.uint8), hom, (w, h), flags=cv2.INTER_NEAREST,
                                              borderMode=cv2.BORDER_CONSTANT, borderValue=0) == 0
            # What came in from outside the last frame (or blends with it): this frame's own pixels.
            seen = both[..., 2] > 0.999
            self.background = np.where(seen, both[..., 0], cur).astype(np.float32)
            # Pixels that did not change since the last frame: a wake the fish left, or
            # rock, and background at once (unless they are the fish, :meth:`blend`).
            step = motion_residual(cur, np.where(seen, both[..., 1], cur).astype(np.float32),
                                   self.config.blob_tolerance_px)
            self._stable = step <= noise_floor(step, self.config)
            self._past = [(f, hom @ h0) for f, h0 in self._past]
            self._stable_long = np.zeros(cur.shape, bool)
            if lag > 0 and len(self._past) >= lag:
                # Unchanged over the last ``lag`` frames too: not a slow fish's interior
                # (its texture moved by lag × its speed), the rock a fish uncovered.
                old, h_old = self._past[-lag]
                both = cv2.warpPerspective(np.dstack([old, np.ones_like(cur)]), h_old, (w, h), flags=cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
                ok = both[..., 1] > 0.999
                step = motion_residual(cur, np.where(ok, both[..., 0], cur).astype(np.float32),
                                       self.config.blob_tolerance_px)
                self._stable_long = self._stable & ok & (step <= noise_floor(step, self.config))
        if lag > 0:
            self._past = (self._past + [(cur, np.eye(3))])[-lag:]
        self.current = cur
        self._residual = motion_residual(cur, self.background, self.config.blob_tolerance_px)
        return self._residual

    def blend(self, fish_mask: np.ndarray | None = None, origin: tuple[int, int] = (0, 0)) -> None:
        """Blend this frame into the background: at once where the frame did not change
        since the last one, at ``blob_background_rate`` where it did; not at all on
        ``fish_mask`` (window pixels at ``origin``: the fish's, so the rock behind a fish
        stays the rock and the fish leaves no wake) until a pixel has been the fish's for
        ``blob_fish_frames`` frames in a row (a fish that stays is absorbed) — except where
        the background is not known yet (the first frame's fish) and the pixel stayed
        unchanged over ``blob_stable_lag`` frames: the rock it uncovered, taken."""
        cfg = self.config
        rate = np.where(self._stable, np.float32(1.0), np.float32(cfg.blob_background_rate))
        fish = _frame_mask((fish_mask, origin), rate.shape) if fish_mask is not None else np.zeros(rate.shape, bool)
        self._age = np.where(fish, self._age + 1, 0).astype(np.float32)
        keep = fish & (self._age < cfg.blob_fish_frames) & ~(~self._known & self._stable_long)
        rate = np.where(keep, np.float32(0.0), rate)
        taken = rate >= 1.0
        # A pixel taken while it differed from the background (a fish that did not change
        # frame to frame, outside its mask) holds what may be the fish: not known.
        self._known = (self._known | taken) & ~(taken & (self._residual > noise_floor(self._residual, cfg)))
        self.background = (self.background + rate * (self.current - self.background)).astype(np.float32)


def _frame_mask(window_mask, shape) -> np.ndarray:
    """(H, W) bool frame mask from a (mask, (x0, y0)) window (clipped to the frame)."""
    mask, (x0, y0) = window_mask
    out = np.zeros(shape, bool)
    mh, mw = np.shape(mask)
    if mh and mw:
        hh, ww = shape
        r0, c0 = max(0, -y0), max(0, -x0)
        r1, c1 = min(mh, hh - y0), min(mw, ww - x0)
        if r1 > r0 and c1 > c0:
            out[y0 + r0:y0 + r1, x0 + c0:x0 + c1] = np.asarray(mask, bool)[r0:r1, c0:c1]
    return out
