"""The fish as the points that have moved together with it: short point tracks labelled by
motion continuity (issue 11, round 16; ``TrackerConfig.point_tracks``).

Corners around the fish are followed frame to frame by pyramidal Lucas–Kanade (forward and
back). Each point is compared, in the camera-compensated frame (the background homography
applied to its last position), with the fish's own motion of this frame, a **similarity**
(rotation, scale, shift: a turning fish's ends move unlike its middle, a single shift does
not fit it) fitted by RANSAC to the points labelled *fish*:

- the fish's shift this frame is the median own motion of its points that moved as last
  frame's shift predicts (continuity: rock that takes over edge points as the fish swims on
  stops dead and is left out);
- a fish point off the motion of its nearest fish neighbours on ``point_tracks_miss_frames``
  frames in a row (covered by a crossing fish and dragged with it, or a corner on the fish's
  outline that the rock holds) is dropped;
- a new point (corners are added each frame around the fish) joins the fish only after it
  has moved like its fish neighbours, and unlike the camera, on ``point_tracks_confirm_frames``
  frames in a row (or at once where it moves clearly, ≥ ``figure_mode_moving_px``): a similar
  fish arriving with another velocity never joins, whatever its texture (appearance plays no
  part here);
- at the start (and after a loss) no point is the fish yet: the RANSAC similarity cluster of
  the points in the box's inscribed ellipse (the centre prior) that move *clearly* unlike the
  camera, held for ``point_tracks_confirm_frames`` frames, becomes the fish — the rock of the
  box moves with the camera, the rock dragged at the fish's outline moves less, and both stay
  out; a restart must continue the last shift.

The fish's box is an oriented ellipse carried by each frame's similarity of the fish points
(the camera's motion first, then the fish's own): it turns (and, bounded, scales) with the
fish, so a fish that starts upright and turns level within a few frames keeps a box of its
shape (the tracker's ``init`` box had a fixed aspect), and its centre moves with the fish's
body. Where too few fish points move with it for a frame, the centre coasts on the last shift
(at most ``point_tracks_confirm_frames`` frames). Vectorised numpy/OpenCV on the point arrays;
no loop over points.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig
from fishtrack.tracking.camera_motion import apply_homography

__all__ = ["PointMeasurement", "PointTracks", "oriented_box_bounds", "fit_similarity"]


class PointMeasurement(NamedTuple):
    """One frame's measurement by the point tracks.

    Attributes:
        ok: the fish has at least ``figure_min_points`` points that moved with it.
        centre: (2,) the carried box's centre, pixels (NaN where not started).
        box: (4,) x, y, w, h: the axis-aligned bounds of the carried oriented box.
        n_fish: points labelled fish after this frame.
        n_points: points followed.
        own: (2,) the fish's own motion at its centre this frame (relative to the camera).
        angle: the carried box's orientation, radians.
        started: the fish's points were found (a cluster moving unlike the camera).
        coasting: too few of its points moved with it this frame: the centre went on with
            the last shift (no measurement; at most ``point_tracks_confirm_frames`` frames).
    """

    ok: bool
    centre: np.ndarray
    box: np.ndarray
    n_fish: int
    n_points: int
    own: np.ndarray
    angle: float
    started: bool
    coasting: bool = False


def _u8(g: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(g * 255.0), 0, 255).astype(np.uint8)


def oriented_box_bounds(centre, half, angle: float) -> np.ndarray:
    """(x, y, w, h) axis-aligned bounds of the ellipse of half-axes ``half`` (the fish's box's
    inscribed ellipse, along its own axes) turned by ``angle`` about ``centre`` (the box
    convention of the tracker: the centre pixel is ``x + w / 2 - 0.5``)."""
    c, s = math.cos(angle), math.sin(angle)
    hw = math.hypot(half[0] * c, half[1] * s)
    hh = math.hypot(half[0] * s, half[1] * c)
    return np.array([centre[0] - hw + 0.5, centre[1] - hh + 0.5, 2 * hw, 2 * hh])


def fit_similarity(src: np.ndarray, dst: np.ndarray, tol: float):
    """RANSAC similarity ``src`` → ``dst`` ((N, 2) each): (2, 3) matrix and (N,) inlier mask,
    or (None, all False) where it fails. OpenCV's RANSAC draws from a fixed seed: repeatable."""
    import cv2

    none = None, np.zeros(len(src), bool)
    if len(src) < 3:
        return none
    m, inl = cv2.estimateAffinePartial2D(src.astype(np.float32).reshape(-1, 1, 2),
                                         dst.astype(np.float32).reshape(-1, 1, 2), method=cv2.RANSAC,
                                         ransacReprojThreshold=float(tol), maxIters=500, confidence=0.995,
                                         refineIters=10)
    if m is None or inl is None:
        return none
    return m.astype(np.float64), inl.reshape(-1).astype(bool)


