"""Image pre-processing (thesis §2.2) in PyTorch: the twin of :mod:`fishtrack_jax.preprocess`.

Images are (B, 1, H, W) gray or (B, 3, H, W) RGB float tensors in [0, 1]; outputs (B, 1, H, W).

kornia's ``enhance.equalize`` is not used: it is PIL's ``ImageOps.equalize`` (lookup step
(N − count at the highest level) // 255, half-step rounding, channels with a zero step left
unchanged), which differs from eq. 2.5 and from ``cv2.equalizeHist``. The equalisation here is
the same algorithm as the JAX twin (exact parity on 8-bit data).
"""

from __future__ import annotations

import torch

from fishtrack.core.config.features import PreprocessConfig
from fishtrack.core.equations import THESIS_GRAY_WEIGHTS

__all__ = [
    "grayscale",
    "histogram",
    "percentiles",
    "contrast_stretch",
    "equalize_hist",
    "preprocess",
]



def _check_gray(images: torch.Tensor, name: str) -> None:
    if images.ndim != 4 or images.shape[1] != 1:
        raise ValueError(f"{name}: expected gray images (B, 1, H, W), got shape {tuple(images.shape)}")
    if not images.is_floating_point():
        raise TypeError(f"{name}: expected float images in [0, 1], got dtype {images.dtype}")


def grayscale(
    images: torch.Tensor, weights: tuple[float, float, float] = THESIS_GRAY_WEIGHTS
) -> torch.Tensor:
    """Luminance of eq. 2.1: (B, 3, H, W) RGB → (B, 1, H, W), 0.30 R + 0.59 G + 0.11 B."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"grayscale: expected (B, 3, H, W) RGB, got shape {tuple(images.shape)}")
    if not images.is_floating_point():
        raise TypeError(f"grayscale: expected float images in [0, 1], got {images.dtype}")
    w = torch.tensor(weights, dtype=torch.float32, device=images.device)
    return torch.einsum("bchw,c->bhw", images.float(), w)[:, None]


def _levels(images: torch.Tensor, levels: int) -> torch.Tensor:
    x = torch.nan_to_num(images, nan=0.0).clamp(0.0, 1.0)
    return torch.floor(x * (levels - 1) + 0.5).clamp(0, levels - 1).long()


def _hist(idx: torch.Tensor, levels: int) -> torch.Tensor:
    b = idx.shape[0]
    flat = idx.reshape(b, -1)
    off = flat + torch.arange(b, device=idx.device)[:, None] * levels
    return torch.bincount(off.reshape(-1), minlength=b * levels).reshape(b, levels)


def histogram(images: torch.Tensor, bins: int) -> torch.Tensor:
    """Per-frame histogram of eq. 2.2 over [0, 1], ``bins`` levels: (B, bins) float32."""
    _check_gray(images, "histogram")
    return _hist(_levels(images, bins), bins).float()


def percentiles(images: torch.Tensor, qs: tuple[float, ...], bins: int = 4096) -> torch.Tensor:
    """Percentiles from a ``bins``-level histogram, numpy "linear" on the levels: (B, Q)."""
    _check_gray(images, "percentiles")
    h = _hist(_levels(images, bins), bins)
    cdf = torch.cumsum(h, dim=1).float()
    n = cdf[:, -1:]
    q = torch.tensor(qs, dtype=torch.float32, device=images.device)[None, :] / 100.0
    pos = q * (n - 1.0)
    lo = torch.floor(pos)
    frac = pos - lo
    v0 = torch.searchsorted(cdf, lo.contiguous(), right=True).float()
    v1 = torch.searchsorted(cdf, torch.minimum(lo + 1.0, n - 1.0).contiguous(), right=True).float()
    return (v0 + frac * (v1 - v0)) / (bins - 1)


def contrast_stretch(
    images: torch.Tensor,
    low_percentile: float = PreprocessConfig.low_percentile,
    high_percentile: float = PreprocessConfig.high_percentile,
    bins: int = 4096,
    eps: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Linear stretch of eq. 2.3 between the frame's percentiles → [0, 1] (clipped).

    Returns:
        (stretched (B, 1, H, W), spread b − a (B,)).
    """
    _check_gray(images, "contrast_stretch")
    ab = percentiles(images, (low_percentile, high_percentile), bins)
    a = ab[:, 0, None, None, None]
    spread = ab[:, 1] - ab[:, 0]
    scale = 1.0 / torch.clamp(spread, min=eps)[:, None, None, None]
    return ((images - a) * scale).clamp(0.0, 1.0), spread


def equalize_hist(
    images: torch.Tensor, levels: int = 256, subtract_min: bool = True
) -> torch.Tensor:
    """Histogram equalisation, eq. 2.5 (``subtract_min``: OpenCV's ``equalizeHist``).

    Same algorithm as ``fishtrack_jax.preprocess.equalize_hist``; (B, 1, H, W) → (B, 1, H, W)
    on the grid k / (levels − 1).
    """
    _check_gray(images, "equalize_hist")
    idx = _levels(images, levels)
    b = images.shape[0]
    hist = _hist(idx, levels).float()
    cdf = torch.cumsum(hist, dim=1)
    n = cdf[:, -1:]
    if subtract_min:
        cmin = torch.where(hist > 0, cdf, n.expand_as(cdf)).min(dim=1, keepdim=True).values
        denom = n - cmin
        single = denom <= 0
        lut = (cdf - cmin) / torch.where(single, torch.ones_like(denom), denom)
        ident = torch.arange(levels, dtype=torch.float32, device=images.device)[None] / (levels - 1)
        lut = torch.where(single, ident.expand_as(lut), lut)
    else:
        lut = cdf / n
    lut = torch.round(lut * (levels - 1)) / (levels - 1)
    out = torch.gather(lut, 1, idx.reshape(b, -1))
    return out.reshape(images.shape).float()


def preprocess(
    images: torch.Tensor, config: PreprocessConfig | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The §2.2 chain: grayscale (if RGB) → stretch → equalise. Returns (B, 1, H, W), (B,)."""
    cfg = config or PreprocessConfig()
    gray = grayscale(images, cfg.gray_weights) if images.shape[1] == 3 else images
    _check_gray(gray, "preprocess")
    gray = gray.float()
    if cfg.stretch:
        gray, spread = contrast_stretch(
            gray, cfg.low_percentile, cfg.high_percentile, cfg.percentile_bins
        )
    else:
        spread = gray.amax(dim=(1, 2, 3)) - gray.amin(dim=(1, 2, 3))
    if cfg.equalize:
        gray = equalize_hist(gray, cfg.levels, cfg.equalize_subtract_min)
    return gray, spread
