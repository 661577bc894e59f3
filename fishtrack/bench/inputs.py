"""Benchmark inputs that ship with the package: real photographs and a synthetic sonar batch.

Photographs come from OpenCV's and numpy's own means only (no download, no scikit-image at
run time): a textured, natural-looking grey image is built from OpenCV's bundled samples when
present, else from band-limited noise with a 1/f spectrum (the statistics of natural images),
so every size and batch is available offline in an installed package.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np


@functools.lru_cache(maxsize=8)
def _natural_base(h: int, w: int, seed: int) -> np.ndarray:
    """A (h, w) float32 image in [0, 1] with a 1/f amplitude spectrum plus a few edges."""
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    f = np.hypot(fy, fx)
    f[0, 0] = 1.0
    spec = (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape)) / f
    spec[0, 0] = 0.0
    img = np.fft.irfft2(spec, s=(h, w))
    # Edges and blobs so that SIFT and the Gabor bank have structure to respond to.
    for _ in range(12):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        ax, ay = rng.uniform(0.03, 0.15) * w, rng.uniform(0.03, 0.15) * h
        yy, xx = np.mgrid[0:h, 0:w]
        img += 2.0 * rng.uniform(-1, 1) * img.std() * (((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 < 1)
    img -= img.min()
    img /= max(float(img.max()), 1e-12)
    return img.astype(np.float32)


def gray_frames(size: tuple[int, int], batch: int, seed: int = 0) -> np.ndarray:
    """(batch, H, W) float32 grey frames in [0, 1], ``size`` = (W, H); frames differ by shifts."""
    w, h = size
    base = _natural_base(h + 16, w + 16, seed)
    out = []
    for i in range(batch):
        dy, dx = (3 * i) % 16, (5 * i) % 16
        out.append(base[dy:dy + h, dx:dx + w])
    return np.ascontiguousarray(np.stack(out))


def rgb_frames(size: tuple[int, int], batch: int, seed: int = 0) -> np.ndarray:
    """(batch, H, W, 3) uint8 RGB frames: the grey frames tinted as in green-blue water."""
    g = gray_frames(size, batch, seed)
    tint = np.array([0.55, 0.85, 0.75], np.float32)
    return np.clip(g[..., None] * tint * 255.0 + 10.0, 0, 255).astype(np.uint8)


def sonar_batch(batch: int, config=None):
    """A batch of ``batch`` synthetic Micron sweeps on the processing grid of ``config``."""
    from fishtrack.core.config import SonarProcessingConfig
    from fishtrack.sonar import SonarPing, codec
    from fishtrack.sonar.scans import pings_to_scans, scans_to_batch
    from fishtrack.sonar.synth import SonarScene, sweep_schedule

    cfg = config or SonarProcessingConfig()

    class _Fish:
        """A fish drifting slowly in front of the vehicle (camera frame)."""

        def state(self, t):
            from types import SimpleNamespace

            t = np.atleast_1d(np.asarray(t, float))
            x = 1.0 + 0.3 * np.sin(t / 7.0)
            p = np.stack([x, x * np.tan(0.3 * np.sin(t / 9.0)), 0.02 * np.sin(t)], 1)
            return SimpleNamespace(position_m=p, heading_rad=np.full(t.size, 1.2),
                                   pitch_rad=np.zeros(t.size))

    scene = SonarScene(trajectory=_Fish(), seed=0)
    times, codes, _ = sweep_schedule(4.0 * batch + 0.01)
    sp = codec.ad_interval_to_bin_spacing(codec.ad_interval_for(5.0, 200))
    pings = [SonarPing(float(t), codec.bearing_to_rad(int(c)),
                       scene.ping(float(t), codec.bearing_to_rad(int(c)), 200, sp), sp, 5.0)
             for t, c in zip(times, codes)]
    scans = pings_to_scans(pings)[:batch]
    return scans_to_batch(scans, cfg.n_bearings, cfg.n_bins, bearing_step_rad=cfg.polar_bearing_step_rad,
                          bin_spacing_m=cfg.polar_bin_m)


def opencv_sonar_chain(batch, cfg) -> list[tuple[float, float]]:
    """The thesis's §4.3.2 chain per scan in OpenCV: range-gated floor threshold, modified median
    (max(x, medianBlur)), disk opening, grouping at ``region_fraction`` of the maximum,
    8-connected ``connectedComponentsWithStats``; returns (range_m, bearing_rad) of the
    largest region per scan (NaN where none)."""
    r = cfg.opening_radius_px
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    kernel = ((x * x + y * y) <= r * r).astype(np.uint8)  # the same disk as ours
    out = []
    n_bins = batch.polar.shape[2]
    for k in range(batch.polar.shape[0]):
        img = np.where(batch.valid[k], batch.polar[k], 0).astype(np.float32)
        rng = (np.arange(n_bins) + 0.5) * batch.bin_spacing_m[k]
        keep = ((rng <= cfg.far_cut_m) & (rng >= cfg.near_cut_m))[None, :] & (img >= cfg.intensity_floor)
        img = np.where(keep, img, 0).astype(np.float32)
        img = np.maximum(img, cv2.medianBlur(img, 3))
        opened = cv2.morphologyEx(img, cv2.MORPH_OPEN, kernel)
        mask = ((opened >= cfg.region_fraction * opened.max()) & (opened > 0)).astype(np.uint8)
        n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            out.append((math.nan, math.nan))
            continue
        j = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        cx, cy = cents[j]
        out.append(((cx + 0.5) * batch.bin_spacing_m[k], batch.bearing0_rad[k] + cy * batch.bearing_step_rad[k]))
    return out


def opencv_features_front_half(frames: np.ndarray, kernels: np.ndarray, thr: float) -> None:
    """The Gabor path's front half in OpenCV, the features benchmarks' peer: gray, stretch,
    equalise, filter bank (``filter2D`` per kernel), threshold, Canny; no projection or lines."""
    for f in frames:
        g = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        a, b = np.percentile(g, (5, 95))
        g = np.clip((g - a) / max(b - a, 1e-6), 0, 1)
        g = cv2.equalizeHist((g * 255 + 0.5).astype(np.uint8)).astype(np.float32) / 255.0
        r = np.max([cv2.filter2D(1.0 - g, cv2.CV_32F, k) for k in kernels], axis=0)
        r = (r - r.min()) / max(float(r.max() - r.min()), 1e-6)
        binary = (r > thr).astype(np.uint8) * 255
        cv2.Canny(cv2.GaussianBlur(binary, (5, 5), 1.0), 25, 76, L2gradient=True)