def _moves_with(xy: np.ndarray, own: np.ndarray, ref: np.ndarray, tol: float, radius: float, k: int = 3) -> np.ndarray:
    """(N,) whether each point moved like the ``ref`` points nearest it: its own motion
    within ``tol`` of the median of its ``k`` nearest reference points' (itself left out),
    all of them within ``radius``. Local, so a turning fish's ends (which move unlike its
    middle) still agree with their neighbours; a point of another fish or of the rock beside
    the fish does not."""
    r = np.flatnonzero(ref)
    out = np.zeros(len(xy), bool)
    if len(r) < 2:
        return out
    d = np.linalg.norm(xy[:, None, :] - xy[None, r, :], axis=2)
    d[r, np.arange(len(r))] = np.inf  # a reference point is not its own neighbour
    k = min(k, len(r) - 1)
    idx = np.argpartition(d, k - 1, axis=1)[:, :k]
    near = np.take_along_axis(d, idx, axis=1).max(axis=1) <= radius
    local = np.median(own[r][idx], axis=1)
    return near & (np.linalg.norm(own - local, axis=1) < tol)


def _apply_affine(m: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return xy @ m[:, :2].T + m[:, 2]


class PointTracks:
    """Short point tracks of one fish, labelled by their motion history (module docstring).

    Args:
        gray: (H, W) float gray frame in [0, 1] where the fish is in ``box``.
        box: (x, y, w, h) of the fish.
        config: :class:`TrackerConfig` (``figure_points``, ``figure_min_points``,
            ``ground_px``, ``point_tracks_*``).
    """

    def __init__(self, gray: np.ndarray, box, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.reset(gray, box)

    # ------------------------------------------------------------------ state
    def reset(self, gray: np.ndarray, box) -> None:
        """Start again at ``box`` of ``gray``: candidates in its inscribed ellipse, no fish
        point yet, the box upright at its own shape."""
        b = np.asarray(box, np.float64)
        self.centre = np.array([b[0] + b[2] / 2 - 0.5, b[1] + b[3] / 2 - 0.5])
        self.half = b[2:] / 2
        self.angle = 0.0
        self.xy = np.zeros((0, 2))
        self.fish = np.zeros(0, bool)
        self.agree = np.zeros(0, np.int32)
        self.miss = np.zeros(0, np.int32)
        self.started = False
        self._t_prev = None
        self._coast = 0
        self._pending_angle = 0.0
        self._pend_centre = None
        #: The fish's last own shift measured by its points (None: never, or forgotten on a
        #: loss by :meth:`forget`): a new start must continue it.
        self.last_shift = None
        self._add(gray, grow=1.0)

    def follow(self, gray: np.ndarray, box) -> None:
        """The tracker measured the fish otherwise (the points have no fish yet): the
        points' box moves to ``box`` (upright at its shape); points farther than one box
        side from it are dropped, the others keep their history, and new candidates are
        taken in its ellipse."""
        b = np.asarray(box, np.float64)
        self.centre = np.array([b[0] + b[2] / 2 - 0.5, b[1] + b[3] / 2 - 0.5])
        self.half = b[2:] / 2
        self.angle = 0.0
        if len(self.xy):
            near = np.all(np.abs(self.xy - self.centre) <= 3 * self.half, axis=1)
            self._keep(near)
        self._add(gray, grow=1.0)

    def forget(self) -> None:
        """The tracker lost the fish: no fish points, and the next start needs no continuity
        with the motion before the loss."""
        self.started = False
        self.fish[:] = False
        self.agree[:] = 0
        self._t_prev = self.last_shift = None
        self._pending_angle, self._pend_centre = 0.0, None

    @property
    def box(self) -> np.ndarray:
        return oriented_box_bounds(self.centre, self.half, self.angle)

    # ------------------------------------------------------------------ detection
    def _add(self, gray: np.ndarray, grow: float) -> None:
        """New candidate corners in the carried box's ellipse grown by ``grow``, away from
        the points already followed; at most ``figure_points`` candidates in all."""
        import cv2

        cfg = self.config
        h, w = gray.shape
        side = float(2 * max(self.half))
        bx = oriented_box_bounds(self.centre, self.half * grow, self.angle)
        x0, y0 = max(0, int(math.floor(bx[0]))), max(0, int(math.floor(bx[1])))
        x1, y1 = min(w, int(math.ceil(bx[0] + bx[2]))), min(h, int(math.ceil(bx[1] + bx[3])))
        room = cfg.point_tracks_max_points - len(self.xy)
        if x1 - x0 < 4 or y1 - y0 < 4 or room <= 0:
            return
        crop = _u8(gray[y0:y1, x0:x1])
        mask = np.zeros(crop.shape, np.uint8)
        ax = (max(2, int(self.half[0] * grow)), max(2, int(self.half[1] * grow)))
        cv2.ellipse(mask, (int(round(self.centre[0] - x0)), int(round(self.centre[1] - y0))), ax,
                    math.degrees(self.angle), 0, 360, 255, -1)
        # Every corner (quality 0.01 %, 2 px apart): a pale fish over a textured rock has few
        # among the rock's strongest (4–6 of 200 on the presets' turning target).
        min_d = 2.0
        pts = cv2.goodFeaturesToTrack(crop, room + len(self.xy), 1e-4, min_d, mask=mask, blockSize=3)
        if pts is None:
            return
        new = pts.reshape(-1, 2).astype(np.float64) + np.array([x0, y0], np.float64)
        if len(self.xy):
            d2 = ((new[:, None, :] - self.xy[None, :, :]) ** 2).sum(-1).min(axis=1)
            new = new[d2 >= min_d * min_d]
        new = new[:room]
        if not len(new):
            return
        self.xy = np.concatenate([self.xy, new])
        self.fish = np.concatenate([self.fish, np.zeros(len(new), bool)])
        self.agree = np.concatenate([self.agree, np.zeros(len(new), np.int32)])
        self.miss = np.concatenate([self.miss, np.zeros(len(new), np.int32)])

    def _in_ellipse(self, xy: np.ndarray, grow: float) -> np.ndarray:
        """(N,) whether points lie in the carried box's inscribed ellipse grown by ``grow``."""
        c, s_ = math.cos(self.angle), math.sin(self.angle)
        d = xy - self.centre
        u = (d[:, 0] * c + d[:, 1] * s_) / max(self.half[0] * grow, 1.0)
        v = (-d[:, 0] * s_ + d[:, 1] * c) / max(self.half[1] * grow, 1.0)
        return u * u + v * v <= 1.0

    def _keep(self, keep: np.ndarray) -> None:
        self.xy, self.fish, self.agree, self.miss = self.xy[keep], self.fish[keep], self.agree[keep], self.miss[keep]

    # ------------------------------------------------------------------ one frame
    def step(self, prev: np.ndarray, cur: np.ndarray, homography: np.ndarray) -> PointMeasurement:
        """Follow the points from ``prev`` into ``cur`` ((H, W) float gray), the camera's
        motion prev → cur being ``homography``; returns this frame's measurement."""
        import cv2

        cfg = self.config
        h, w = prev.shape
        side = float(2 * max(self.half))
        tol = 2.0 * cfg.ground_px
        if len(self.xy) >= cfg.figure_min_points:
            win = int(np.clip(side / 6, 7, 21)) | 1
            lo = np.floor(self.xy.min(axis=0)) - 2 * win - side / 2
            hi = np.ceil(self.xy.max(axis=0)) + 2 * win + side / 2
            rx0, ry0 = max(0, int(lo[0])), max(0, int(lo[1]))
            rx1, ry1 = min(w, int(hi[0])), min(h, int(hi[1]))
            a, b = _u8(prev[ry0:ry1, rx0:rx1]), _u8(cur[ry0:ry1, rx0:rx1])
            off = np.array([rx0, ry0], np.float64)
            p0 = (self.xy - off).astype(np.float32).reshape(-1, 1, 2)
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(win, win), maxLevel=3)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, winSize=(win, win), maxLevel=3)
            src = self.xy
            dst = nxt.reshape(-1, 2).astype(np.float64) + off
            good = ((st.reshape(-1) == 1) & (st2.reshape(-1) == 1)
                    & (np.linalg.norm(back.reshape(-1, 2).astype(np.float64) + off - src, axis=1) < 1.0)
                    & (dst[:, 0] >= 0) & (dst[:, 0] <= w - 1) & (dst[:, 1] >= 0) & (dst[:, 1] <= h - 1))
            self._keep(good)
            src, dst = src[good], dst[good]
        else:
            src = dst = np.zeros((0, 2))
        comp = apply_homography(homography, src) if len(src) else src
        own = dst - comp
        moving = np.linalg.norm(own, axis=1) > cfg.ground_px
        t = None  # the fish's own shift this frame (camera-compensated), pixels
        coasting = False
        fish = self.fish
        if self.started and fish.sum() >= cfg.figure_min_points:
            # Continuity: the fish's own motion changes little from one frame to the next.
            # Its points that moved as last frame's shift predicts (within ``2 ground_px``
            # of it) give this frame's (their median); rock that took over a majority of
            # edge points as the fish swam on (they stop dead) does not.
            sel = fish
            if self._t_prev is not None:
                sel = fish & (np.linalg.norm(own - self._t_prev, axis=1) < tol)
            if sel.sum() >= cfg.figure_min_points:
                t = np.median(own[sel], axis=0)
                if float(np.linalg.norm(t)) < cfg.point_tracks_min_shift_px:
                    # The fish points move with the camera: they cannot tell the fish from the
                    # rock any more (a slowing continuity lets them drift onto it): the other
                    # measurements take over (``point_tracks_min_shift_px``).
                    t = None
            elif self._t_prev is not None and self._coast < cfg.point_tracks_confirm_frames:
                # Too few of its points this frame (LK loses a turning, blurred fish's
                # corners): the fish goes on with last frame's shift for a few frames, and
                # points moving clearly with that shift join it (below); not a measurement.
                t, coasting = self._t_prev, True
        elif not self.started and (clear := np.linalg.norm(own, axis=1) >= cfg.figure_mode_moving_px).sum() \
                >= cfg.figure_min_points:
            # The start: the largest cluster moving together and *clearly* unlike the camera
            # (``figure_mode_moving_px``: the rock dragged at a fish's outline and in its blur
            # streak moves 0.6–2 px, a coherent cloud larger than the fish's own), its points
            # in it on ``point_tracks_confirm_frames`` frames in a row. A slow fish never
            # starts it: the tracker's other measurements follow it.
            m, inl = fit_similarity(comp[clear], dst[clear], tol)
            hit = np.zeros(len(src), bool)
            if m is not None:
                hit[np.flatnonzero(clear)[inl]] = True
            self.agree = np.where(hit, self.agree + 1, 0).astype(np.int32)
            # The turn and the shift seen while the cluster confirms itself: the box turns by
            # them and its centre moves with them at the start (the measurement it followed
            # meanwhile lagged the fish: round 13's drag).
            pend_before = self._pend_centre if self._pend_centre is not None else self.centre
            if m is not None and hit.sum() >= cfg.figure_min_points:
                self._pending_angle += math.atan2(m[1, 0], m[0, 0])
                self._pend_centre = (apply_homography(homography, pend_before[None])[0]
                                     + np.median(own[hit], axis=0))
            else:
                self._pending_angle, self._pend_centre = 0.0, None
            start = self.agree >= cfg.point_tracks_confirm_frames
            if m is not None and start.sum() >= cfg.figure_min_points:
                t = np.median(own[start], axis=0)
                last = self.last_shift
                if last is not None and np.linalg.norm(t - last) > max(2 * tol, 0.5 * float(np.linalg.norm(last))):
                    # Not the fish we had: a cluster arriving with another motion (a similar
                    # fish crossing) does not take the track, whatever it looks like.
                    t = None
                else:
                    self.fish = start
                    self.started = True
                    sel = start
                    # This frame's turn and shift are added below, from the fish points.
                    self.angle = self.angle + self._pending_angle - math.atan2(m[1, 0], m[0, 0])
                    self.centre = pend_before
                    self._pending_angle, self._pend_centre = 0.0, None
        if t is None:
            # No fish motion this frame: the points are carried by the camera alone; the
            # caller measures the fish otherwise (or it is lost).
            self.xy = dst
            started = self.started
            if started:
                self.fish[:] = False
                self.started = False
                self.agree[:] = 0
            self._t_prev = None
            return PointMeasurement(False, self.centre.copy(), self.box, 0, len(dst), np.zeros(2), self.angle, started)
        self._coast = self._coast + 1 if coasting else 0
        self._t_prev = self.last_shift = t
        fits = _moves_with(dst, own, sel, 2 * tol, 0.25 * side)
        # Fish points: stay while they keep moving with the fish.
        self.miss = np.where(self.fish & ~fits, self.miss + 1, 0).astype(np.int32)
        drop = self.fish & (self.miss >= cfg.point_tracks_miss_frames)
        # Candidates: join after moving with the fish (and unlike the camera) long enough.
        cand = ~self.fish
        self.agree = np.where(cand & fits & moving, self.agree + 1, np.where(cand, 0, self.agree)).astype(np.int32)
        # A point moving *clearly* unlike the camera (``figure_mode_moving_px``) and like its
        # fish neighbours joins at once: rock dragged at the outline moves less.
        clear_now = np.linalg.norm(own, axis=1) >= cfg.figure_mode_moving_px
        fits_shift = np.linalg.norm(own - t, axis=1) < tol
        join = cand & ((self.agree >= cfg.point_tracks_confirm_frames) | ((fits | fits_shift) & clear_now))
        # The turn and the scale: a similarity of this frame's fish points (their shift
        # is ``t``); the box's shape turns with it.
        m, inl = fit_similarity(comp[sel], dst[sel], tol)
        self.fish = (self.fish | join) & ~drop
        self.xy = dst
        self._keep(~drop)
        c_cam = apply_homography(homography, self.centre[None])[0]
        # The centre: carried by the fish points' similarity where most of them fit it (a
        # turning fish's points move unlike its centre: their median shift does not carry
        # it), else by their median shift.
        self.centre = c_cam + t
        if m is not None and inl.sum() >= max(cfg.figure_min_points, 0.5 * sel.sum()):
            self.centre = _apply_affine(m, c_cam[None])[0]
        if m is not None and inl.sum() >= cfg.figure_min_points:
            scale = math.sqrt(max(abs(np.linalg.det(m[:, :2])), 1e-12))
            step = cfg.point_tracks_max_log_scale
            self.half = self.half * float(np.clip(scale, math.exp(-step), math.exp(step)))
            self.angle = float(self.angle + math.atan2(m[1, 0], m[0, 0]))
        own_c = self.centre - c_cam
        n_fish = int(self.fish.sum())
        # Candidates outside the box's grown ellipse are no longer near the fish: dropped
        # (room for the fish's new corners under ``point_tracks_max_points``).
        self._keep(self.fish | self._in_ellipse(self.xy, cfg.point_tracks_grow))
        self._add(cur, grow=cfg.point_tracks_grow)
        return PointMeasurement(n_fish >= cfg.figure_min_points and not coasting, self.centre.copy(), self.box,
                                n_fish, len(self.xy), own_c, self.angle, True, coasting)
