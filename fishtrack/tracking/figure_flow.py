"""The fish as what moves differently from the background: figure motion from tracked points.

Corners inside the fish's last box (its inscribed ellipse: the centre prior) are followed
into the new frame by pyramidal Lucas–Kanade (forward and back, to drop unreliable ones).
Those whose displacement differs from the camera's (the background homography's) by more
than ``TrackerConfig.ground_px`` are the figure; among them, the ones moving like the
fish's predicted own motion (a crossing fish moves otherwise) give its displacement (the
median) and where its moving part lies (their centroid). Dense where SIFT is sparse: a
small, smooth fish yields few SIFT keypoints but a dozen trackable corners on its edges.
Optionally (``TrackerConfig.figure_ground_factor``) corners in a ring around the box
measure the background's own residual against the homography, and the figure bound rises
to a multiple of it (strong shake, motion blur).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig
from fishtrack.tracking.camera_motion import apply_homography
from fishtrack.tracking.figure_modes import choose_own_motion_mode

__all__ = ["FigureMotion", "figure_motion"]


class FigureMotion(NamedTuple):
    """What the figure points say.

    Attributes:
        ok: enough figure points agreed.
        displacement: (2,) median displacement of the agreeing figure points, pixels.
        centroid: (2,) their centroid in the new frame, pixels.
        n_figure: points moving unlike the camera; n_points: points tracked.
        own: (2,) the agreeing points' median own motion (relative to the camera's), or
            None where not measured.
        own_p90: 90th percentile of the figure points' own motion (all of them, not only
            the agreeing cluster), pixels: a fast fish's points move this much while the
            agreeing cluster's median may lag (``TrackerConfig.figure_fast_fraction``).
    """

    ok: bool
    displacement: np.ndarray
    centroid: np.ndarray
    n_figure: int
    n_points: int
    own: np.ndarray | None = None
    own_p90: float = 0.0


def _u8(g: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(g * 255.0), 0, 255).astype(np.uint8)


def figure_motion(prev: np.ndarray, cur: np.ndarray, box, homography: np.ndarray, predicted_own,
                  config: TrackerConfig | None = None, last_own=None) -> FigureMotion:
    """Figure motion of the fish in ``box`` of ``prev`` into ``cur``.

    Args:
        prev, cur: (H, W) float gray frames in [0, 1].
        box: (x, y, w, h) of the fish in ``prev``.
        homography: (3, 3) camera motion prev → cur.
        predicted_own: (2,) the fish's predicted own displacement (relative to the camera's).
        config: :class:`TrackerConfig`.
        last_own: (2,) the own motion measured on the last figure frame, or None; used by
            the modes' choice with ``figure_mode_continuity``
            (:func:`fishtrack.tracking.figure_modes.choose_own_motion_mode`).
    """
    import cv2

    cfg = config or TrackerConfig()
    none = FigureMotion(False, np.zeros(2), np.full(2, np.nan), 0, 0)
    h, w = prev.shape
    x, y, bw, bh = (float(v) for v in box)
    x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
    x1, y1 = min(w, int(np.ceil(x + bw))), min(h, int(np.ceil(y + bh)))
    if x1 - x0 < 4 or y1 - y0 < 4:
        return none
    side = max(bw, bh)
    win = int(np.clip(side / 6, 7, 21)) | 1
    # Only the region around the box is tracked in (its pyramids cost its area, not the
    # frame's): the box grown by half its side (a fish moves less per frame) and the flow
    # window.
    g = int(np.ceil(0.5 * side)) + 2 * win
    rx0, ry0 = max(0, x0 - g), max(0, y0 - g)
    rx1, ry1 = min(w, x1 + g), min(h, y1 + g)
    a, b = _u8(prev[ry0:ry1, rx0:rx1]), _u8(cur[ry0:ry1, rx0:rx1])
    mask = np.zeros(a.shape, np.uint8)
    cx, cy = x + bw / 2 - rx0, y + bh / 2 - ry0
    cv2.ellipse(mask, (int(round(cx)), int(round(cy))), (max(2, int(bw / 2)), max(2, int(bh / 2))), 0, 0, 360, 255, -1)
    # Weak corners too (quality 0.1 %): a pale, smooth fish has none among the rock's strongest.
    pts = cv2.goodFeaturesToTrack(a, cfg.figure_points, 0.001, max(2.0, side / 40), mask=mask, blockSize=3)
    if pts is None or len(pts) < cfg.figure_min_points:
        return none
    n_box = len(pts)
    if cfg.figure_ground_factor > 0 and cfg.figure_ring_points > 0:
        # The ring around the box (the region less the box): the background's own error.
        ring = np.full(a.shape, 255, np.uint8)
        ring[y0 - ry0:y1 - ry0, x0 - rx0:x1 - rx0] = 0
        rp = cv2.goodFeaturesToTrack(a, cfg.figure_ring_points, 0.01, max(4.0, side / 10), mask=ring, blockSize=3)
        if rp is not None:
            pts = np.concatenate([pts, rp.astype(pts.dtype)])
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(win, win), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, winSize=(win, win), maxLevel=3)
    offset = np.array([rx0, ry0], np.float64)
    src, dst = pts.reshape(-1, 2).astype(np.float64), nxt.reshape(-1, 2).astype(np.float64)
    good = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (np.linalg.norm(back.reshape(-1, 2) - src, axis=1) < 1.0)
    src, dst = src + offset, dst + offset
    in_box = np.arange(len(src)) < n_box
    ring_ok = good & ~in_box
    good = good & in_box
    bound = cfg.ground_px
    if ring_ok.sum() >= cfg.figure_min_points:
        ring_own = np.linalg.norm(dst[ring_ok] - apply_homography(homography, src[ring_ok]), axis=1)
        bound = max(bound, cfg.figure_ground_factor * float(np.percentile(ring_own, 75)))
    src, dst = src[good], dst[good]
    if len(src) < cfg.figure_min_points:
        return none
    cam = apply_homography(homography, src)
    own = dst - cam  # each point's motion relative to the background
    figure = np.linalg.norm(own, axis=1) > bound
    if figure.sum() < cfg.figure_min_points:
        return none._replace(n_figure=int(figure.sum()), n_points=len(src))
    # The fish's own cluster: nearest the predicted own motion (a crossing fish or the
    # trailing edge of the background's parallax moves otherwise).
    fo = own[figure]
    pred = np.asarray(predicted_own, np.float64)
    if cfg.figure_mode_radius_px > 0:
        # The fish = the supported mode of the own motions that moves clearly unlike the
        # background (dragged rock corners near zero left out), nearest the prediction.
        near = choose_own_motion_mode(fo, pred, cfg.figure_mode_radius_px, cfg.figure_min_points,
                                      cfg.figure_mode_moving_px, max(cfg.figure_agree_fraction * side, 2.0 * bound),
                                      last_own=last_own if cfg.figure_mode_continuity else None)
    else:
        tol = max(cfg.figure_agree_fraction * side, 2.0 * bound)
        near = np.linalg.norm(fo - pred, axis=1) < tol
        if near.sum() < cfg.figure_min_points:
            near = np.linalg.norm(fo - np.median(fo, axis=0), axis=1) < tol
    if near.sum() < cfg.figure_min_points:
        return none._replace(n_figure=int(figure.sum()), n_points=len(src))
    d = (dst - src)[figure][near]
    return FigureMotion(True, np.median(d, axis=0), dst[figure][near].mean(axis=0), int(near.sum()), len(src),
                        np.median(fo[near], axis=0),
                        float(np.percentile(np.linalg.norm(fo, axis=1), 90)))
