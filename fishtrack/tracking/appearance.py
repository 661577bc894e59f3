"""A dense appearance model of the fish: a gray template matched by normalised correlation.

SIFT alone is too sparse on a small, smooth fish in real footage (a few keypoints, or
none, on a fish 40 px long); a template correlates every pixel. The template is the
box's content weighted by the centre prior (the inscribed ellipse: a fish's box corners
are background), kept at a fixed size (``TrackerConfig.template_side``) and matched
resized to the current box, at three scales, so its cost does not grow with the fish.
It is refreshed slowly, only on confident frames (``template_rate``).

The correlation is OpenCV's masked zero-mean NCC (``cv2.TM_CCOEFF_NORMED``), on the host.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config.recognition import TrackerConfig

__all__ = ["AppearanceMatch", "AppearanceModel", "crop"]

#: Relative scales tried per match (the fish approaches or turns: its box changes by a
#: few % per frame at most).
_SCALES = (1 / 1.06, 1.0, 1.06)


class AppearanceMatch(NamedTuple):
    """Where the template correlates best in a window.

    Attributes:
        centre: (2,) box centre (x, y) of the best match, pixels (pixel centres at integers).
        scale: relative scale of the best match (1 = the box size asked for).
        ncc: the correlation there, in [−1, 1].
        score: ``ncc`` minus the motion prior's penalty.
    """

    centre: np.ndarray
    scale: float
    ncc: float
    score: float


def crop(gray: np.ndarray, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """gray[y0:y0+h, x0:x0+w], the frame's edge replicated where it reaches outside."""
    import cv2

    hh, ww = gray.shape
    cx0, cy0 = max(0, x0), max(0, y0)
    cx1, cy1 = min(ww, x0 + w), min(hh, y0 + h)
    if cx1 <= cx0 or cy1 <= cy0:
        return np.zeros((h, w), gray.dtype)
    part = gray[cy0:cy1, cx0:cx1]
    return cv2.copyMakeBorder(part, cy0 - y0, y0 + h - cy1, cx0 - x0, x0 + w - cx1, cv2.BORDER_REPLICATE)


