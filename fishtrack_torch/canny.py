"""Canny edge detector (thesis §2.5.1) in PyTorch: the twin of :mod:`fishtrack_jax.canny`.

Images (B, 1, H, W). The Gaussian smoothing uses ``kornia.filters.gaussian_blur2d`` with a
reflect-101 border (the same taps as the JAX twin and ``cv2.GaussianBlur``). kornia's
``filters.canny`` is not used for the rest: its non-maximum suppression interpolates
directions differently from OpenCV's four sectors, and its hysteresis is an unbounded loop
with a host sync each pass. Here the NMS is OpenCV's (as in JAX) and the hysteresis a bounded
loop of 8-connected dilations (``max_hysteresis_iters``) that stops once nothing changes.
"""

from __future__ import annotations

import math

import kornia
import torch
import torch.nn.functional as F

from fishtrack.core.config.features import CannyConfig
from fishtrack.core.types import CannyResult  # one definition for both backends

__all__ = [
    "CannyResult",
    "gaussian_kernel1d",
    "gaussian_blur",
    "sobel",
    "non_max_suppression",
    "hysteresis",
    "canny",
]

TAN_22_5 = math.tan(math.radians(22.5))
TAN_67_5 = math.tan(math.radians(67.5))
#: Derivatives are rounded to multiples of this before the magnitude (see the JAX twin).
GRADIENT_QUANTUM = 2.0**-12
#: The hysteresis loop tests convergence every this many steps (a host read on GPU).
_CHECK_EVERY = 4


def gaussian_kernel1d(sigma: float, ksize: int) -> torch.Tensor:
    """Normalised Gaussian taps, as the JAX twin."""
    r = int(ksize) // 2
    u = torch.arange(-r, r + 1, dtype=torch.float32)
    g = torch.exp(-0.5 * u**2 / float(sigma) ** 2)
    return g / g.sum()


def gaussian_blur(images: torch.Tensor, sigma: float, ksize: int) -> torch.Tensor:
    """Separable Gaussian smoothing (eq. 2.15) with kornia, reflect-101 border."""
    if int(ksize) <= 1:
        return images
    return kornia.filters.gaussian_blur2d(
        images, (int(ksize), int(ksize)), (float(sigma), float(sigma)), border_type="reflect"
    )


def sobel(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """3×3 Sobel gx, gy (unnormalised, replicated border), as ``cv2.Sobel`` and the JAX twin."""
    kx = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], device=images.device)
    ky = kx.t().contiguous()
    p = F.pad(images, (1, 1, 1, 1), mode="replicate")
    g = F.conv2d(p, torch.stack([kx, ky])[:, None])
    return g[:, :1], g[:, 1:]


def _neighbour(x: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    xp = F.pad(x, (1, 1, 1, 1))
    return xp[..., 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def non_max_suppression(magnitude: torch.Tensor, gx: torch.Tensor, gy: torch.Tensor) -> torch.Tensor:
    """OpenCV's four-sector non-maximum suppression (see the JAX twin)."""
    m = magnitude
    ax, ay = gx.abs(), gy.abs()
    horiz = ay < TAN_22_5 * ax
    vert = ay > TAN_67_5 * ax
    same_sign = (gx * gy) >= 0.0
    keep_h = (m > _neighbour(m, 0, -1)) & (m >= _neighbour(m, 0, 1))
    keep_v = (m > _neighbour(m, -1, 0)) & (m >= _neighbour(m, 1, 0))
    keep_d = torch.where(
        same_sign,
        (m > _neighbour(m, -1, -1)) & (m > _neighbour(m, 1, 1)),
        (m > _neighbour(m, -1, 1)) & (m > _neighbour(m, 1, -1)),
    )
    return torch.where(horiz, keep_h, torch.where(vert, keep_v, keep_d))


def hysteresis(strong: torch.Tensor, weak: torch.Tensor, max_iters: int = 64):
    """Bounded 8-connected edge linking; returns (edges bool, iterations tensor)."""
    cand = weak | strong
    edges = strong.clone()
    it = 0
    while it < max_iters:
        prev = edges
        steps = min(_CHECK_EVERY, max_iters - it)
        for _ in range(steps):
            edges = (F.max_pool2d(edges.float(), 3, stride=1, padding=1) > 0) & cand
        it += steps
        if torch.equal(edges, prev):
            break
    return edges, torch.tensor(it)


def canny(
    images: torch.Tensor,
    config: CannyConfig | None = None,
    *,
    low_threshold: float | None = None,
    high_threshold: float | None = None,
    sigma: float | None = None,
) -> CannyResult:
    """Canny edges of (B, 1, H, W) frames (§2.5.1); same parameters as the JAX twin."""
    if images.ndim != 4 or images.shape[1] != 1:
        raise ValueError(f"canny: expected (B, 1, H, W), got shape {tuple(images.shape)}")
    cfg = config or CannyConfig()
    lo = cfg.low_threshold if low_threshold is None else low_threshold
    hi = cfg.high_threshold if high_threshold is None else high_threshold
    sg = cfg.sigma if sigma is None else sigma
    x = images.float()
    if cfg.ksize > 1 and sg > 0:
        x = gaussian_blur(x, sg, cfg.ksize)
    gx, gy = sobel(x)
    gx = torch.round(gx / GRADIENT_QUANTUM) * GRADIENT_QUANTUM
    gy = torch.round(gy / GRADIENT_QUANTUM) * GRADIENT_QUANTUM
    mag = torch.sqrt(gx * gx + gy * gy)
    nms = non_max_suppression(mag, gx, gy)
    weak = nms & (mag > lo)
    strong = nms & (mag > hi)
    edges, iters = hysteresis(strong, weak, int(cfg.max_hysteresis_iters))
    return CannyResult(edges=edges, magnitude=mag, gx=gx, gy=gy, iterations=iters)