def _blurred_samples(gray: np.ndarray, mx: np.ndarray, my: np.ndarray, sigma: float) -> np.ndarray:
    """``gray`` blurred by a Gaussian of ``sigma`` sampled (bilinear) at (mx, my): only the
    region the samples and the kernel reach is blurred (a box's worth, not the frame)."""
    import cv2

    g = int(math.ceil(4 * sigma)) + 2
    x0, y0 = int(math.floor(float(mx.min()))) - g, int(math.floor(float(my.min()))) - g
    x1, y1 = int(math.ceil(float(mx.max()))) + g + 1, int(math.ceil(float(my.max()))) + g + 1
    part = cv2.GaussianBlur(crop(gray, x0, y0, x1 - x0, y1 - y0), (0, 0), sigma)
    return cv2.remap(part, mx - np.float32(x0), my - np.float32(y0), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def _ellipse_mask(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    u = (xx - (w - 1) / 2) / max(w / 2, 1e-6)
    v = (yy - (h - 1) / 2) / max(h / 2, 1e-6)
    return (u * u + v * v <= 1.0).astype(np.float32)


class AppearanceModel:
    """Gray template of the fish with its centre-prior mask.

    Args:
        gray: (H, W) float32 gray frame in [0, 1].
        box: (x, y, w, h) of the fish in it, pixels.
        config: :class:`TrackerConfig`.
    """

    def __init__(self, gray: np.ndarray, box, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        x, y, w, h = (float(v) for v in box)
        f = self.config.template_side / max(w, h)
        self.shape = (max(4, int(round(h * f))), max(4, int(round(w * f))))  # (rows, cols)
        self.template = self._sample(gray, box)
        self.ellipse = _ellipse_mask(*self.shape)
        self.mask = self.ellipse
        #: Figure weight per template pixel (EMA of the camera-compensated motion), the
        #: centre prior until motion is seen.
        self.figure = 0.5 * self.ellipse
        self.sd = float(self.template[self.mask > 0].std())

    def _sample(self, gray: np.ndarray, box) -> np.ndarray:
        """The box's content resized to the template's shape."""
        import cv2

        x, y, w, h = (float(v) for v in box)
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        patch = crop(gray, x0, y0, int(math.ceil(x + w)) - x0, int(math.ceil(y + h)) - y0)
        return cv2.resize(patch, self.shape[::-1], interpolation=cv2.INTER_AREA).astype(np.float32)

    def observe_motion(self, gray: np.ndarray, prev: np.ndarray, homography: np.ndarray, box) -> None:
        """Figure and ground in the template: pixels of the box that moved differently from
        the camera (large difference to the previous frame warped by the homography) are the
        fish. Their EMA weights the correlation mask (ellipse ∩ figure), so the background
        that the user's box holds stops voting for where the fish is."""
        import cv2

        cfg = self.config
        x, y, w, h = (float(v) for v in box)
        rows, cols = self.shape
        xs = x - 0.5 + (np.arange(cols) + 0.5) * w / cols
        ys = y - 0.5 + (np.arange(rows) + 0.5) * h / rows
        gx, gy = np.meshgrid(xs, ys)
        inv = np.linalg.inv(homography)
        p = np.stack([gx, gy, np.ones_like(gx)], -1) @ inv.T
        mx, my = (p[..., 0] / p[..., 2]).astype(np.float32), (p[..., 1] / p[..., 2]).astype(np.float32)
        sigma = max(w / cols, 1.0)  # sample at the template's resolution (no aliasing)
        cur = _blurred_samples(gray, gx.astype(np.float32), gy.astype(np.float32), sigma)
        old = _blurred_samples(prev, mx, my, sigma)
        diff = cv2.GaussianBlur(np.abs(cur - old), (0, 0), 1.5)
        ring = self.ellipse == 0  # the box corners: background by the centre prior
        noise = float(np.median(diff[ring])) if ring.any() else float(np.median(diff))
        moving = (diff > max(3.0 * noise, cfg.figure_min_difference)).astype(np.float32)
        r = cfg.figure_rate
        self.figure = ((1 - r) * self.figure + r * moving * self.ellipse).astype(np.float32)
        fig = (self.figure > 0.25) & (self.ellipse > 0)
        # Enough figure to correlate on: the moving part; else the ellipse (centre prior).
        self.mask = fig.astype(np.float32) if fig.sum() >= 0.15 * self.ellipse.sum() else self.ellipse

    def refresh(self, gray: np.ndarray, box, rate: float | None = None) -> None:
        """Blend the box's content into the template at ``rate`` (default ``template_rate``)."""
        r = self.config.template_rate if rate is None else rate
        self.template = ((1 - r) * self.template + r * self._sample(gray, box)).astype(np.float32)

    def ncc_at(self, gray: np.ndarray, box) -> float:
        """Correlation of the template with the content of ``box``."""
        import cv2

        v = float(cv2.matchTemplate(self._sample(gray, box), self.template, cv2.TM_CCOEFF_NORMED,
                                    mask=self.mask)[0, 0])
        return v if math.isfinite(v) and abs(v) <= 1.0 + 1e-4 else -1.0

    def _scored_map(self, gray: np.ndarray, template: np.ndarray, mask: np.ndarray, f: float, bw: float,
                    bh: float, rel: float, window, prior_centre, prior_sd: float, to_right_edge: bool = False):
        """The masked NCC of ``template`` over the region of boxes (``bw``, ``bh``) × ``rel``
        centred in ``window``, the frame scaled by ``f`` (frame → template pixels).

        Returns (ncc, score, cx, cy): the (R, C) correlation and score maps and the box
        centre of each map column (cx, (C,)) and row (cy, (R,)) in frame pixels — 1-D, as
        the centre of a placement depends on its column or row alone."""
        import cv2

        cfg = self.config
        wx, wy, ww, wh = (float(v) for v in window)
        if to_right_edge:  # TrackerConfig.template_window_exact False: main's search
            ww = float(gray.shape[1])
        th, tw = template.shape
        # Region of the frame holding every box whose centre lies in the window.
        rx0 = int(math.floor(wx - bw * rel / 2))
        ry0 = int(math.floor(wy - bh * rel / 2))
        rw = int(math.ceil(ww + bw * rel)) + 1
        rh = int(math.ceil(wh + bh * rel)) + 1
        region = crop(gray, rx0, ry0, rw, rh)
        small = cv2.resize(region, (max(tw + 1, int(round(rw * f))), max(th + 1, int(round(rh * f)))),
                           interpolation=cv2.INTER_AREA)
        ncc = cv2.matchTemplate(small, template, cv2.TM_CCOEFF_NORMED, mask=mask)
        # Masked NCC over a near-flat patch (the replicated border outside the frame)
        # is numerically meaningless, up to |ncc| > 1: no match there.
        ncc = np.nan_to_num(ncc, nan=-1.0, posinf=-1.0, neginf=-1.0)
        ncc[np.abs(ncc) > 1.0 + 1e-4] = -1.0
        fx, fy = small.shape[1] / rw, small.shape[0] / rh  # actual scale after rounding
        # Centre of the template placed at column / row (xs, ys), in frame pixels.
        cx = rx0 + (np.arange(ncc.shape[1]) + tw / 2) / fx - 0.5
        cy = ry0 + (np.arange(ncc.shape[0]) + th / 2) / fy - 0.5
        score = ncc.copy()
        # The fish's centre lies in the frame (outside it, the frame's replicated edge).
        hh, ww_ = gray.shape
        score[:, (cx < -0.5) | (cx > ww_ - 0.5)] = -np.inf
        score[(cy < -0.5) | (cy > hh - 0.5), :] = -np.inf
        if prior_centre is not None and math.isfinite(prior_sd):
            d2 = ((cx[None, :] - prior_centre[0]) ** 2 + (cy[:, None] - prior_centre[1]) ** 2) / max(prior_sd, 1.0) ** 2
            score = score - cfg.prior_weight * d2 / 2
        return ncc, score, cx, cy

    def match(self, gray: np.ndarray, size, window, prior_centre=None, prior_sd: float = math.inf,
              _runner_up: list | None = None, exact_window: bool | None = None) -> AppearanceMatch:
        """Best match of the template, box size ``size`` (w, h), centre inside ``window``.

        Matching runs at the template's resolution (the frame scaled by template side /
        box side), so its cost is the window's area in template pixels.

        Args:
            gray: (H, W) float32 frame.
            size: (w, h) box size to match at (± the scales tried).
            window: (x, y, w, h) the box centre may lie in.
            prior_centre: predicted (x, y) centre; with ``prior_sd`` the motion prior.
            prior_sd: the prediction's standard deviation, pixels.
            exact_window: every scale searches ``window`` only; default
                ``TrackerConfig.template_window_exact`` (False: the second and third scales
                search from the window's left edge to the frame's right edge, as main did).
        """
        cfg = self.config
        exact = cfg.template_window_exact if exact_window is None else exact_window
        bw, bh = (float(v) for v in size)
        runner_up = _runner_up
        best = None
        for i, rel in enumerate(_SCALES):
            f = cfg.template_side / (max(bw, bh) * rel)  # frame → template pixels
            ncc, score, cx, cy = self._scored_map(gray, self.template, self.mask, f, bw, bh, rel, window,
                                                  prior_centre, prior_sd, to_right_edge=not exact and i > 0)
            k = int(np.argmax(score))
            iy, ix = divmod(k, score.shape[1])
            cand = AppearanceMatch(np.array([cx[ix], cy[iy]]), rel, float(ncc[iy, ix]), float(score[iy, ix]))
            if runner_up is not None:
                # The best correlation farther than one box from this peak (another fish).
                far = ((cx[None, :] - cand.centre[0]) ** 2 + (cy[:, None] - cand.centre[1]) ** 2
                       > (max(bw, bh) * rel) ** 2)
                runner_up.append((cand.score, float(ncc[far].max()) if far.any() else -1.0))
            if best is None or cand.score > best.score:
                best = cand
        return best

    def distinct_match(self, gray: np.ndarray, size) -> tuple[AppearanceMatch, float]:
        """The template's best match over the whole frame (no motion prior), and the best
        correlation at least one box away from it at the same scale: a fish whose look is
        unique in the frame stands out from the second; among similar fish it does not.

        ``TrackerConfig.template_search`` = "full" matches at the template's resolution
        everywhere (a 19-px box: the frame scaled up 2.5×); "coarse_to_fine", for a box
        smaller than the template, first at the frame's own resolution (the template
        scaled down to the box), then refines the ``template_coarse_peaks`` best peaks
        (each at least a box plus the refinement's reach from the others) at the
        template's resolution within ``template_refine_fraction`` of a box side: best and
        second are taken from those refined peaks."""
        cfg = self.config
        bw, bh = (float(v) for v in size)
        side = max(bw, bh)
        if cfg.template_search == "full" or side >= cfg.template_side:
            return self.distinct_match_full(gray, size)
        return self._coarse_to_fine(gray, bw, bh)

    def distinct_match_full(self, gray: np.ndarray, size) -> tuple[AppearanceMatch, float]:
        """:meth:`distinct_match` at the template's resolution over the whole frame."""
        h, w = gray.shape
        runner_up: list[tuple[float, float]] = []
        best = self.match(gray, size, (0.0, 0.0, float(w), float(h)), _runner_up=runner_up)
        second = next(r for sc, r in runner_up if sc == best.score)
        return best, second

    def _coarse_to_fine(self, gray: np.ndarray, bw: float, bh: float) -> tuple[AppearanceMatch, float]:
        import cv2

        cfg = self.config
        h, w = gray.shape
        side = max(bw, bh)
        s = side / cfg.template_side  # template → frame pixels (< 1)
        th, tw = self.shape
        shape = (max(4, int(round(th * s))), max(4, int(round(tw * s))))
        template = cv2.resize(self.template, shape[::-1], interpolation=cv2.INTER_AREA)
        mask = (cv2.resize(self.mask, shape[::-1], interpolation=cv2.INTER_AREA) >= 0.5).astype(np.float32)
        if mask.sum() < 4:
            mask = np.ones(shape, np.float32)
        _, score, cx, cy = self._scored_map(gray, template, mask, 1.0, bw, bh, 1.0, (0.0, 0.0, float(w), float(h)),
                                            None, math.inf)
        reach = cfg.template_refine_fraction * side
        suppress = (side * _SCALES[-1] + 2 * reach) ** 2
        refined: list[AppearanceMatch] = []
        for _ in range(cfg.template_coarse_peaks):  # a few peaks, not pixels
            k = int(np.argmax(score))
            iy, ix = divmod(k, score.shape[1])
            if not math.isfinite(score[iy, ix]):
                break
            px, py = float(cx[ix]), float(cy[iy])
            refined.append(self.match(gray, (bw, bh), (px - reach, py - reach, 2 * reach, 2 * reach),
                                      exact_window=True))
            score[((cx[None, :] - px) ** 2 + (cy[:, None] - py) ** 2) <= suppress] = -np.inf
        if not refined:  # no placement with its centre in the frame at the coarse scale
            return self.distinct_match_full(gray, (bw, bh))
        best = max(refined, key=lambda m: m.score)
        far = [m.ncc for m in refined
               if float(np.sum((m.centre - best.centre) ** 2)) > (side * best.scale) ** 2]
        return best, max(far, default=-1.0)
